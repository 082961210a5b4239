"""Feature undistortion (DESIGN.md §4): ``x' = x * g(pe) + q(pe)`` with a constant position code."""

from typing import Optional, Tuple

import torch
from torch import nn

from polarstream.models.geometry import cell_centres
from polarstream.ops import Grid


def position_encoding(grid: Grid) -> torch.Tensor:
    """``[1, 5, H, W]``: (x, y, r) / max range, cos theta, sin theta of every cell centre."""
    centres = cell_centres(grid, torch.float64)
    scale = float(centres.r.max())
    return torch.stack((centres.x / scale, centres.y / scale, centres.r / scale,
                        torch.cos(centres.theta), torch.sin(centres.theta))).unsqueeze(0).float()


class FeatureUndistortion(nn.Module):
    """Per-cell gain and shift of ``[B, C, H, W]`` features from the cells' position code.

    g = conv3x3(5 -> C) + tanh + conv1x1(C -> C) + tanh, q = the same without the last tanh. In
    eval mode g(pe) and q(pe) are computed once and reused until a parameter changes.
    """

    def __init__(self, grid: Grid, channels: int):
        super().__init__()
        self.register_buffer("pe", position_encoding(grid), persistent=False)
        self.gain = nn.Sequential(nn.Conv2d(5, channels, 3, padding=1), nn.Tanh(),
                                  nn.Conv2d(channels, channels, 1), nn.Tanh())
        self.shift = nn.Sequential(nn.Conv2d(5, channels, 3, padding=1), nn.Tanh(),
                                   nn.Conv2d(channels, channels, 1))
        self._cache: Optional[Tuple[tuple, torch.Tensor, torch.Tensor]] = None

    def _parameter_versions(self) -> tuple:
        return tuple((p.data_ptr(), p.dtype, p._version) for p in self.parameters())

    def gain_and_shift(self) -> Tuple[torch.Tensor, torch.Tensor]:
        """``g(pe)``, ``q(pe)``, each ``[1, C, H, W]`` (cached in eval mode)."""
        if self.training:
            self._cache = None
            return self.gain(self.pe), self.shift(self.pe)
        versions = self._parameter_versions()
        if self._cache is None or self._cache[0] != versions:
            with torch.no_grad():
                self._cache = (versions, self.gain(self.pe), self.shift(self.pe))
        return self._cache[1], self._cache[2]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        gain, shift = self.gain_and_shift()
        if tuple(gain.shape[2:]) != tuple(x.shape[2:]):
            raise ValueError(f"features {tuple(x.shape)} do not match the head grid "
                             f"{tuple(gain.shape[2:])}")
        return x * gain + shift
