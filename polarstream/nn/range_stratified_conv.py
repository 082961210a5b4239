"""Range-stratified convolution: one kernel per band of range columns, seamless across bands."""

import torch
import torch.nn.functional as F
from torch import nn


class RangeStratifiedConv2d(nn.Module):
    """Conv with its own ``k x k`` kernel for each of ``num_strata`` equal bands along W (range).

    Input ``[B, Cin, H, W]`` -> ``[B, Cout, H, W]`` (stride 1, zero padding ``k // 2``). Band s
    computes its output columns with kernel s, reading ``k // 2`` columns of halo from the
    neighbouring bands, so the output equals, band by band, a plain conv of the whole map with that
    band's kernel. ``weight [S, Cout, Cin, k, k]``, ``bias [S, Cout]``. Runs as one grouped conv
    over the bands laid side by side in channels.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, num_strata: int,
                 bias: bool = True):
        super().__init__()
        if kernel_size % 2 == 0 or kernel_size < 1:
            raise ValueError(f"kernel_size must be odd and positive, got {kernel_size}")
        if num_strata < 1:
            raise ValueError(f"num_strata must be positive, got {num_strata}")
        self.in_channels, self.out_channels = in_channels, out_channels
        self.kernel_size, self.num_strata = kernel_size, num_strata
        self.weight = nn.Parameter(torch.empty(num_strata, out_channels, in_channels, kernel_size,
                                               kernel_size))
        self.bias = nn.Parameter(torch.empty(num_strata, out_channels)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Each band's kernel is initialised like ``nn.Conv2d``'s."""
        for s in range(self.num_strata):
            nn.init.kaiming_uniform_(self.weight[s], a=5 ** 0.5)
        if self.bias is not None:
            bound = 1.0 / (self.in_channels * self.kernel_size ** 2) ** 0.5
            nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        s, k, halo = self.num_strata, self.kernel_size, self.kernel_size // 2
        if c != self.in_channels or w % s:
            raise ValueError(f"x must be [B, {self.in_channels}, H, W] with W divisible by "
                             f"num_strata={s}, got {tuple(x.shape)}")
        band = w // s
        # [B, Cin, H, S, band + 2 halo] -> [B, S * Cin, H, band + 2 halo]
        bands = F.pad(x, (halo, halo)).unfold(3, band + 2 * halo, band)
        bands = bands.permute(0, 3, 1, 2, 4).reshape(b, s * c, h, band + 2 * halo)
        bias = None if self.bias is None else self.bias.reshape(-1)
        y = F.conv2d(bands, self.weight.reshape(s * self.out_channels, c, k, k), bias,
                     padding=(halo, 0), groups=s)
        y = y.view(b, s, self.out_channels, h, band).permute(0, 2, 3, 1, 4)
        return y.reshape(b, self.out_channels, h, w)

    def extra_repr(self) -> str:
        return (f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
                f"num_strata={self.num_strata}, bias={self.bias is not None}")
