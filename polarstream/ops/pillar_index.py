"""``pillar_index``: assigns points to the pillars of a grid (the first half of dynamic scatter)."""

from typing import NamedTuple, Optional

import torch

from polarstream.ops._library import ops
from polarstream.ops.grids import Grid


class PillarIndex(NamedTuple):
    """Result of :func:`pillar_index` for N points and M occupied pillars.

    coords:  [M, 3] int32 (batch, row, col), sorted by (batch, row, col).
    inverse: [N] int64 pillar of each point, -1 for points outside the grid or non-finite.
    counts:  [M] int32 points per pillar.
    order:   [N_valid] int64 indices of the kept points grouped by pillar (ascending inside a
             pillar); with ``offsets`` the CSR form that the reductions consume.
    offsets: [M + 1] int64 start of each pillar's points in ``order``.
    """

    coords: torch.Tensor
    inverse: torch.Tensor
    counts: torch.Tensor
    order: torch.Tensor
    offsets: torch.Tensor

    @property
    def num_pillars(self) -> int:
        return self.coords.shape[0]


def pillar_index(points: torch.Tensor, grid: Grid, batch: Optional[torch.Tensor] = None) -> PillarIndex:
    """Pillar of every point of ``points [N, >=3]`` (x, y, z first; fp16/bf16/fp32/fp64).

    ``batch [N]`` (int32/int64, >= 0) is the sample index of each point (all 0 when omitted).
    Coordinates are computed in float64 on every backend, so CPU and CUDA agree exactly (up to a
    point lying within ~1e-15 rad of an azimuth cell boundary, where atan2 implementations differ).
    A point exactly on an upper bound is outside. On CUDA the output sizes are read back to the
    host once (one synchronisation).

    ``coords`` and ``counts`` are int32, so the op raises (never truncates) unless both grid sides
    and every batch index are at most ``2**31 - 1`` and there are at most ``2**31 - 1`` points;
    it also raises when ``(largest batch index + 1) * rows * cols`` exceeds ``2**40``.
    """
    polar, low, high, shape, offset = grid.schema_args()
    return PillarIndex(*ops.pillar_index(points, batch, polar, low, high, shape, offset))


@torch.library.register_fake("polarstream::pillar_index")
def _(points, batch, polar, low, high, shape, azimuth_offset):
    ctx = torch.library.get_ctx()
    num_pillars = ctx.new_dynamic_size()
    num_valid = ctx.new_dynamic_size()
    n = points.shape[0]
    long = dict(dtype=torch.long, device=points.device)
    return (points.new_empty((num_pillars, 3), dtype=torch.int32),
            points.new_empty((n,), **long),
            points.new_empty((num_pillars,), dtype=torch.int32),
            points.new_empty((num_valid,), **long),
            points.new_empty((num_pillars + 1,), **long))
