"""Pillar grids: the polar grid of PolarStream and the Cartesian grid of the baselines.

Both map a point to (row, col) with rows along azimuth (or y) and columns along range (or x), the
canvas layout ``[B, C, H = rows, W = cols]`` used everywhere in polarstream.
"""

from dataclasses import dataclass, replace
from typing import List, Tuple, Union


@dataclass(frozen=True)
class PolarGrid:
    """Polar pillar grid; the defaults are the paper's (512 azimuth rows x 512 range columns).

    A point is inside when ``range_bounds[0] <= r < range_bounds[1]``,
    ``azimuth_bounds[0] <= atan2(y, x) - azimuth_offset < azimuth_bounds[1]`` (no wrapping) and
    ``z_bounds[0] <= z < z_bounds[1]``.
    """

    range_bounds: Tuple[float, float] = (0.3, 50.476)
    azimuth_bounds: Tuple[float, float] = (-3.1488, 3.1488)
    z_bounds: Tuple[float, float] = (-5.0, 3.0)
    shape: Tuple[int, int] = (512, 512)  # (azimuth rows H, range columns W)
    azimuth_offset: float = 0.0

    polar = True

    @property
    def cell_size(self) -> Tuple[float, float]:
        """(range step in metres, azimuth step in radians)."""
        rows, cols = self.shape
        return ((self.range_bounds[1] - self.range_bounds[0]) / cols,
                (self.azimuth_bounds[1] - self.azimuth_bounds[0]) / rows)

    def sector(self, num_sectors: int, index: int = 0) -> "PolarGrid":
        """Grid of one of ``num_sectors`` equal azimuth sectors, in the canonical frame of sector 0.

        The result covers the first ``H / num_sectors`` rows' azimuth span. With ``index = i`` its
        ``azimuth_offset`` is ``i * D`` (D = sector width), so points of sector i given in the
        sweep frame land on the same rows as the same points rotated by ``-i * D``.
        """
        rows, cols = self.shape
        if num_sectors <= 0 or rows % num_sectors:
            raise ValueError(f"num_sectors={num_sectors} must be positive and divide {rows} rows")
        if not 0 <= index < num_sectors:
            raise ValueError(f"sector index {index} is outside [0, {num_sectors})")
        width = (self.azimuth_bounds[1] - self.azimuth_bounds[0]) / num_sectors
        low = self.azimuth_bounds[0]
        return replace(self, azimuth_bounds=(low, low + width), shape=(rows // num_sectors, cols),
                       azimuth_offset=self.azimuth_offset + index * width)

    def downsampled(self, stride: int) -> "PolarGrid":
        """Grid of a feature map at ``stride``: shape ``(H / stride, W / stride)``, same bounds."""
        rows, cols = self.shape
        if stride <= 0 or rows % stride or cols % stride:
            raise ValueError(f"stride={stride} must be positive and divide the shape {self.shape}")
        return replace(self, shape=(rows // stride, cols // stride))

    def schema_args(self) -> Tuple[bool, List[float], List[float], List[int], float]:
        """Arguments (polar, low, high, shape, azimuth_offset) of the native ops."""
        return (True,
                [float(self.range_bounds[0]), float(self.azimuth_bounds[0]), float(self.z_bounds[0])],
                [float(self.range_bounds[1]), float(self.azimuth_bounds[1]), float(self.z_bounds[1])],
                [int(self.shape[0]), int(self.shape[1])], float(self.azimuth_offset))


@dataclass(frozen=True)
class CartesianGrid:
    """Cartesian pillar grid; the defaults are the PointPillars baseline (0.2 m, 512 x 512)."""

    x_bounds: Tuple[float, float] = (-51.2, 51.2)
    y_bounds: Tuple[float, float] = (-51.2, 51.2)
    z_bounds: Tuple[float, float] = (-5.0, 3.0)
    shape: Tuple[int, int] = (512, 512)  # (y rows H, x columns W)

    polar = False

    @property
    def cell_size(self) -> Tuple[float, float]:
        """(x step, y step) in metres."""
        rows, cols = self.shape
        return ((self.x_bounds[1] - self.x_bounds[0]) / cols,
                (self.y_bounds[1] - self.y_bounds[0]) / rows)

    def schema_args(self) -> Tuple[bool, List[float], List[float], List[int], float]:
        """Arguments (polar, low, high, shape, azimuth_offset) of the native ops."""
        return (False,
                [float(self.x_bounds[0]), float(self.y_bounds[0]), float(self.z_bounds[0])],
                [float(self.x_bounds[1]), float(self.y_bounds[1]), float(self.z_bounds[1])],
                [int(self.shape[0]), int(self.shape[1])], 0.0)


Grid = Union[PolarGrid, CartesianGrid]

# Paper constants (DESIGN.md §1).
PAPER_POLAR_GRID = PolarGrid()
PAPER_CARTESIAN_GRID = CartesianGrid()
