"""``pillar_decorations``: the pillar feature net's per-point inputs in one fused call."""

from typing import Optional, Union

import torch

from polarstream.ops._library import ops
from polarstream.ops.grids import Grid
from polarstream.ops.pillar_index import PillarIndex
from polarstream.ops.pillar_index_bounded import BoundedPillarIndex

# Channel layout of the output for points (x, y, z, extra...) with E extra columns.
RAW_CHANNELS = ("r", "theta", "z", "x", "y")
RELATIVE_CHANNELS = ("x-mean_x", "y-mean_y", "z-mean_z", "x-centre_x", "y-centre_y",
                     "r-mean_r", "theta-mean_theta", "r-centre_r", "theta-centre_theta")


def pillar_decorations(points: torch.Tensor, index: Union[PillarIndex, BoundedPillarIndex],
                       grid: Grid, check: bool = True,
                       rows: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Decorated point features ``[N, 14 + E]`` for ``points [N, 3 + E]`` (x, y, z, extra...),
    or with ``rows [R]`` (int64 point indices, any order, repeats allowed) those of the points
    it lists, ``[R, 14 + E]``: ``pillar_decorations(points, index, grid)[rows]`` in one pass (no
    gather of the decorated rows, e.g. the kept points in pillar order for the pillar net).

    Channels: ``RAW_CHANNELS``, the E extra columns, then ``RELATIVE_CHANNELS`` (DESIGN.md §2.5):
    offsets from the pillar means of (x, y, z) and (r, theta) and from the pillar centre in
    Cartesian and polar coordinates. theta is in the grid frame (atan2(y, x) - azimuth_offset),
    x and y stay in the points' frame. Relative channels are 0 for points outside the grid; the
    means of a pillar whose segment lists no point are 0 (on every backend).
    With the sector features (x, y, z, intensity, time_lag) this gives the paper's 16 channels.
    ``index`` comes from :func:`pillar_index` or :func:`pillar_index_bounded` on the same points
    and grid. Its segments (and ``rows``, which must be indices of points) are checked as in
    :func:`dynamic_scatter` (one read-back on CUDA); ``check=False`` skips that, with the same
    in-bounds guarantee (a ``rows`` entry is clamped into ``[0, N)``).
    Differentiable with respect to ``points`` (the gradient at r = 0 treats r and theta as
    constant).
    """
    polar, low, high, shape, offset = grid.schema_args()
    return ops.pillar_decorations(points, index.inverse, index.coords, index.order, index.offsets,
                                  polar, low, high, shape, offset, check, rows)


@torch.library.register_fake("polarstream::pillar_decorations")
def _(points, inverse, coords, order, offsets, polar, low, high, shape, azimuth_offset,
      check=True, rows=None):
    count = points.shape[0] if rows is None else rows.shape[0]
    return points.new_empty((count, points.shape[1] + 11))


def _setup(ctx, inputs, output):
    points, inverse, coords, order, offsets = inputs[:5]
    ctx.check = inputs[10]
    rows = inputs[11] if len(inputs) > 11 else None
    ctx.has_rows = rows is not None
    ctx.save_for_backward(points, inverse, order, offsets, rows)


def _backward(ctx, grad):
    points, inverse, order, offsets, rows = ctx.saved_tensors
    if ctx.has_rows:  # each listed row's gradient goes to its point (summed over repeats)
        point_of_row = rows.clamp(0, max(points.shape[0] - 1, 0))
        grad = grad.new_zeros((points.shape[0], grad.shape[1])).index_add_(0, point_of_row, grad)
    num_extra = points.shape[1] - 3
    base = 5 + num_extra
    num_pillars = offsets.shape[0] - 1
    valid = ((inverse >= 0) & (inverse < num_pillars)).unsqueeze(1)
    rel = grad[:, base:].where(valid, 0)
    # Each point's share of the gradient that reaches it through its pillar's means.
    mean_channels = rel[:, [0, 1, 2, 5, 6]].contiguous()
    # summed and divided in at least fp32: a half-type sum over a dense pillar overflows
    wide = mean_channels.to(torch.promote_types(grad.dtype, torch.float32))
    pillar_sums = ops.segment_sum(wide, order, offsets, ctx.check)
    counts = offsets.diff().clamp(min=1).to(wide.dtype)
    pillar_means = (pillar_sums / counts.unsqueeze(1)).to(grad.dtype)
    pillar_means = torch.cat((pillar_means, pillar_means.new_zeros((1, 5))))
    through_mean = pillar_means.index_select(0, inverse.where(valid[:, 0], num_pillars))
    g_x = grad[:, 3] + rel[:, 0] + rel[:, 3] - through_mean[:, 0]
    g_y = grad[:, 4] + rel[:, 1] + rel[:, 4] - through_mean[:, 1]
    g_z = grad[:, 2] + rel[:, 2] - through_mean[:, 2]
    g_r = grad[:, 0] + rel[:, 5] + rel[:, 7] - through_mean[:, 3]
    g_theta = grad[:, 1] + rel[:, 6] + rel[:, 8] - through_mean[:, 4]
    x = points[:, 0].to(grad.dtype)
    y = points[:, 1].to(grad.dtype)
    r2 = x * x + y * y
    safe_r2 = torch.where(r2 > 0, r2, torch.ones_like(r2))
    inv_r = torch.where(r2 > 0, safe_r2.rsqrt(), torch.zeros_like(r2))
    inv_r2 = torch.where(r2 > 0, 1.0 / safe_r2, torch.zeros_like(r2))
    grad_points = torch.cat([
        (g_x + g_r * x * inv_r - g_theta * y * inv_r2).unsqueeze(1),
        (g_y + g_r * y * inv_r + g_theta * x * inv_r2).unsqueeze(1),
        g_z.unsqueeze(1),
        grad[:, 5:base],
    ], dim=1).to(points.dtype)
    return (grad_points,) + (None,) * 11


torch.library.register_autograd("polarstream::pillar_decorations", _backward, setup_context=_setup)
