"""Training targets of the detection head on the head grid (DESIGN.md §2.9)."""

import math
from typing import NamedTuple

import numpy as np
import torch

from polarstream.models.config import LossConfig
from polarstream.models.geometry import cell_centres
from polarstream.ops import Grid


class DetectionTargets(NamedTuple):
    """heatmap [B, num_classes, h, w]; regression [B, K, 10] (dx, dy, z, log w, log l, log h,
    vx, vy, sin, cos); cells [B, K] int64 flat cell of each box centre; mask [B, K] bool."""

    heatmap: torch.Tensor
    regression: torch.Tensor
    cells: torch.Tensor
    mask: torch.Tensor


def gaussian_radius(height: float, width: float, min_overlap: float) -> float:
    """Largest centre shift (cells) that keeps IoU >= ``min_overlap`` for a height x width box."""
    o = min_overlap
    b1, c1 = height + width, width * height * (1 - o) / (1 + o)
    r1 = (b1 + math.sqrt(b1 * b1 - 4 * c1)) / 2
    b2, c2 = 2 * (height + width), (1 - o) * width * height
    r2 = (b2 + math.sqrt(b2 * b2 - 16 * c2)) / 2
    b3, c3 = -2 * o * (height + width), (o - 1) * width * height
    r3 = (b3 + math.sqrt(b3 * b3 - 16 * o * c3)) / 2
    return min(r1, r2, r3)


def _draw_gaussian(heatmap: np.ndarray, row: int, col: int, radius: int) -> None:
    sigma = (2 * radius + 1) / 6
    rows, cols = heatmap.shape
    dr = np.arange(max(0, row - radius), min(rows, row + radius + 1)) - row
    dc = np.arange(max(0, col - radius), min(cols, col + radius + 1)) - col
    blob = np.exp(-(dr[:, None] ** 2 + dc[None, :] ** 2) / (2 * sigma * sigma))
    window = heatmap[row + dr[0]:row + dr[-1] + 1, col + dc[0]:col + dc[-1] + 1]
    np.maximum(window, blob, out=window)


def _box_extent_cells(box: np.ndarray, grid: Grid):
    """(row extent, column extent) in cells of the box's four corners, using its heading."""
    cx, cy, _, length, width, _, yaw = box
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]]) * [length / 2, width / 2]
    x = cx + c * local[:, 0] - s * local[:, 1]
    y = cy + s * local[:, 0] + c * local[:, 1]
    if grid.polar:
        dr, dtheta = grid.cell_size
        relative = np.angle(np.exp(1j * (np.arctan2(y, x) - math.atan2(cy, cx))))
        return np.ptp(relative) / dtheta, np.ptp(np.hypot(x, y)) / dr
    dx, dy = grid.cell_size
    return np.ptp(y) / dy, np.ptp(x) / dx


def detection_targets(boxes: torch.Tensor, velocities: torch.Tensor, labels: torch.Tensor,
                      mask: torch.Tensor, head_grid: Grid, num_classes: int,
                      rotation_invariant: bool, config: LossConfig) -> DetectionTargets:
    """Targets of padded canonical-frame boxes ``[B, K, 7]``, velocities ``[B, K, 2]``,
    labels ``[B, K]`` and ``mask [B, K]``; boxes whose centre is off the grid are masked out."""
    batch, k = labels.shape
    rows, cols = head_grid.shape
    centres = cell_centres(head_grid, torch.float64)
    heatmap = np.zeros((batch, num_classes, rows, cols), np.float32)
    regression = np.zeros((batch, k, 10), np.float32)
    cells = np.zeros((batch, k), np.int64)
    valid = np.zeros((batch, k), bool)
    boxes_np, vel_np = boxes.detach().double().cpu().numpy(), velocities.detach().double().cpu().numpy()
    labels_np, mask_np = labels.cpu().numpy(), mask.cpu().numpy()
    for b in range(batch):
        for j in np.flatnonzero(mask_np[b]):
            box, label = boxes_np[b, j], int(labels_np[b, j])
            cx, cy = box[0], box[1]
            if head_grid.polar:
                dr, dtheta = head_grid.cell_size
                u = (math.atan2(cy, cx) - head_grid.azimuth_bounds[0]) / dtheta
                v = (math.hypot(cx, cy) - head_grid.range_bounds[0]) / dr
            else:
                dx, dy = head_grid.cell_size
                u, v = (cy - head_grid.y_bounds[0]) / dy, (cx - head_grid.x_bounds[0]) / dx
            row, col = int(math.floor(u)), int(math.floor(v))
            if not (0 <= row < rows and 0 <= col < cols and 0 <= label < num_classes):
                continue
            extent_rows, extent_cols = _box_extent_cells(box, head_grid)
            radius = max(config.min_radius,
                         int(gaussian_radius(extent_rows, extent_cols, config.gaussian_overlap)))
            _draw_gaussian(heatmap[b, label], row, col, radius)
            heatmap[b, label, row, col] = 1.0
            azimuth = math.atan2(cy, cx) if rotation_invariant else 0.0
            c, s = math.cos(-azimuth), math.sin(-azimuth)
            vx, vy = np.nan_to_num(vel_np[b, j], nan=0.0)
            yaw = box[6] - azimuth
            regression[b, j] = (cx - float(centres.x[row, col]), cy - float(centres.y[row, col]),
                                box[2], math.log(box[4]), math.log(box[3]), math.log(box[5]),
                                c * vx - s * vy, s * vx + c * vy, math.sin(yaw), math.cos(yaw))
            cells[b, j] = row * cols + col
            valid[b, j] = True
    device = boxes.device
    return DetectionTargets(torch.from_numpy(heatmap).to(device),
                            torch.from_numpy(regression).to(device),
                            torch.from_numpy(cells).to(device), torch.from_numpy(valid).to(device))
