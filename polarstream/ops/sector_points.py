"""``sector_points``: a sector's point buffer staged for the sector step in one pass."""

from typing import NamedTuple

import torch

from polarstream.ops._library import ops


class SectorPoints(NamedTuple):
    """canonical [P, F]: the points in the sector's canonical frame; xy [P, 2]: their x, y as
    given (the sweep frame); both NaN past the count."""

    canonical: torch.Tensor
    xy: torch.Tensor


def sector_points(points: torch.Tensor, count: torch.Tensor, sector: torch.Tensor,
                  rotations: torch.Tensor) -> SectorPoints:
    """Stages the fixed-size buffer ``points [P, F]`` (float32 / float64; x, y first) of a sector
    that holds ``count`` points (an int64 tensor of one value: rows from it on are stale):

    - ``xy``: x, y of the rows below ``count``, NaN from it on;
    - ``canonical``: those rows with x, y rotated by ``(c, s) = rotations[sector, :2]`` (cast to
      the points' dtype; ``rotations [S, >= 2]`` float64, ``sector`` an int64 tensor of one
      value) as ``torch.stack((c * x - s * y, s * x + c * y))`` computes it, bit for bit, and
      their other columns as given; the rows from ``count`` on are NaN throughout (what the
      pillar index drops). Non-finite values stay where they are: the pillar net drops such
      rows itself, and the point labels read the coordinates.

    ``count`` and ``sector`` stay on the device and are clamped into ``[0, P]`` and ``[0, S)``:
    nothing is read back, so the step that calls it can be a CUDA graph. No gradient.
    """
    return SectorPoints(*ops.sector_points(points, count, sector, rotations))


@torch.library.register_fake("polarstream::sector_points")
def _(points, count, sector, rotations):
    return torch.empty_like(points, memory_format=torch.contiguous_format), \
        points.new_empty((points.shape[0], 2))
