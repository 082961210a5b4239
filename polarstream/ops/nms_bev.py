"""``nms_bev``: greedy non-maximum suppression of rotated BEV boxes."""

from typing import Optional

import torch

from polarstream.ops._library import ops


def nms_bev(boxes: torch.Tensor, scores: torch.Tensor, iou_threshold: float,
            labels: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Indices (int64) of the boxes that survive greedy NMS, by descending score.

    ``boxes [N, 5|7]`` as in :func:`box_iou_bev`; ``scores [N]`` of the same dtype; a box is
    suppressed by a kept box of higher rank when their IoU is ``> iou_threshold`` (finite).
    Rank is descending score with ties broken by index (stable); NaN scores rank last.
    ``labels [N]`` (int32 / int64) makes it class-aware: boxes of different labels never
    suppress each other. Boxes with non-finite fields or non-positive sizes overlap nothing, so
    they are kept. On CUDA the suppression runs on the device and the number of kept boxes is
    read back once (one synchronisation).
    """
    return ops.nms_bev(boxes, scores, float(iou_threshold), labels)


@torch.library.register_fake("polarstream::nms_bev")
def _(boxes, scores, iou_threshold, labels=None):
    num_kept = torch.library.get_ctx().new_dynamic_size()
    return boxes.new_empty((num_kept,), dtype=torch.long)
