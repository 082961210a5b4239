"""Cartesian sector rectangles: the grid a Cartesian-pillar model uses for one of n sectors.

Like every sector, a Cartesian sector is processed in the canonical frame of sector 0 (its points
rotated by ``-i * D``, DESIGN.md §1). Its grid is the minimal axis-aligned rectangle of whole
cells of the full-sweep grid's lattice that encloses sector 0's wedge: the part of the full grid's
(x, y) rectangle whose azimuth lies in ``[THETA_MIN, THETA_MIN + D)`` (the band read as real
angles, so it includes the 0.0072 rad beyond -pi that the polar sectors also cover). The
rectangle is then widened to a multiple of ``multiple`` cells per side (the backbone's deepest
stride), the extra cells split between the two ends (the lower end takes the smaller half).

Every point of a rotated sector closer to the sensor than the full grid's nearest edge (51.2 m
for the paper grid) lies inside the rectangle; points of other sectors that rotate out of it
(the grid's far corners) are dropped, as points beyond the polar grid's range are.
"""

import math
from dataclasses import replace
from typing import Tuple

import numpy as np

from polarstream.data.sectors import THETA_MIN, sector_width
from polarstream.ops import CartesianGrid

SNAP = 1e-9  # cells: bounds this close to a lattice line are on it (floating-point noise)


def _ray_exit(grid: CartesianGrid, angle: float) -> Tuple[float, float]:
    """Where the ray from the origin at ``angle`` leaves the grid's (x, y) rectangle."""
    c, s = math.cos(angle), math.sin(angle)
    steps = []
    for direction, (low, high) in ((c, grid.x_bounds), (s, grid.y_bounds)):
        if direction > 0:
            steps.append(high / direction)
        elif direction < 0:
            steps.append(low / direction)
    t = min(steps)
    return t * c, t * s


def canonical_wedge(grid: CartesianGrid, num_sectors: int) -> np.ndarray:
    """Vertices ``[K, 2]`` (x, y) of sector 0's wedge of ``grid`` (a convex polygon).

    The origin, the two boundary rays' exits from the grid rectangle, and the rectangle's corners
    whose azimuth (taken modulo 2 pi into the band) lies inside the band. Needs n >= 2.
    """
    if num_sectors < 2:
        raise ValueError("a wedge needs at least 2 sectors (n = 1 is the whole grid)")
    low, high = THETA_MIN, THETA_MIN + sector_width(num_sectors)
    vertices = [(0.0, 0.0), _ray_exit(grid, low), _ray_exit(grid, high)]
    for x in grid.x_bounds:
        for y in grid.y_bounds:
            angle = math.atan2(y, x)
            angle += 2 * math.pi * math.ceil((low - angle) / (2 * math.pi))  # into [low, low+2pi)
            if angle < high:
                vertices.append((x, y))
    return np.array(vertices, dtype=np.float64)


def _cell_span(low: float, high: float, origin: float, step: float) -> Tuple[int, int]:
    """Cells ``[first, end)`` of a lattice (``origin + k * step``) whose union covers [low, high]."""
    first = math.floor((low - origin) / step + SNAP)
    end = math.ceil((high - origin) / step - SNAP)
    return first, max(end, first + 1)


def _widen(first: int, end: int, multiple: int) -> Tuple[int, int]:
    extra = -(end - first) % multiple
    return first - extra // 2, end + extra - extra // 2


def wedge_cells(grid: CartesianGrid, num_sectors: int) -> Tuple[Tuple[int, int], Tuple[int, int]]:
    """``((col_first, col_end), (row_first, row_end))``: the lattice cells of the minimal
    rectangle around sector 0's wedge, before widening (indices of the full grid's lattice)."""
    vertices = canonical_wedge(grid, num_sectors)
    dx, dy = grid.cell_size
    cols = _cell_span(vertices[:, 0].min(), vertices[:, 0].max(), grid.x_bounds[0], dx)
    rows = _cell_span(vertices[:, 1].min(), vertices[:, 1].max(), grid.y_bounds[0], dy)
    return cols, rows


def cartesian_sector_grid(grid: CartesianGrid, num_sectors: int, multiple: int) -> CartesianGrid:
    """The canonical sector's grid: ``grid`` itself for n = 1, else the wedge's rectangle with
    both sides widened to a multiple of ``multiple`` cells (same cell size and lattice)."""
    if not (grid.x_bounds[0] < 0 < grid.x_bounds[1] and grid.y_bounds[0] < 0 < grid.y_bounds[1]):
        raise ValueError(f"the sensor (origin) must lie inside the Cartesian grid, got x "
                         f"{grid.x_bounds} and y {grid.y_bounds}")
    if num_sectors == 1:
        return grid
    (c0, c1), (r0, r1) = (_widen(*span, multiple) for span in wedge_cells(grid, num_sectors))
    dx, dy = grid.cell_size
    x0, y0 = grid.x_bounds[0], grid.y_bounds[0]
    return replace(grid, x_bounds=(x0 + c0 * dx, x0 + c1 * dx),
                   y_bounds=(y0 + r0 * dy, y0 + r1 * dy), shape=(r1 - r0, c1 - c0))
