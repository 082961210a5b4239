"""``point_labels``: each point's segmentation label, read from the logits of its cell."""

from typing import Optional, Union

import torch

from polarstream.ops._library import ops
from polarstream.ops.grids import Grid
from polarstream.ops.pillar_index import PillarIndex
from polarstream.ops.pillar_index_bounded import BoundedPillarIndex


def point_labels(points: torch.Tensor, index: Union[PillarIndex, BoundedPillarIndex],
                 logits: torch.Tensor, grid: Grid,
                 batch: Optional[torch.Tensor] = None) -> torch.Tensor:
    """``[N]`` int64: ``1 + argmax`` over the K classes of ``logits [B, K, rows, cols]`` (on
    ``grid``) at each point's cell, in sample ``batch[i]`` (``batch [N]``; all 0 if None).

    ``points [N, >= 2]`` (x, y first, the grid's frame) and ``index`` from
    :func:`pillar_index` or :func:`pillar_index_bounded` on them: a point of a pillar takes the
    pillar's cell; any other point (outside the grid, dropped, or non-finite, whose x and y are
    read as 0) the cell its x, y fall in, clamped into the grid. The argmax keeps the first
    maximum, and a NaN logit wins, as ``torch.argmax``. One launch on a GPU, nothing read back;
    pillar, cell and sample indices out of range are clamped (the CPU computes what the same
    torch operations give). Not differentiable: the training loss reads the logits with
    :func:`polarstream.models.heads.segmentation.point_logits`.
    """
    polar, low, high, shape, offset = grid.schema_args()
    return ops.point_labels(points, index.inverse, index.coords, logits, batch, polar, low, high,
                            shape, offset)


@torch.library.register_fake("polarstream::point_labels")
def _(points, inverse, coords, logits, batch, polar, low, high, shape, azimuth_offset):
    torch._check(points.dim() == 2, lambda: "points must be [N, F]")
    return points.new_empty((points.shape[0],), dtype=torch.int64)
