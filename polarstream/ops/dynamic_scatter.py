"""Segment reductions of point features into pillars (the second half of dynamic scatter)."""

from typing import NamedTuple, Optional, Tuple, Union

import torch

from polarstream.ops._library import ops


class PillarSegments(NamedTuple):
    """CSR form of a point -> pillar map: pillar p owns ``order[offsets[p]:offsets[p + 1]]``."""

    order: torch.Tensor    # [N_valid] int64, ascending inside each pillar
    offsets: torch.Tensor  # [M + 1] int64


def pillar_segments(inverse: torch.Tensor, num_pillars: int) -> PillarSegments:
    """CSR segments of ``inverse [N]`` (values -1 or in ``[0, num_pillars)``), a stable sort."""
    return PillarSegments(*ops.pillar_segments(inverse, num_pillars))


def dynamic_scatter(
    feats: torch.Tensor,
    inverse: torch.Tensor,
    num_pillars: int,
    reduce: str = "max",
    segments: Optional[PillarSegments] = None,
    check: bool = True,
    argmax: bool = True,
) -> Union[torch.Tensor, Tuple[torch.Tensor, torch.Tensor]]:
    """Reduces ``feats [N, C]`` into ``[num_pillars, C]`` by ``inverse [N]``; -1 rows are ignored.

    reduce="max" returns ``(out, argmax)`` with ``argmax [M, C]`` int64 the lowest point index
    attaining the max (-1 for an empty pillar, whose output is 0); its gradient goes to that point.
    With ``argmax=False`` it returns ``out`` alone (op ``segment_max_values``) and computes the
    argmax only when a gradient can flow (it is what the backward reads), so inference writes no
    ``[M, C]`` int64 tensor.
    reduce="mean" / "sum" return ``out``; the gradient of mean is divided by the pillar's count.
    NaN in ``feats`` propagates: a pillar with a NaN point gets NaN (max takes the first NaN).
    ``segments`` (e.g. ``PillarSegments(index.order, index.offsets)`` from :func:`pillar_index`
    or :func:`pillar_index_bounded`) skips recomputing the CSR form of ``inverse``; it must
    describe the same map. Segments may end before ``order`` does (the entries after
    ``offsets[-1]`` are not read), so the fixed-size form of the bounded index serves as is.
    Malformed segments (offsets not starting at 0, ending after ``len(order)`` or decreasing, or
    an entry inside a segment outside ``[0, N)``) raise an error on every backend: a read-back of
    a few values on CUDA. ``check=False`` skips that check and its synchronisation, for segments
    that are well formed by construction; the kernels then clamp every index they read, so a
    malformed value never reads out of bounds, but its result is unspecified.
    Supports fp16, bf16, fp32 and fp64; sums accumulate in fp32 for the half types, and a mean
    divides in fp32 before it rounds back (a half-type sum may overflow where the mean does not).
    The autograd formulas of the segment ops are registered in C++
    (csrc/autograd/segment_reduce.cpp), so that an eager call stays out of Python.
    """
    if reduce not in ("max", "mean", "sum"):
        raise ValueError(f"reduce must be 'max', 'mean' or 'sum', got {reduce!r}")
    if feats.dim() != 2 or inverse.dim() != 1 or feats.shape[0] != inverse.shape[0]:
        raise ValueError(f"feats must be [N, C] and inverse [N], got {tuple(feats.shape)} and "
                         f"{tuple(inverse.shape)}")
    if segments is None:
        segments = pillar_segments(inverse, num_pillars)
    if reduce == "max":
        if argmax:
            return ops.segment_max(feats, segments.order, segments.offsets, check)
        return ops.segment_max_values(feats, segments.order, segments.offsets, check)
    if reduce == "sum":
        return ops.segment_sum(feats, segments.order, segments.offsets, check)
    # A half-type sum of many points overflows before the division: sum and divide in fp32.
    wide = feats.to(torch.promote_types(feats.dtype, torch.float32))
    out = ops.segment_sum(wide, segments.order, segments.offsets, check)
    counts = segments.offsets.diff().clamp(min=1).to(out.dtype)
    return (out / counts.unsqueeze(1)).to(feats.dtype)


def segment_max_concat(feats: torch.Tensor, offsets: torch.Tensor,
                       check: bool = True) -> torch.Tensor:
    """Each row of ``feats [N, C]`` with its pillar's max beside it: ``[N, 2C]``, for rows grouped
    by pillar (pillar p's rows are ``offsets[p]:offsets[p + 1]``, ``offsets [M + 1]`` int64, as the
    kept points of :func:`pillar_index` or :func:`pillar_index_bounded` are in ``order``).

    Row i is ``feats[i]``, then the channel maxima over the rows of i's pillar (NaN wins), or
    zeros for a row of no pillar (from ``offsets[-1]`` on). Equal to ``cat((feats,
    dynamic_scatter(feats, pillar_of_row, M, "max")[0][pillar_of_row]), 1)`` for the rows of a
    pillar, in one pass with no ``[M, C]`` tensor and no gather. Offsets that do not start at 0,
    decrease or end after N raise an error (a read-back on CUDA); ``check=False`` skips that
    check, and malformed offsets then never read or write out of bounds but leave the covered
    rows unspecified. For inference: it has no gradient, and raises if ``feats`` requires one
    under autograd. fp16, bf16, fp32 and fp64.
    """
    return ops.segment_max_concat(feats, offsets, check)


@torch.library.register_fake("polarstream::pillar_segments")
def _(inverse, num_pillars):
    num_valid = torch.library.get_ctx().new_dynamic_size()
    return (inverse.new_empty((num_valid,), dtype=torch.long),
            inverse.new_empty((num_pillars + 1,), dtype=torch.long))


@torch.library.register_fake("polarstream::segment_max")
def _(feats, order, offsets, check=True):
    shape = (offsets.shape[0] - 1, feats.shape[1])
    return feats.new_empty(shape), feats.new_empty(shape, dtype=torch.long)


@torch.library.register_fake("polarstream::segment_max_values")
def _(feats, order, offsets, check=True):
    return feats.new_empty((offsets.shape[0] - 1, feats.shape[1]))


@torch.library.register_fake("polarstream::segment_max_concat")
def _(feats, offsets, check=True):
    return feats.new_empty((feats.shape[0], 2 * feats.shape[1]))


@torch.library.register_fake("polarstream::segment_sum")
def _(feats, order, offsets, check=True):
    return feats.new_empty((offsets.shape[0] - 1, feats.shape[1]))
