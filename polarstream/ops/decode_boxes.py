"""``decode_boxes``: a detection head's top cells decoded into boxes in one launch."""

from typing import NamedTuple, Optional

import torch

from polarstream.ops._library import ops


class DecodedBoxes(NamedTuple):
    """K candidates: boxes [K, 7] (x, y, z, l, w, h, yaw) and velocities [K, 2] in the maps'
    dtype, labels [K] int64 (class indices)."""

    boxes: torch.Tensor
    velocities: torch.Tensor
    labels: torch.Tensor


def decode_boxes(flat: torch.Tensor, offset: torch.Tensor, height: torch.Tensor,
                 size: torch.Tensor, rotation: torch.Tensor, velocity: torch.Tensor,
                 centres: torch.Tensor, *, num_classes: int, sample: int = 0,
                 rotation_invariant: bool = False, frame: Optional[torch.Tensor] = None,
                 check: bool = True) -> DecodedBoxes:
    """The boxes of the cells ``flat [K]`` int64 (``class * H * W + row * W + col``, what a
    top-k over the flattened ``[num_classes, H, W]`` heat map of sample ``sample`` gives).

    Maps ``[B, C, H, W]`` of one floating dtype, any strides: ``offset`` (2: dx, dy),
    ``height`` (1), ``size`` (3: log w, log l, log h), ``rotation`` (2: sin, cos),
    ``velocity`` (2). ``centres [H * W, 2]`` float64: the (x, y) of every cell, rounded to the
    maps' dtype before the offset is added. Centre = centre + offset; yaw = atan2(sin, cos)
    (+ the centre's azimuth with ``rotation_invariant``, which also turns the velocity by it),
    wrapped to [-pi, pi); l, w, h = exp(min(log size, 6)). ``frame [3]`` (cos, sin, angle; any
    floating dtype, on the maps' device; read on the device, rounded to the maps' dtype) then
    turns the boxes and velocities by ``angle`` into the output frame.

    Each operation is rounded as the same sequence of torch operations rounds it on that device
    (on the CPU the kernel is that sequence), so the results are those of decoding with torch
    ops. ``check`` verifies that every entry of ``flat`` lies in ``[0, num_classes * H * W)``
    (one read-back); without it nothing is read back and out-of-range entries are clamped into
    that range. Not differentiable.
    """
    return DecodedBoxes(*ops.decode_boxes(flat, offset, height, size, rotation, velocity, centres,
                                          int(sample), int(num_classes),
                                          bool(rotation_invariant), frame, bool(check)))


@torch.library.register_fake("polarstream::decode_boxes")
def _(flat, offset, height, size, rotation, velocity, centres, sample, num_classes,
      rotation_invariant, frame=None, check=True):
    torch._check(flat.dim() == 1, lambda: "flat must be [K]")
    torch._check(offset.dim() == 4, lambda: "offset must be [B, 2, H, W]")
    k = flat.shape[0]
    return (offset.new_empty((k, 7)), offset.new_empty((k, 2)),
            flat.new_empty((k,), dtype=torch.int64))
