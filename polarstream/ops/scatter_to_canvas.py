"""``scatter_to_canvas``: pillar features -> dense bird's-eye-view canvas."""

import torch

from polarstream.ops._library import ops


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


@torch.library.register_fake("polarstream::scatter_to_canvas")
def _(pillar_feats, coords, batch_size, height, width, channels_last, check=True):
    out = pillar_feats.new_empty((batch_size, pillar_feats.shape[1], height, width))
    return out.contiguous(memory_format=torch.channels_last) if channels_last else out
