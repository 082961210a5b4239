"""Stateful NMS across the sectors of a sweep: ``stateful_nms`` and :class:`StatefulNMS`."""

from typing import NamedTuple, Optional

import torch

from polarstream.ops._library import ops
from polarstream.ops.nms_bev import nms_bev

MODES = ("union", "fixed", "sector")


class StatefulNMSStep(NamedTuple):
    """Result of :func:`stateful_nms` for K kept and N new boxes (all int64).

    keep:    [P] indices into the sequence (kept state, then new candidates) of the boxes kept
             after this step, in rank order (descending score, ties by index; in fixed mode the
             state first, in its order); at most ``max_boxes``.
    removed: [R] ascending indices into the state of the kept boxes that are no longer kept.
    added:   [P - K + R] ascending indices into the new candidates of those now kept.
    """

    keep: torch.Tensor
    removed: torch.Tensor
    added: torch.Tensor


def stateful_nms(kept_boxes: torch.Tensor, kept_scores: torch.Tensor,
                 kept_labels: Optional[torch.Tensor], boxes: torch.Tensor, scores: torch.Tensor,
                 labels: Optional[torch.Tensor], iou_threshold: float, mode: str = "union",
                 max_boxes: Optional[int] = None) -> StatefulNMSStep:
    """One NMS step of new candidates ``boxes [N, 5|7]`` against a kept state ``kept_boxes [K, 5|7]``.

    ``mode="union"``: greedy NMS over the union, where kept boxes compete by their scores (a kept
    box can lose to a better new one). ``mode="fixed"``: kept boxes rank first and are never
    removed; new candidates are suppressed by them and by each other. Suppression is IoU
    ``> iou_threshold`` between boxes of the same label (labels given for both sets, int32 / int64)
    or of any label (both None). The boxes kept are then the first ``max_boxes`` in rank order
    (all when None). Scores share the boxes' dtype; both sets share one dtype and device. On CUDA
    everything runs on the device and the output sizes are read back once (one synchronisation).
    """
    if mode not in ("union", "fixed"):
        raise ValueError(f"mode must be 'union' or 'fixed', got {mode!r}")
    return StatefulNMSStep(*ops.stateful_nms(kept_boxes, kept_scores, kept_labels, boxes, scores,
                                             labels, float(iou_threshold), mode == "fixed",
                                             max_boxes))


@torch.library.register_fake("polarstream::stateful_nms")
def _(kept_boxes, kept_scores, kept_labels, boxes, scores, labels, iou_threshold, fixed,
      max_boxes=None):
    ctx = torch.library.get_ctx()
    long = dict(dtype=torch.long)
    return (boxes.new_empty((ctx.new_dynamic_size(),), **long),
            boxes.new_empty((ctx.new_dynamic_size(),), **long),
            boxes.new_empty((ctx.new_dynamic_size(),), **long))


class StatefulNMSResult(NamedTuple):
    """What one :meth:`StatefulNMS.update` changed (all int64, on the inputs' device).

    keep:        [A] ascending indices into this update's candidates that are now kept.
    ids:         [A] the stable ids given to them.
    removed_ids: [R] ids of previously kept boxes removed by this update (union mode, or the cap).
    """

    keep: torch.Tensor
    ids: torch.Tensor
    removed_ids: torch.Tensor


