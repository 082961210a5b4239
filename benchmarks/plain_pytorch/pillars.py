"""Pillarization with plain ops: linearised cell key, ``torch.unique``, ``scatter_reduce``.

Points ``[N, 5]`` (x, y, z, intensity, time_lag) in the sector's canonical frame -> the pillar
net's canvas ``[1, C, H, W]`` and every point's (row, col) cell for the segmentation labels.
"""

from typing import NamedTuple

import torch
import torch.nn.functional as F

from polarstream.ops import PolarGrid


class PlainPillars(NamedTuple):
    """canvas ``[1, C, H, W]``; cells ``[N, 2]`` int64 (row, col) of every point (points outside
    the grid take the clamped cell, non-finite coordinates read as 0)."""

    canvas: torch.Tensor
    cells: torch.Tensor


def _polar(xy: torch.Tensor, grid: PolarGrid):
    """(r, theta) float64 of ``xy [N, 2]``, theta in the grid frame."""
    x, y = xy[:, 0], xy[:, 1]
    return torch.sqrt(x * x + y * y), torch.atan2(y, x) - grid.azimuth_offset


def _cells(r: torch.Tensor, theta: torch.Tensor, grid: PolarGrid):
    """Unclamped float64 (row, col) cell coordinates, floored."""
    dr, dtheta = grid.cell_size
    row = torch.floor((theta - grid.azimuth_bounds[0]) / dtheta)
    col = torch.floor((r - grid.range_bounds[0]) / dr)
    return row, col


def _decorations(points64, r, theta, inverse, unique_keys, grid: PolarGrid) -> torch.Tensor:
    """``[P, 16]`` decorations of the P kept points (float64 in, float32 out).

    (r, theta, z, x, y, intensity, time_lag, x - mean_x, y - mean_y, z - mean_z, x - centre_x,
    y - centre_y, r - mean_r, theta - mean_theta, r - centre_r, theta - centre_theta).
    """
    x, y, z = points64[:, 0], points64[:, 1], points64[:, 2]
    stats = torch.stack((x, y, z, r, theta), 1)
    means = stats.new_zeros(unique_keys.shape[0], 5).scatter_reduce(
        0, inverse.unsqueeze(1).expand(-1, 5), stats, "mean", include_self=False)
    mean = means[inverse]
    rows, cols = grid.shape
    dr, dtheta = grid.cell_size
    centre_r = grid.range_bounds[0] + ((unique_keys % cols).double() + 0.5) * dr
    centre_theta = grid.azimuth_bounds[0] + ((unique_keys // cols).double() + 0.5) * dtheta
    centre_r, centre_theta = centre_r[inverse], centre_theta[inverse]
    centre_x = centre_r * torch.cos(centre_theta + grid.azimuth_offset)
    centre_y = centre_r * torch.sin(centre_theta + grid.azimuth_offset)
    relative = torch.stack((x - mean[:, 0], y - mean[:, 1], z - mean[:, 2], x - centre_x,
                            y - centre_y, r - mean[:, 3], theta - mean[:, 4], r - centre_r,
                            theta - centre_theta), 1)
    raw = torch.stack((r, theta, z, x, y), 1)
    return torch.cat((raw, points64[:, 3:], relative), 1).float()


def _linear_bn_relu(x: torch.Tensor, layer) -> torch.Tensor:
    """``layer`` = Sequential(Linear, BatchNorm1d, ReLU) of the model, applied in eval mode."""
    linear, norm = layer[0], layer[1]
    y = F.batch_norm(F.linear(x, linear.weight, linear.bias), norm.running_mean,
                     norm.running_var, norm.weight, norm.bias, False, 0.0, norm.eps)
    return torch.relu(y)


def _pillar_max(x: torch.Tensor, inverse: torch.Tensor, num_pillars: int) -> torch.Tensor:
    """``[M, C]`` per-pillar maximum of ``x [P, C]``."""
    index = inverse.unsqueeze(1).expand(-1, x.shape[1])
    return x.new_zeros(num_pillars, x.shape[1]).scatter_reduce(0, index, x, "amax",
                                                               include_self=False)


def plain_pillarize(points: torch.Tensor, grid: PolarGrid, pillar_net) -> PlainPillars:
    """Canvas ``[1, C1, H, W]`` of ``points [N, 5]`` with the weights of ``pillar_net``
    (a :class:`polarstream.models.pillars.PillarFeatureNet` in eval mode)."""
    rows, cols = grid.shape
    points64 = points.double()
    r, theta = _polar(points64[:, :2], grid)
    row, col = _cells(r, theta, grid)
    z = points64[:, 2]
    inside = (torch.isfinite(points64[:, :3]).all(1)
              & (r >= grid.range_bounds[0]) & (r < grid.range_bounds[1])
              & (theta >= grid.azimuth_bounds[0]) & (theta < grid.azimuth_bounds[1])
              & (z >= grid.z_bounds[0]) & (z < grid.z_bounds[1]))
    kept = inside.nonzero().squeeze(1)
    key = (row[kept].clamp(max=rows - 1) * cols + col[kept].clamp(max=cols - 1)).long()
    unique_keys, inverse = torch.unique(key, sorted=True, return_inverse=True)
    decorated = _decorations(points64[kept], r[kept], theta[kept], inverse, unique_keys, grid)
    hidden = _linear_bn_relu(decorated, pillar_net.layer0)
    pooled = _pillar_max(hidden, inverse, unique_keys.shape[0])
    hidden = _linear_bn_relu(torch.cat((hidden, pooled[inverse]), 1), pillar_net.layer1)
    features = _pillar_max(hidden, inverse, unique_keys.shape[0])
    canvas = features.new_zeros(features.shape[1], rows * cols)
    canvas[:, unique_keys] = features.t()
    safe_r, safe_theta = _polar(torch.nan_to_num(points64[:, :2], nan=0.0, posinf=0.0,
                                                 neginf=0.0), grid)
    safe_row, safe_col = _cells(safe_r, safe_theta, grid)
    cells = torch.stack((safe_row.clamp(0, rows - 1), safe_col.clamp(0, cols - 1)), 1).long()
    return PlainPillars(canvas.view(1, -1, rows, cols), cells)
