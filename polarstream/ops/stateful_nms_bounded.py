"""Stateful NMS with fixed capacities and device-side counts: ``stateful_nms_bounded`` and
:class:`BoundedStatefulNMS`, the sweep's kept boxes in fixed buffers with nothing read back."""

from typing import NamedTuple, Optional

import torch

from polarstream.ops._library import ops


class BoundedNMSStep(NamedTuple):
    """Result of :func:`stateful_nms_bounded` for a state of capacity S and K candidates (int64).

    keep [S]: indices of the boxes kept after the step into the sequence (state rows ``0..S-1``,
    candidates ``S..S+K-1``), in rank order, then -1; removed [S]: ascending indices of the valid
    state rows no longer kept, then -1; added [K]: ascending indices of the candidates now kept,
    then -1; counts [3]: how many of each (kept, removed, added), on the device.
    """

    keep: torch.Tensor
    removed: torch.Tensor
    added: torch.Tensor
    counts: torch.Tensor


def stateful_nms_bounded(kept_boxes: torch.Tensor, kept_scores: torch.Tensor,
                         kept_labels: Optional[torch.Tensor], kept_count: torch.Tensor,
                         boxes: torch.Tensor, scores: torch.Tensor,
                         labels: Optional[torch.Tensor], score_threshold: float,
                         iou_threshold: float, mode: str, cap: torch.Tensor) -> BoundedNMSStep:
    """:func:`~polarstream.ops.stateful_nms` with every size fixed.

    The state is the first ``kept_count`` (0-dim int64 tensor) rows of ``kept_boxes [S, 5|7]``,
    ``kept_scores [S]`` and ``kept_labels [S]``; the candidates are the rows of ``boxes [K, 5|7]``
    with ``scores > score_threshold`` (the threshold rounded to the scores' dtype, on every
    backend; NaN is not above it), in their order. The decisions are
    those of ``stateful_nms`` on these rows with ``max_boxes = min(cap, S)`` (``cap`` a 0-dim
    int64 tensor), so the state never outgrows its capacity. ``mode``: ``"union"`` or
    ``"fixed"``. Nothing is read back to the host on a GPU: the outputs have fixed sizes and
    their counts stay on the device.
    """
    if mode not in ("union", "fixed"):
        raise ValueError(f"mode must be 'union' or 'fixed', got {mode!r}")
    return BoundedNMSStep(*ops.stateful_nms_bounded(
        kept_boxes, kept_scores, kept_labels, kept_count, boxes, scores, labels,
        float(score_threshold), float(iou_threshold), mode == "fixed", cap))


@torch.library.register_fake("polarstream::stateful_nms_bounded")
def _(kept_boxes, kept_scores, kept_labels, kept_count, boxes, scores, labels, score_threshold,
      iou_threshold, fixed, cap):
    long = dict(dtype=torch.long)
    return (kept_boxes.new_empty((kept_boxes.shape[0],), **long),
            kept_boxes.new_empty((kept_boxes.shape[0],), **long),
            boxes.new_empty((boxes.shape[0],), **long), boxes.new_empty((3,), **long))


class BoundedNMSState(NamedTuple):
    """One buffer set of a bounded NMS state of capacity S: ``boxes [S, D]``, ``extra [S, E]``,
    ``scores [S]``, ``labels [S]`` and ``ids [S]`` (int64, -1 past the count), ``count []`` and
    ``num_candidates []`` (the valid candidates given to the sweep so far), all on one device."""

    boxes: torch.Tensor
    extra: torch.Tensor
    scores: torch.Tensor
    labels: torch.Tensor
    ids: torch.Tensor
    count: torch.Tensor
    num_candidates: torch.Tensor


def gather_nms_state(step: BoundedNMSStep, state: BoundedNMSState, boxes: torch.Tensor,
                     extra: torch.Tensor, scores: torch.Tensor, labels: torch.Tensor,
                     score_threshold: float, out: BoundedNMSState):
    """Writes the state after ``step`` into the other buffer set ``out`` (one kernel on a GPU).

    ``state`` and ``out`` are two :class:`BoundedNMSState` buffer sets; the candidates
    ``boxes [K, D]``, ``extra [K, E]``, ``scores [K]`` (the state's dtype) and ``labels [K]``
    (int64) are those given to ``step``. Row r of ``out`` is the row ``step.keep[r]`` names
    (state row, or candidate ``keep[r] - S``), or zeros with id -1. A candidate above
    ``score_threshold`` gets the id ``num_candidates`` + the valid candidates before it. Returns
    ``(added_ids [K], removed_ids [S])``: the ids of the added and removed boxes, then -1.
    """
    return ops.gather_nms_state(*step, state.boxes, state.extra, state.scores, state.labels,
                                state.ids, state.num_candidates, boxes, extra, scores, labels,
                                float(score_threshold), *out)


@torch.library.register_fake("polarstream::gather_nms_state")
def _(keep, removed, added, counts, kept_boxes, kept_extra, kept_scores, kept_labels, kept_ids,
      num_candidates, boxes, extra, scores, labels, score_threshold, next_boxes, next_extra,
      next_scores, next_labels, next_ids, next_count, next_num_candidates):
    return (boxes.new_empty((boxes.shape[0],), dtype=torch.long),
            kept_boxes.new_empty((kept_boxes.shape[0],), dtype=torch.long))


class BoundedUpdate(NamedTuple):
    """What one :meth:`BoundedStatefulNMS.update` changed, on the device, with fixed sizes.

    added [K]: ascending indices into the update's candidates now kept, then -1; added_ids [K]:
    their stable ids, then -1; removed_ids [S]: ids of earlier boxes removed, then -1;
    counts [3]: (kept, removed, added) after the update.
    """

    added: torch.Tensor
    added_ids: torch.Tensor
    removed_ids: torch.Tensor
    counts: torch.Tensor


