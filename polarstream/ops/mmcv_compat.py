"""Drop-in replacements for mmcv's rotated-box ops, built on :mod:`polarstream.ops`.

mmcv boxes are ``(x_ctr, y_ctr, width, height, angle)`` with the angle in radians. With
``clockwise=True`` (mmcv's default) a box's corners are its centre plus the standard rotation
matrix of ``angle`` applied to ``(+-width / 2, +-height / 2)``: in the y-down image frame that
turns clockwise. That is exactly polarstream's ``(x, y, l, w, yaw)`` with ``l = width``,
``w = height`` and ``yaw = angle``; ``clockwise=False`` negates the angle first.

Remaining differences from mmcv: the overlap is exact (polygon clipping, never NaN: boxes with
non-finite fields or non-positive sizes overlap nothing, a zero union gives 0); NMS ties are
broken by index (stable) and NaN scores rank last; empty inputs return empty tensors
(``[0, 6]`` dets and an empty int64 index) instead of ``(dets, None)``; CPU and CUDA, fp16 / bf16 /
fp32 / fp64; boxes must be ``[N, 5]``.
"""

from typing import Optional, Tuple

import torch

from polarstream.ops.box_iou_bev import box_iou_bev
from polarstream.ops.nms_bev import nms_bev


def _to_bev(boxes: torch.Tensor, clockwise: bool, name: str) -> torch.Tensor:
    if boxes.dim() != 2 or boxes.shape[1] != 5:
        raise ValueError(f"{name} must be [N, 5] (x_ctr, y_ctr, width, height, angle), got "
                         f"{tuple(boxes.shape)}")
    if clockwise:
        return boxes
    return torch.cat((boxes[:, :4], -boxes[:, 4:]), dim=1)


def box_iou_rotated(bboxes1: torch.Tensor, bboxes2: torch.Tensor, mode: str = "iou",
                    aligned: bool = False, clockwise: bool = True) -> torch.Tensor:
    """mmcv-style IoU / IoF of ``bboxes1 [N, 5]`` and ``bboxes2 [M, 5]``: ``[N, M]``, or ``[N]``
    when ``aligned``. ``mode="iof"`` divides by the area of the ``bboxes1`` box."""
    return box_iou_bev(_to_bev(bboxes1, clockwise, "bboxes1"), _to_bev(bboxes2, clockwise, "bboxes2"),
                       aligned=aligned, mode=mode)


def nms_rotated(dets: torch.Tensor, scores: torch.Tensor, iou_threshold: float,
                labels: Optional[torch.Tensor] = None,
                clockwise: bool = True) -> Tuple[torch.Tensor, torch.Tensor]:
    """mmcv-style rotated NMS of ``dets [N, 5]`` with ``scores [N]`` (optionally class-aware).

    Returns ``(kept dets with their score appended [K, 6], keep [K] int64)`` by descending score.
    """
    keep = nms_bev(_to_bev(dets, clockwise, "dets"), scores, iou_threshold, labels)
    return torch.cat((dets[keep], scores[keep].reshape(-1, 1)), dim=1), keep
