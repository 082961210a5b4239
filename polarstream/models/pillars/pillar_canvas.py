"""The two-layer dynamic-pillar net's computation (DESIGN.md §2.4-2.5), shared by
:class:`~polarstream.models.pillars.PillarFeatureNet` and its inference form."""

from typing import NamedTuple, Optional, Union

import torch
from torch import nn

from polarstream import ops
from polarstream.ops import BoundedPillarIndex, Grid, PillarIndex, PillarSegments

NUM_POINT_FEATURES = 5  # x, y, z, intensity, time_lag
NUM_DECORATIONS = 16


class Pillars(NamedTuple):
    """Output of a pillar net for N points, M pillars and a ``[B, C, H, W]`` canvas.

    canvas: [B, C, H, W] pillar features on the grid (zeros where no pillar).
    index:  the :class:`~polarstream.ops.PillarIndex` of the points (inverse -1 for dropped
            points), or the :class:`~polarstream.ops.BoundedPillarIndex` of a bounded pillar net.
    """

    canvas: torch.Tensor
    index: Union[PillarIndex, BoundedPillarIndex]


def drop_non_finite_points(points: torch.Tensor) -> torch.Tensor:
    """``points [N, F]`` with every row that holds a non-finite value set to NaN, which the pillar
    index drops: a NaN or inf intensity or time lag never reaches a pillar's features."""
    # x * 0 is 0 exactly when x is finite (NaN for inf and NaN): two ops, where isfinite is four
    finite = (points * 0).eq(0).all(1, keepdim=True)
    return points.where(finite, float("nan"))


def _checked_points(points: torch.Tensor, point_dtype: Optional[torch.dtype]) -> torch.Tensor:
    """``points`` after a check of their shape, in ``point_dtype`` (None: as they are)."""
    if points.dim() != 2 or points.shape[1] != NUM_POINT_FEATURES:
        raise ValueError(f"points must be [N, {NUM_POINT_FEATURES}] (x, y, z, intensity, "
                         f"time_lag), got {tuple(points.shape)}")
    return points if point_dtype is None else points.to(point_dtype)


def _pooled_canvas(layer0: nn.Module, layer1: nn.Module, points: torch.Tensor, grid: Grid,
                   index: Union[PillarIndex, BoundedPillarIndex], rows: torch.Tensor,
                   num_pillars: int, batch_size: int, dtype: Optional[torch.dtype],
                   channels_last: bool = False) -> Pillars:
    """The two layers on ``points[rows]`` (``rows [K]``: the kept points in pillar order, so that
    pillar p's segment is ``[offsets[p], offsets[p + 1])`` of them). The index comes from our own
    pillar index, so its segments and coords are well formed by construction: the ops skip their
    value checks (``check=False``) and with them every read-back. With no gradient to flow, the
    first max is written beside each row (:func:`~polarstream.ops.segment_max_concat`) and the
    last one straight into the canvas (:func:`~polarstream.ops.segment_max_to_canvas`): no
    argmax, no ``[M, C]`` features and no gather in between."""
    decorated = ops.pillar_decorations(points, index, grid, check=False, rows=rows)
    if dtype is not None:
        decorated = decorated.to(dtype)
    hidden = layer0(decorated)
    height, width = grid.shape
    if not (torch.is_grad_enabled() and hidden.requires_grad):
        # each row beside its pillar's max in one pass: no [M, C] maxima, no gather, no cat
        hidden = layer1(ops.segment_max_concat(hidden, index.offsets, check=False))
        canvas = ops.segment_max_to_canvas(hidden, index.offsets, index.coords, batch_size,
                                           height, width, channels_last, check=False)
        return Pillars(canvas, index)
    segments = PillarSegments(torch.arange(rows.shape[0], device=points.device), index.offsets)
    inverse = index.inverse.index_select(0, rows).clamp(min=0)
    pooled = ops.dynamic_scatter(hidden, inverse, num_pillars, "max", segments, check=False,
                                 argmax=False)
    hidden = layer1(torch.cat((hidden, pooled.index_select(0, inverse)), dim=1))
    features = ops.dynamic_scatter(hidden, inverse, num_pillars, "max", segments, check=False,
                                   argmax=False)
    canvas = ops.scatter_to_canvas(features, index.coords, batch_size, height, width,
                                   channels_last, check=False)
    return Pillars(canvas, index)


def pillar_canvas(layer0: nn.Module, layer1: nn.Module, points: torch.Tensor, grid: Grid,
                  batch_size: int = 1, batch: Optional[torch.Tensor] = None,
                  point_dtype: Optional[torch.dtype] = None,
                  dtype: Optional[torch.dtype] = None) -> Pillars:
    """The two-layer pillar net on ``points [N, 5]`` (``batch [N]`` sample index, all 0 if None).

    Pillar index -> decorations ``[K, 16]`` of the K kept points -> ``layer0`` (16 -> c0) ->
    pillar max -> concat (2 * c0) -> ``layer1`` (2 * c0 -> c1) -> pillar max -> canvas
    ``[B, c1, H, W]``. ``point_dtype``: the points are cast to it before indexing; ``dtype``: the
    decorations are cast to it before ``layer0`` (None: no cast).
    """
    points = drop_non_finite_points(_checked_points(points, point_dtype))
    index = ops.pillar_index(points, grid, batch)
    # index.order lists the kept points grouped by pillar
    return _pooled_canvas(layer0, layer1, points, grid, index, index.order, index.num_pillars,
                          batch_size, dtype)


def pillar_capacity(num_points: int, grid: Grid, batch_size: int,
                    max_pillars: Optional[int] = None) -> int:
    """Pillars a bounded pillar net keeps for ``num_points`` points: ``max_pillars``, or when it
    is None as many as can be occupied (``min(num_points, batch_size * rows * cols)``), so that
    nothing is ever dropped. Known on the host before the points are looked at."""
    rows, cols = grid.shape
    # sym_min keeps a symbolic point count symbolic under torch.compile / torch.export
    bound = torch.sym_min(num_points, batch_size * rows * cols)
    return bound if max_pillars is None else torch.sym_min(bound, max_pillars)


def bounded_pillar_canvas(layer0: nn.Module, layer1: nn.Module, points: torch.Tensor, grid: Grid,
                          batch_size: int = 1, batch: Optional[torch.Tensor] = None,
                          max_pillars: Optional[int] = None,
                          point_dtype: Optional[torch.dtype] = None,
                          dtype: Optional[torch.dtype] = None,
                          channels_last: bool = False) -> Pillars:
    """:func:`pillar_canvas` with every shape fixed by N and the capacity
    (:func:`pillar_capacity`) and no host synchronisation, for inference (``layer0`` and
    ``layer1`` see all N rows, so they must not normalise over them: folded layers only).

    Pillars beyond the capacity are dropped with their points (``index.stats`` counts them on the
    device); with the default capacity the canvas equals :func:`pillar_canvas`'s. The N rows are
    the points in pillar order, then padding rows (copies of a point) that no segment reads.
    ``channels_last``: the canvas in that memory order (the values do not change). A point with a
    non-finite value is dropped by the index itself (``drop_non_finite``), in the pass that
    indexes it, as :func:`pillar_canvas` drops it before.
    """
    points = _checked_points(points, point_dtype)
    capacity = pillar_capacity(points.shape[0], grid, batch_size, max_pillars)
    index = ops.pillar_index_bounded(points, grid, batch_size, capacity, batch,
                                     drop_non_finite=True)
    return _pooled_canvas(layer0, layer1, points, grid, index, index.order.clamp(min=0),
                          capacity, batch_size, dtype, channels_last)
