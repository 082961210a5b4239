"""Cell geometry of pillar grids at any stride: the grid of a feature map, cell centres."""

from dataclasses import replace
from typing import NamedTuple

import torch

from polarstream.ops import Grid


class CellCentres(NamedTuple):
    """Centres of every cell of a grid, each ``[H, W]``: Cartesian (x, y) and polar (r, theta)."""

    x: torch.Tensor
    y: torch.Tensor
    r: torch.Tensor
    theta: torch.Tensor


def grid_at_stride(grid: Grid, stride: int) -> Grid:
    """The grid of a feature map at ``stride``: same bounds, shape divided by ``stride``."""
    rows, cols = grid.shape
    if rows % stride or cols % stride:
        raise ValueError(f"stride {stride} does not divide the grid shape {grid.shape}")
    return replace(grid, shape=(rows // stride, cols // stride))


def cell_centres(grid: Grid, dtype=torch.float32, device=None) -> CellCentres:
    """Cell centres of ``grid`` in its own frame (theta without the grid's azimuth offset)."""
    rows, cols = grid.shape
    row = torch.arange(rows, dtype=torch.float64, device=device).unsqueeze(1) + 0.5
    col = torch.arange(cols, dtype=torch.float64, device=device).unsqueeze(0) + 0.5
    if grid.polar:
        dr, dtheta = grid.cell_size
        r = (grid.range_bounds[0] + col * dr).expand(rows, cols)
        theta = (grid.azimuth_bounds[0] + row * dtheta).expand(rows, cols)
        x, y = r * torch.cos(theta), r * torch.sin(theta)
    else:
        dx, dy = grid.cell_size
        x = (grid.x_bounds[0] + col * dx).expand(rows, cols)
        y = (grid.y_bounds[0] + row * dy).expand(rows, cols)
        r, theta = torch.hypot(x, y), torch.atan2(y, x)
    return CellCentres(*(t.to(dtype).contiguous() for t in (x, y, r, theta)))
