"""Range-stratified normalization modules: batch norm and group norm per band of range columns."""

from typing import Optional

import torch
from torch import nn

from polarstream.ops.range_stratified_norm import range_stratified_norm


class RangeStratifiedBatchNorm2d(nn.Module):
    """``BatchNorm2d`` with statistics and affine parameters per (stratum, channel).

    Input ``[B, C, H, W]``, W cut into ``num_strata`` equal bands. ``weight``, ``bias``,
    ``running_mean``, ``running_var``: ``[num_strata, C]``. Training, evaluation, ``momentum``
    (``None``: cumulative average), ``track_running_stats`` and ``num_batches_tracked`` behave as in
    ``nn.BatchNorm2d``. ``relu=True`` fuses a ReLU after the affine.
    """

    def __init__(self, num_features: int, num_strata: int, eps: float = 1e-5,
                 momentum: Optional[float] = 0.1, affine: bool = True,
                 track_running_stats: bool = True, relu: bool = False):
        super().__init__()
        self.num_features, self.num_strata = num_features, num_strata
        self.eps, self.momentum, self.affine = eps, momentum, affine
        self.track_running_stats, self.relu = track_running_stats, relu
        shape = (num_strata, num_features)
        self.weight = nn.Parameter(torch.ones(shape)) if affine else None
        self.bias = nn.Parameter(torch.zeros(shape)) if affine else None
        if track_running_stats:
            self.register_buffer("running_mean", torch.zeros(shape))
            self.register_buffer("running_var", torch.ones(shape))
            self.register_buffer("num_batches_tracked", torch.tensor(0, dtype=torch.long))
        else:
            self.running_mean = self.running_var = self.num_batches_tracked = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        factor = 0.0 if self.momentum is None else self.momentum
        if self.training and self.track_running_stats:
            self.num_batches_tracked.add_(1)
            factor = (1.0 / float(self.num_batches_tracked) if self.momentum is None
                      else self.momentum)
        use_batch_stats = self.training or self.running_mean is None
        return range_stratified_norm(
            x, self.weight, self.bias,
            self.running_mean if not self.training or self.track_running_stats else None,
            self.running_var if not self.training or self.track_running_stats else None,
            self.num_strata, use_batch_stats, factor, self.eps, "batch", relu=self.relu)

    def extra_repr(self) -> str:
        return (f"{self.num_features}, num_strata={self.num_strata}, eps={self.eps}, "
                f"momentum={self.momentum}, affine={self.affine}, "
                f"track_running_stats={self.track_running_stats}, relu={self.relu}")


class RangeStratifiedGroupNorm(nn.Module):
    """``GroupNorm`` applied per band: per-sample statistics over (channel group, H, band).

    Input ``[B, C, H, W]``, W cut into ``num_strata`` equal bands; ``weight``, ``bias``:
    ``[num_strata, C]``. ``relu=True`` fuses a ReLU after the affine.
    """

    def __init__(self, num_groups: int, num_channels: int, num_strata: int, eps: float = 1e-5,
                 affine: bool = True, relu: bool = False):
        super().__init__()
        if num_channels % num_groups:
            raise ValueError(f"num_groups={num_groups} must divide num_channels={num_channels}")
        self.num_groups, self.num_channels, self.num_strata = num_groups, num_channels, num_strata
        self.eps, self.affine, self.relu = eps, affine, relu
        shape = (num_strata, num_channels)
        self.weight = nn.Parameter(torch.ones(shape)) if affine else None
        self.bias = nn.Parameter(torch.zeros(shape)) if affine else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return range_stratified_norm(x, self.weight, self.bias, None, None, self.num_strata, True,
                                     eps=self.eps, mode="group", num_groups=self.num_groups,
                                     relu=self.relu)

    def extra_repr(self) -> str:
        return (f"{self.num_groups}, {self.num_channels}, num_strata={self.num_strata}, "
                f"eps={self.eps}, affine={self.affine}, relu={self.relu}")
