"""Greedy rotated NMS as a Python loop, and the sweep's stateful NMS as re-running it each sector."""

from typing import Optional

import numpy as np
import torch

from plain_pytorch.rotated_iou import paired_iou
from polarstream.models.config import NMSMode, PostprocessConfig
from polarstream.models.postprocess import Detections


def _suppression_pairs(boxes: torch.Tensor, labels: Optional[torch.Tensor],
                       threshold: float) -> torch.Tensor:
    """``[Q, 2]`` rank pairs (i < j) of boxes ``[N, 7]`` (in rank order) with IoU > threshold.

    Only pairs of the same label (when given) whose circumscribed circles meet are measured.
    """
    radius = 0.5 * torch.hypot(boxes[:, 3], boxes[:, 4])
    distance = torch.cdist(boxes[:, :2], boxes[:, :2])
    near = (distance <= radius.unsqueeze(1) + radius.unsqueeze(0)).triu(1)
    if labels is not None:
        near &= labels.unsqueeze(1) == labels.unsqueeze(0)
    pairs = near.nonzero()
    iou = paired_iou(boxes[pairs[:, 0]], boxes[pairs[:, 1]])
    return pairs[iou > threshold]


def greedy_nms(boxes: torch.Tensor, order: torch.Tensor, labels: Optional[torch.Tensor],
               threshold: float, protected: int = 0) -> torch.Tensor:
    """Indices of the boxes ``[N, 7]`` kept by greedy NMS visiting them in ``order [N]``.

    A box is suppressed by an earlier kept box (same label when ``labels`` is given) with IoU >
    ``threshold``; the first ``protected`` boxes of ``order`` are never suppressed. Returns the
    kept indices in visiting order.
    """
    ranked = boxes.index_select(0, order)
    ranked_labels = None if labels is None else labels.index_select(0, order)
    pairs = _suppression_pairs(ranked, ranked_labels, threshold).cpu().numpy()
    pairs = pairs[pairs[:, 1] >= protected]
    pairs = pairs[np.argsort(pairs[:, 0], kind="stable")]
    starts = np.searchsorted(pairs[:, 0], np.arange(boxes.shape[0] + 1))
    alive = np.ones(boxes.shape[0], dtype=bool)
    kept = []
    for i in range(boxes.shape[0]):
        if alive[i]:
            kept.append(i)
            alive[pairs[starts[i]:starts[i + 1], 1]] = False
    return order[torch.tensor(kept, dtype=torch.long, device=order.device)]


class PlainSweepNMS:
    """The boxes kept so far in one sweep; each sector re-runs :func:`greedy_nms` on kept + new.

    Union mode ranks the union by descending score (ties by position, the kept boxes first);
    fixed mode keeps the kept boxes first and unsuppressable. After sector i at most
    ``max_boxes_per_sector * (i + 1)`` boxes stay.
    """

    def __init__(self, config: PostprocessConfig):
        self.config = config
        self.reset()

    def reset(self) -> None:
        self.kept: Optional[Detections] = None
        self.num_sectors = 0

    def update(self, candidates: Detections) -> Detections:
        """Candidates of the next sector (sweep frame) -> those of them now kept (ascending)."""
        kept = self.kept if self.kept is not None else Detections(*(t[:0] for t in candidates))
        k = kept.boxes.shape[0]
        if self.config.nms_mode == NMSMode.SECTOR:  # this sector's NMS alone
            order = torch.sort(candidates.scores, descending=True, stable=True)[1]
            labels = candidates.labels if self.config.per_class_nms else None
            new = greedy_nms(candidates.boxes, order, labels, self.config.nms_iou, 0)
            new = new[:self.config.max_boxes_per_sector]
            self.kept = Detections(*(torch.cat((a, b.index_select(0, new)))
                                     for a, b in zip(kept, candidates)))
            self.num_sectors += 1
            return candidates.select(new.sort()[0])
        union = Detections(*(torch.cat((a, b)) for a, b in zip(kept, candidates)))
        if self.config.nms_mode == NMSMode.UNION:
            order, protected = torch.sort(union.scores, descending=True, stable=True)[1], 0
        else:
            new_order = torch.sort(candidates.scores, descending=True, stable=True)[1]
            order = torch.cat((torch.arange(k, device=new_order.device), new_order + k))
            protected = k
        labels = union.labels if self.config.per_class_nms else None
        keep = greedy_nms(union.boxes, order, labels, self.config.nms_iou, protected)
        keep = keep[:self.config.max_boxes_per_sector * (self.num_sectors + 1)]
        self.kept = union.select(keep)
        self.num_sectors += 1
        added = keep[keep >= k].sort()[0] - k
        return candidates.select(added)
