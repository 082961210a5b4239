"""Range-stratified convolution: one kernel per band of range columns, seamless across bands."""

from typing import Optional

import torch
import torch.nn.functional as F
from torch import nn
from torch._prims_common import suggest_memory_format


def _check_bands(x: torch.Tensor, weight: torch.Tensor, num_strata: int) -> None:
    """Raises ``ValueError`` unless ``x [B, Cin, H, W]`` fits ``weight [S * Cout, Cin, k, k]``
    with W divisible by S."""
    c, w = x.shape[1], x.shape[3]
    if c != weight.shape[1] or w % num_strata or weight.shape[0] % num_strata:
        raise ValueError(f"x must be [B, {weight.shape[1]}, H, W] with W divisible by "
                         f"num_strata={num_strata}, got {tuple(x.shape)}")


def band_conv(x: torch.Tensor, weight: torch.Tensor, bias: Optional[torch.Tensor],
              num_strata: int) -> torch.Tensor:
    """``[B, Cin, H, W] -> [B, Cout, H, W]``: band s of the ``num_strata`` equal bands along W
    convolved with kernel s (stride 1, zero padding ``k // 2``, each band reading ``k // 2``
    columns of halo from its neighbours) as one grouped conv.

    ``weight [S * Cout, Cin, k, k]`` (band s's kernel in rows ``s * Cout`` on), ``bias
    [S * Cout]`` or None. The bands are laid side by side in channels, ``[B, S * Cin, H, band +
    2 halo]``, and back, in x's memory format: in channels_last both rearrangements are a copy
    of NHWC memory and the conv itself runs NHWC (no layout transform around it).
    """
    b, c, h, w = x.shape
    s, k = num_strata, weight.shape[-1]
    halo = k // 2
    _check_bands(x, weight, s)
    band, out_channels = w // s, weight.shape[0] // s
    if suggest_memory_format(x) == torch.channels_last:
        # NHWC [B, H, W + 2 halo, Cin] -> windows [B, H, S, Cin, band + 2 halo]
        windows = F.pad(x, (halo, halo)).permute(0, 2, 3, 1).unfold(2, band + 2 * halo, band)
        bands = windows.permute(0, 1, 4, 2, 3).reshape(b, h, band + 2 * halo, s * c)
        y = F.conv2d(bands.permute(0, 3, 1, 2), weight, bias, padding=(halo, 0), groups=s)
        # NHWC [B, H, band, S, Cout] -> [B, H, S, band, Cout] = [B, H, W, Cout]
        y = y.permute(0, 2, 3, 1).reshape(b, h, band, s, out_channels).transpose(2, 3)
        # a copy only where the conv returned NCHW (float64 on CUDA) and one stratum needs none
        y = y.reshape(b, h, w, out_channels).permute(0, 3, 1, 2)
        return y.contiguous(memory_format=torch.channels_last)
    # [B, Cin, H, S, band + 2 halo] -> [B, S * Cin, H, band + 2 halo]
    bands = F.pad(x, (halo, halo)).unfold(3, band + 2 * halo, band)
    bands = bands.permute(0, 3, 1, 2, 4).reshape(b, s * c, h, band + 2 * halo)
    y = F.conv2d(bands, weight, bias, padding=(halo, 0), groups=s)
    y = y.view(b, s, out_channels, h, band).permute(0, 2, 3, 1, 4)
    return y.reshape(b, out_channels, h, w)


def dense_band_conv(x: torch.Tensor, weight: torch.Tensor, bias: Optional[torch.Tensor],
                    num_strata: int) -> torch.Tensor:
    """:func:`band_conv`'s result from one dense conv over all columns with all ``S`` kernels
    stacked in its output channels, then band s's columns of kernel s's channels (one copy, in
    x's memory format). S times the arithmetic of the grouped conv, but no channel slicing. On
    an H200 (bf16, channels_last, CUDA graphs; benchmarks/RESULTS.md) the offset branch's two
    convs (8 bands) took 38-73 us this way against 115-141 us grouped for one sector of n = 1,
    4 or 32: the grouped 64 -> 2 conv alone took 88-100 us, this form 15-20 us; only the 64 ->
    64 conv of a whole sweep (n = 1) is faster grouped (41 against 53 us). On a CPU, where the
    arithmetic is what costs, the grouped conv is 4-7x faster for 64 -> 64.
    """
    b, _, h, w = x.shape
    s, k = num_strata, weight.shape[-1]
    _check_bands(x, weight, s)
    y = F.conv2d(x, weight, bias, padding=k // 2)  # [B, S * Cout, H, W]
    out = torch.empty(b, weight.shape[0] // s, h, w, dtype=y.dtype, device=y.device,
                      memory_format=suggest_memory_format(x))
    # [B, S, Cout, H, S', band]: the diagonal S = S' is [B, Cout, H, band, S]
    diagonal = torch.diagonal(y.unflatten(1, (s, -1)).unflatten(4, (s, -1)), dim1=1, dim2=4)
    out.unflatten(3, (s, -1)).copy_(diagonal.permute(0, 1, 2, 4, 3))
    return out


class RangeStratifiedConv2d(nn.Module):
    """Conv with its own ``k x k`` kernel for each of ``num_strata`` equal bands along W (range).

    Input ``[B, Cin, H, W]`` -> ``[B, Cout, H, W]`` (stride 1, zero padding ``k // 2``). Band s
    computes its output columns with kernel s, reading ``k // 2`` columns of halo from the
    neighbouring bands, so the output equals, band by band, a plain conv of the whole map with that
    band's kernel. ``weight [S, Cout, Cin, k, k]``, ``bias [S, Cout]``. Runs as one grouped conv
    over the bands laid side by side in channels (:func:`band_conv`), in x's memory format.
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
        s, k, c = self.num_strata, self.kernel_size, self.in_channels
        bias = None if self.bias is None else self.bias.reshape(-1)
        return band_conv(x, self.weight.reshape(s * self.out_channels, c, k, k), bias, s)

    def extra_repr(self) -> str:
        return (f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
                f"num_strata={self.num_strata}, bias={self.bias is not None}")


class BandConv2d(nn.Module):
    """The inference form of a :class:`RangeStratifiedConv2d`: the same bands and kernels, its
    ``[S, Cout, Cin, k, k]`` weight stored as ``[S * Cout, Cin, k, k]`` (so that the inference
    form lays it out like the activations once, not at every call) and its bias as
    ``[S * Cout]``. ``[B, Cin, H, W] -> [B, Cout, H, W]`` in x's memory format: on a GPU as
    :func:`dense_band_conv`, elsewhere as :func:`band_conv`'s grouped conv."""

    def __init__(self, conv: RangeStratifiedConv2d):
        super().__init__()
        s, cout, cin, k = conv.num_strata, conv.out_channels, conv.in_channels, conv.kernel_size
        self.num_strata, self.out_channels = s, cout
        self.weight = nn.Parameter(conv.weight.detach().reshape(s * cout, cin, k, k).clone(),
                                   requires_grad=False)
        self.bias = (None if conv.bias is None else
                     nn.Parameter(conv.bias.detach().reshape(-1).clone(), requires_grad=False))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        conv = dense_band_conv if x.is_cuda else band_conv
        return conv(x, self.weight, self.bias, self.num_strata)

    def extra_repr(self) -> str:
        return (f"{self.weight.shape[1]}, {self.out_channels}, "
                f"kernel_size={self.weight.shape[-1]}, num_strata={self.num_strata}, "
                f"bias={self.bias is not None}")
