"""The boxes of one sweep, updated sector by sector with the stateful NMS (DESIGN.md §5)."""

from typing import NamedTuple

import torch

from polarstream.models.config import PostprocessConfig
from polarstream.models.postprocess.decode import Detections
from polarstream.ops import BoundedStatefulNMS, BoundedUpdate, StatefulNMS


class SectorUpdate(NamedTuple):
    """What one sector changed: ``added`` boxes (with their stable ``added_ids`` [A]) and the
    ids of earlier boxes it removed (``removed_ids`` [R], union mode or the box cap)."""

    added: Detections
    added_ids: torch.Tensor
    removed_ids: torch.Tensor


class SweepDetections:
    """Stateful NMS of one sweep plus the velocities of the kept boxes (bounded by the box cap)."""

    def __init__(self, config: PostprocessConfig):
        self.nms = StatefulNMS(config.nms_iou, config.per_class_nms, config.nms_mode.value,
                               config.max_boxes_per_sector)
        self.reset()

    def reset(self) -> None:
        """Starts a new sweep."""
        self.nms.reset()
        self._velocities = None
        self._velocity_ids = None

    def update(self, candidates: Detections) -> SectorUpdate:
        """Runs the NMS of a sector's ``candidates`` (sweep frame) against the boxes kept so far."""
        result = self.nms.update(candidates.boxes, candidates.scores, candidates.labels)
        added = candidates.select(result.keep)
        if self._velocities is None:
            self._velocities, self._velocity_ids = added.velocities, result.ids
        else:
            self._velocities = torch.cat((self._velocities, added.velocities))
            self._velocity_ids = torch.cat((self._velocity_ids, result.ids))
        order = torch.argsort(self._velocity_ids)
        position = order[torch.searchsorted(self._velocity_ids[order], self.nms.ids)]
        self._velocities = self._velocities.index_select(0, position)
        self._velocity_ids = self.nms.ids
        return SectorUpdate(added, result.ids, result.removed_ids)

    def kept(self) -> Detections:
        """The boxes kept so far in this sweep, in rank order (empty before the first sector)."""
        if self.nms.boxes is None:
            raise RuntimeError("no sector has been added to this sweep")
        return Detections(self.nms.boxes, self._velocities, self.nms.scores, self.nms.labels)

    def kept_ids(self) -> torch.Tensor:
        return self.nms.ids

    def nbytes(self) -> int:
        """Bytes of the kept boxes' tensors."""
        kept = [self.nms.boxes, self.nms.scores, self.nms.labels, self.nms.ids, self._velocities]
        return sum(t.numel() * t.element_size() for t in kept if t is not None)


class BoundedSweepDetections:
    """:class:`SweepDetections` in fixed buffers with nothing read back per sector
    (:class:`~polarstream.ops.BoundedStatefulNMS`; union or fixed NMS mode): the velocities ride
    along as the boxes' payload, ``update`` returns device tensors of fixed size, and only
    ``kept()`` / ``kept_ids()`` (at the end of a sweep) read the count."""

    def __init__(self, config: PostprocessConfig, num_sectors: int, dtype: torch.dtype,
                 device: torch.device):
        per_sector = config.max_boxes_per_sector
        capacity = (per_sector if per_sector is not None else config.top_k) * num_sectors
        self.nms = BoundedStatefulNMS(capacity, 7, 2, dtype, device, config.score_threshold,
                                      config.nms_iou, config.per_class_nms,
                                      config.nms_mode.value, per_sector, num_sectors)

    def reset(self) -> None:
        self.nms.reset()

    def update(self, candidates: Detections) -> BoundedUpdate:
        """Runs the NMS of a sector's fixed-size ``candidates`` (sweep frame, those under the
        score threshold included) against the boxes kept so far."""
        return self.nms.update(candidates.boxes, candidates.velocities, candidates.scores,
                               candidates.labels)

    def kept(self) -> Detections:
        """Copies of the kept boxes (the buffers are reused by the next sweep)."""
        state = self.nms.state
        count = int(state.count)
        return Detections(*(t[:count].clone()
                            for t in (state.boxes, state.extra, state.scores, state.labels)))

    def kept_ids(self) -> torch.Tensor:
        state = self.nms.state
        return state.ids[:int(state.count)].clone()

    def nbytes(self) -> int:
        return self.nms.nbytes()
