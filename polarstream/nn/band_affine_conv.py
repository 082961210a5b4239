"""A shared-kernel conv followed by a per-(stratum, channel) affine: the inference form of a plain
conv followed by a range-stratified batch norm."""

import torch
from torch import nn

from polarstream.ops._library import ops
from polarstream.ops.range_stratified_norm import stats_dtype


class BandAffineConv2d(nn.Module):
    """``relu?(conv(x) * scale[s, c] + shift[s, c])`` for the output columns in band ``s`` of
    ``num_strata`` equal bands along W (range).

    ``[B, Cin, H, W] -> [B, Cout, H', W']`` with ``W'`` divisible by ``num_strata``. The conv keeps
    its one kernel and runs as a single dense conv (cuDNN on GPUs); the per-band scale and shift and
    the optional ReLU are one fused pass of the range-stratified norm's apply kernel, so the folded
    layer costs the conv plus one elementwise pass. ``scale``, ``shift``: ``[S, Cout]`` buffers.
    """

    def __init__(self, conv: nn.Conv2d, scale: torch.Tensor, shift: torch.Tensor, relu: bool):
        super().__init__()
        if conv.bias is not None:
            raise ValueError("conv must have no bias (fold it into shift)")
        if scale.dim() != 2 or scale.shape != shift.shape or scale.shape[1] != conv.out_channels:
            raise ValueError(f"scale and shift must both be [S, {conv.out_channels}], got "
                             f"{tuple(scale.shape)} and {tuple(shift.shape)}")
        self.conv, self.relu, self.num_strata = conv, relu, scale.shape[0]
        self.register_buffer("scale", scale.clone())
        self.register_buffer("shift", shift.clone())
        # The apply kernel computes (y - mean) * invstd * scale + shift: mean 0, invstd 1.
        self.register_buffer("zero_mean", torch.zeros(1, *scale.shape, dtype=scale.dtype,
                                                      device=scale.device))
        self.register_buffer("unit_invstd", torch.ones_like(self.zero_mean))

    def _apply(self, fn, recurse=True):
        """``Module.to`` and the like, after which the four per-band buffers are in the dtype of
        the statistics the apply kernel reads for the conv's output (float32 for a bf16 or fp16
        conv: the buffers' values rounded to that dtype, converted once instead of at every
        call)."""
        super()._apply(fn, recurse)
        stats = stats_dtype(self.conv.weight)
        for name in ("scale", "shift", "zero_mean", "unit_invstd"):
            setattr(self, name, getattr(self, name).to(stats))
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv(x)
        stats = stats_dtype(y)
        return ops.range_stratified_norm_apply(
            y, self.zero_mean.to(stats), self.unit_invstd.to(stats), self.scale.to(stats),
            self.shift.to(stats), self.num_strata, self.relu)

    def extra_repr(self) -> str:
        return f"num_strata={self.num_strata}, relu={self.relu}"
