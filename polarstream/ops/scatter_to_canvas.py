"""``scatter_to_canvas``: pillar features -> dense bird's-eye-view canvas, and
``segment_max_to_canvas``: the pillar max and the scatter in one pass, for inference."""

from typing import Union

import torch

from polarstream.ops._library import ops
from polarstream.ops.dynamic_scatter import PillarSegments


def scatter_to_canvas(pillar_feats: torch.Tensor, coords: torch.Tensor, batch_size: int,
                      height: int, width: int, channels_last: bool = False,
                      check: bool = True) -> torch.Tensor:
    """Writes ``pillar_feats [M, C]`` at ``coords [M, 3]`` (batch, row, col) of a zero canvas.

    Returns ``[batch_size, C, height, width]`` (in channels_last memory order when asked). Coords
    must be unique (as :func:`pillar_index` returns them) and inside the canvas; a row of batch
    index -1 is unused and skipped (the unused rows of :func:`pillar_index_bounded`). Any other
    coordinate outside raises an error (int32 and int64 coords alike, checked before any
    narrowing): a read-back on CUDA. ``check=False`` skips that check and its synchronisation;
    every row outside the canvas is then skipped. Differentiable with respect to
    ``pillar_feats`` (a skipped row gets a zero gradient; the autograd formula is registered in
    C++, csrc/autograd/scatter_to_canvas.cpp).
    """
    return ops.scatter_to_canvas(pillar_feats, coords, batch_size, height, width, channels_last,
                                 check)


def segment_max_to_canvas(feats: torch.Tensor, segments: Union[PillarSegments, torch.Tensor],
                          coords: torch.Tensor, batch_size: int, height: int, width: int,
                          channels_last: bool = False, check: bool = True) -> torch.Tensor:
    """``scatter_to_canvas(dynamic_scatter(feats, ..., "max", segments)[0], coords, ...)`` in one
    pass: the max of ``feats [N, C]`` over each pillar's segment goes straight to its cell, with
    no ``[M, C]`` features and no argmax in between. Same values bit for bit, same rules for the
    segments and coords (``coords [M, 3]``) and for ``check``.

    ``segments``: a :class:`~polarstream.ops.PillarSegments` (``offsets [M + 1]`` into its
    ``order``), or ``offsets [M + 1]`` alone when the rows of ``feats`` are grouped by pillar
    already (pillar p owns rows ``offsets[p]:offsets[p + 1]``, as
    :func:`~polarstream.ops.segment_max_concat` takes them; with ``check`` they must start at 0,
    never decrease and end at most at N).

    For inference: it has no gradient, and raises if ``feats`` requires one under autograd. On
    CUDA a channels_last canvas is written a pillar's C contiguous values at a time (from grouped
    rows by lane groups that keep several of a pillar's rows in flight); a contiguous one through
    a shared-memory tile of 32 pillars x 32 channels.
    """
    order, offsets = (None, segments) if isinstance(segments, torch.Tensor) else segments
    return ops.segment_max_to_canvas(feats, order, offsets, coords, batch_size, height, width,
                                     channels_last, check)


def _empty_canvas(like: torch.Tensor, batch_size, channels, height, width, channels_last):
    out = like.new_empty((batch_size, channels, height, width))
    return out.contiguous(memory_format=torch.channels_last) if channels_last else out


@torch.library.register_fake("polarstream::scatter_to_canvas")
def _(pillar_feats, coords, batch_size, height, width, channels_last, check=True):
    return _empty_canvas(pillar_feats, batch_size, pillar_feats.shape[1], height, width,
                         channels_last)


@torch.library.register_fake("polarstream::segment_max_to_canvas")
def _(feats, order, offsets, coords, batch_size, height, width, channels_last, check=True):
    return _empty_canvas(feats, batch_size, feats.shape[1], height, width, channels_last)
