"""``box_iou_bev``: exact overlap of rotated bird's-eye-view boxes."""

import torch

from polarstream.ops._library import ops


def box_iou_bev(boxes1: torch.Tensor, boxes2: torch.Tensor, *, aligned: bool = False,
                mode: str = "iou") -> torch.Tensor:
    """Exact IoU of the rotated rectangles ``boxes1 [N, 5|7]`` and ``boxes2 [M, 5|7]``.

    Boxes are ``(x, y, l, w, yaw)`` or ``(x, y, z, l, w, h, yaw)`` (z and h are ignored), yaw
    counter-clockwise from +x in radians, l along the heading. Both tensors share one floating
    dtype (fp16 / bf16 / fp32 / fp64) and device; any strides. Returns ``[N, M]`` (``[N]`` with
    ``aligned=True``, pairing row i with row i) in that dtype.

    ``mode="iou"``: intersection over union; ``mode="iof"``: intersection over the area of the
    ``boxes1`` box. Computed by convex polygon clipping in fp32 (fp64 for fp64 inputs) relative to
    a box centre, so large coordinates keep their precision, and scale-invariant: sides anywhere
    from 1e-37 to 1e37 (fp32, fp16, bf16) or from 1e-300 to 1e300 (fp64) give the overlap of the
    same boxes at unit size (docs/nms.md, "Size range"). Results lie in [0, 1] and are never
    NaN: a box with a non-finite field or a non-positive l or w has overlap 0 with everything.
    """
    if mode not in ("iou", "iof"):
        raise ValueError(f"mode must be 'iou' or 'iof', got {mode!r}")
    return ops.box_iou_bev(boxes1, boxes2, aligned, mode == "iof")


@torch.library.register_fake("polarstream::box_iou_bev")
def _(boxes1, boxes2, aligned=False, iof=False):
    torch._check(boxes1.dim() == 2 and boxes2.dim() == 2, lambda: "boxes must be [N, 5|7]")
    if aligned:
        torch._check(boxes1.shape[0] == boxes2.shape[0],
                     lambda: "aligned=True needs as many boxes1 as boxes2")
        return boxes1.new_empty((boxes1.shape[0],))
    return boxes1.new_empty((boxes1.shape[0], boxes2.shape[0]))
