"""``pillar_index_bounded``: the pillar index with fixed-size outputs and device-side counts.

Same assignment as :func:`~polarstream.ops.pillar_index`, but every output has a size known
before the call (from the point count and the capacity), and the counts stay on the device: the
op never waits for the device, so a sector step that uses it can be captured in a CUDA graph.
"""

from typing import NamedTuple, Optional

import torch

from polarstream.ops._library import ops
from polarstream.ops.grids import Grid


class BoundedPillarIndex(NamedTuple):
    """Result of :func:`pillar_index_bounded` for N points and a capacity of P pillars.

    coords:  [P, 3] int32 (batch, row, col) of the first ``num_pillars`` pillars in (batch, row,
             col) order; (-1, -1, -1) in the unused rows.
    inverse: [N] int64 pillar of each point; -1 for points outside the grid, with a non-finite
             coordinate (any non-finite value with ``drop_non_finite``), with a batch index
             outside [0, batch_size), or whose pillar did not fit.
    counts:  [P] int32 points per pillar (0 in the unused rows).
    order:   [N] int64 the kept points grouped by pillar (ascending inside a pillar) in its first
             ``num_points`` entries, -1 after them.
    offsets: [P + 1] int64 start of each pillar's points in ``order``; the unused pillars are empty
             segments at ``num_points``.
    stats:   [4] int64 on the device: (pillars kept, points kept, pillars dropped for lack of
             capacity, points dropped with them).
    """

    coords: torch.Tensor
    inverse: torch.Tensor
    counts: torch.Tensor
    order: torch.Tensor
    offsets: torch.Tensor
    stats: torch.Tensor

    @property
    def capacity(self) -> int:
        return self.coords.shape[0]


def pillar_index_bounded(points: torch.Tensor, grid: Grid, batch_size: int, max_pillars: int,
                         batch: Optional[torch.Tensor] = None,
                         drop_non_finite: bool = False) -> BoundedPillarIndex:
    """Pillars of ``points [N, >=3]`` (x, y, z first; fp16/bf16/fp32/fp64), at most
    ``max_pillars`` (>= 0) of them, for ``batch_size`` samples (``batch [N]`` int32/int64 sample index,
    all 0 when omitted).

    The kept pillars and their points are exactly the first ``max_pillars`` pillars of
    :func:`~polarstream.ops.pillar_index` in (batch, row, col) order: when more cells are occupied,
    the pillars after them are dropped with their points, and ``stats`` counts them. A batch index
    outside ``[0, batch_size)`` drops its point (it is not checked on the host, which would need a
    synchronisation). The work is a dense count table of ``batch_size * rows * cols`` cells (at most
    ``2**31 - 1``), a pass over it and one over the points; there is no sort.

    A point with a non-finite x, y or z is always dropped; with ``drop_non_finite`` so is one with a
    non-finite value in any other column (e.g. a NaN intensity), in the same pass: the pillars are
    then those of the points with every row holding a non-finite value made NaN first.
    """
    polar, low, high, shape, offset = grid.schema_args()
    return BoundedPillarIndex(*ops.pillar_index_bounded(points, batch, polar, low, high, shape,
                                                        offset, batch_size, max_pillars,
                                                        drop_non_finite))


@torch.library.register_fake("polarstream::pillar_index_bounded")
def _(points, batch, polar, low, high, shape, azimuth_offset, batch_size, max_pillars,
      drop_non_finite=False):
    n = points.shape[0]
    long = dict(dtype=torch.long, device=points.device)
    return (points.new_empty((max_pillars, 3), dtype=torch.int32),
            points.new_empty((n,), **long),
            points.new_empty((max_pillars,), dtype=torch.int32),
            points.new_empty((n,), **long),
            points.new_empty((max_pillars + 1,), **long),
            points.new_empty((4,), **long))