class StatefulNMS:
    """Boxes kept so far in one sweep, updated sector by sector.

    ``update(boxes, scores, labels)`` runs :func:`stateful_nms` of the next sector's candidates
    (already in the common frame) against the state; after sector i (counting from 0) at most
    ``max_boxes_per_sector * (i + 1)`` boxes are kept (no cap when None). ``mode="sector"`` is
    the baseline without stateful NMS: each sector's candidates go through :func:`nms_bev`
    alone, at most ``max_boxes_per_sector`` of them are kept, and the boxes of earlier sectors
    neither suppress them nor are removed (the state then lists the sectors in order, each in
    rank order). Every candidate that is
    kept gets a stable id: its position among all candidates given to this sweep so far.
    ``reset()`` starts a new sweep. The state (``boxes``, ``scores``, ``labels``, ``ids``, in rank
    order) stays on the device of the inputs; on CUDA each update synchronises once, to read the
    number of kept and removed boxes.
    """

    def __init__(self, iou_threshold: float = 0.1, per_class: bool = True, mode: str = "union",
                 max_boxes_per_sector: Optional[int] = 83):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if max_boxes_per_sector is not None and max_boxes_per_sector < 0:
            raise ValueError(f"max_boxes_per_sector must be >= 0 or None, got {max_boxes_per_sector}")
        self.iou_threshold = float(iou_threshold)
        self.per_class = per_class
        self.mode = mode
        self.max_boxes_per_sector = max_boxes_per_sector
        self.reset()

    def reset(self) -> None:
        """Forgets the kept boxes: the next update is sector 0 of a new sweep."""
        self.boxes: Optional[torch.Tensor] = None
        self.scores: Optional[torch.Tensor] = None
        self.labels: Optional[torch.Tensor] = None
        self.ids: Optional[torch.Tensor] = None
        self.num_sectors = 0
        self.num_candidates = 0

    def update(self, boxes: torch.Tensor, scores: torch.Tensor,
               labels: Optional[torch.Tensor] = None) -> StatefulNMSResult:
        """Adds the candidates ``boxes [N, 5|7]``, ``scores [N]``, ``labels [N]`` of the next sector.

        ``labels`` is required when ``per_class``; otherwise it is optional and only stored.
        """
        if self.per_class and labels is None:
            raise ValueError("labels are required when per_class=True")
        if labels is None:
            labels = torch.zeros(boxes.shape[:1], dtype=torch.long, device=boxes.device)
        if self.boxes is None:
            self.boxes, self.scores = boxes[:0], scores[:0]
            self.labels = labels[:0].long()
            self.ids = torch.empty(0, dtype=torch.long, device=boxes.device)
        elif boxes.dim() != 2 or boxes.shape[1] != self.boxes.shape[1]:
            raise ValueError(f"boxes must be [N, {self.boxes.shape[1]}] like the earlier sectors of "
                             f"this sweep, got {tuple(boxes.shape)}")
        step = self._step(boxes, scores, labels)
        first_id = self.num_candidates
        new_ids = torch.arange(first_id, first_id + boxes.shape[0], device=boxes.device)
        self.boxes = torch.cat((self.boxes, boxes)).index_select(0, step.keep)
        self.scores = torch.cat((self.scores, scores)).index_select(0, step.keep)
        self.labels = torch.cat((self.labels, labels.long())).index_select(0, step.keep)
        removed_ids = self.ids.index_select(0, step.removed)
        self.ids = torch.cat((self.ids, new_ids)).index_select(0, step.keep)
        self.num_sectors += 1
        self.num_candidates += boxes.shape[0]
        return StatefulNMSResult(step.added, step.added + first_id, removed_ids)

    def _step(self, boxes: torch.Tensor, scores: torch.Tensor,
              labels: torch.Tensor) -> StatefulNMSStep:
        """The (keep, removed, added) of this update, indices as :func:`stateful_nms` gives them."""
        if self.mode != "sector":
            cap = (None if self.max_boxes_per_sector is None
                   else self.max_boxes_per_sector * (self.num_sectors + 1))
            return stateful_nms(self.boxes, self.scores, self.labels if self.per_class else None,
                                boxes, scores, labels if self.per_class else None,
                                self.iou_threshold, self.mode, cap)
        new = nms_bev(boxes, scores, self.iou_threshold, labels if self.per_class else None)
        if self.max_boxes_per_sector is not None:
            new = new[:self.max_boxes_per_sector]
        kept = self.boxes.shape[0]
        state = torch.arange(kept, device=boxes.device)
        return StatefulNMSStep(torch.cat((state, new + kept)), state[:0], torch.sort(new)[0])