class BoundedStatefulNMS:
    """The boxes kept in one sweep in fixed buffers of ``capacity`` rows, on the device.

    The state ``boxes [S, D]``, ``extra [S, E]`` (carried along, e.g. velocities), ``scores``,
    ``labels`` and ``ids`` holds ``count`` valid rows in rank order (``count`` a 0-dim device
    tensor), then padding (ids -1). ``update`` takes a sector's fixed-size candidates, keeps those
    above ``score_threshold`` and runs :func:`stateful_nms_bounded` with the cap
    ``max_boxes_per_sector * (i + 1)`` after sector i (at most ``capacity``). A candidate's stable
    id is its position among all valid candidates of the sweep so far, as in
    :class:`~polarstream.ops.StatefulNMS`, whose decisions it makes: a kept box is the same box
    with the same id in the same rank. Nothing is read back to the host.

    The state is double-buffered: an update reads one buffer set and writes the other, then
    ``side`` flips. Restoring ``side`` (and ``num_updates``) therefore undoes an update, which
    the runtime's all-or-nothing sectors rely on (streaming/rollback.py).
    """

    def __init__(self, capacity: int, box_dim: int, extra_dim: int, dtype: torch.dtype,
                 device: torch.device, score_threshold: float, iou_threshold: float = 0.1,
                 per_class: bool = True, mode: str = "union",
                 max_boxes_per_sector: Optional[int] = 83, num_sectors: int = 1):
        if mode not in ("union", "fixed"):
            raise ValueError(f"mode must be 'union' or 'fixed', got {mode!r}")
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.mode = mode
        self.per_class = per_class
        self.score_threshold = float(score_threshold)
        self.iou_threshold = float(iou_threshold)
        on = dict(device=device)
        per_sector = capacity if max_boxes_per_sector is None else max_boxes_per_sector
        # the cap of update i, on the host and on the device
        self.cap_values = [min(per_sector * (i + 1), capacity) for i in range(num_sectors)]
        self.caps = torch.tensor(self.cap_values, dtype=torch.long, **on)
        first = BoundedNMSState(torch.zeros(capacity, box_dim, dtype=dtype, **on),
                                torch.zeros(capacity, extra_dim, dtype=dtype, **on),
                                torch.zeros(capacity, dtype=dtype, **on),
                                torch.zeros(capacity, dtype=torch.long, **on),
                                torch.full((capacity,), -1, dtype=torch.long, **on),
                                torch.zeros((), dtype=torch.long, **on),
                                torch.zeros((), dtype=torch.long, **on))
        self._states = [first, BoundedNMSState(*(t.clone() for t in first))]
        self.reset()

    @property
    def state(self) -> BoundedNMSState:
        """The current buffer set: ``boxes``, ``extra``, ``scores``, ``labels``, ``ids``,
        ``count`` and ``num_candidates`` (valid candidates given to the sweep so far)."""
        return self._states[self.side]

    def reset(self) -> None:
        """Starts a new sweep."""
        self.side = 0
        self.state.count.zero_()
        self.state.num_candidates.zero_()
        self.state.ids.fill_(-1)
        self.num_updates = 0

    def nbytes(self) -> int:
        """Bytes of both buffer sets."""
        return sum(t.numel() * t.element_size() for state in self._states for t in state)

    def update(self, boxes: torch.Tensor, extra: torch.Tensor, scores: torch.Tensor,
               labels: torch.Tensor) -> BoundedUpdate:
        """Adds the candidates ``boxes [K, D]``, ``extra [K, E]``, ``scores [K]``, ``labels [K]``
        of the next sector (sweep frame; those under the score threshold are ignored)."""
        cap = self.caps[self.next_update()]
        result = self.step_into(self.side, boxes, extra, scores, labels, cap)
        self.advance()
        return result

    def next_update(self) -> int:
        """The index of the next update in the sweep (raises past the sweep's sectors)."""
        if self.num_updates >= self.caps.shape[0]:
            raise ValueError(f"more updates than the {self.caps.shape[0]} sectors of a sweep; "
                             "call reset()")
        return self.num_updates

    def step_into(self, side: int, boxes: torch.Tensor, extra: torch.Tensor,
                  scores: torch.Tensor, labels: torch.Tensor, cap: torch.Tensor) -> BoundedUpdate:
        """:meth:`update`'s work with nothing of this object changed: reads buffer set ``side``,
        writes the other with the cap ``cap`` (0-dim int64 on the device). A CUDA graph of it
        replays for any update of that side; :meth:`advance` then makes the written set
        current."""
        state, out = self._states[side], self._states[1 - side]
        boxes, extra, scores = (t.to(state.boxes.dtype) for t in (boxes, extra, scores))
        labels = labels.long()
        step = stateful_nms_bounded(state.boxes, state.scores,
                                    state.labels if self.per_class else None, state.count, boxes,
                                    scores, labels if self.per_class else None,
                                    self.score_threshold, self.iou_threshold, self.mode, cap)
        added_ids, removed_ids = gather_nms_state(step, state, boxes, extra, scores, labels,
                                                  self.score_threshold, out)
        return BoundedUpdate(step.added, added_ids, removed_ids, step.counts)

    def advance(self) -> None:
        """Makes the buffer set the last :meth:`step_into` wrote current."""
        self.next_update()
        self.side = 1 - self.side
        self.num_updates += 1
