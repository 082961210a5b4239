"""``scatter_to_canvas``: pillar features -> dense bird's-eye-view canvas."""

import torch

from polarstream.ops._library import ops


def scatter_to_canvas(pillar_feats: torch.Tensor, coords: torch.Tensor, batch_size: int,
                      height: int, width: int, channels_last: bool = False) -> torch.Tensor:
    """Writes ``pillar_feats [M, C]`` at ``coords [M, 3]`` (batch, row, col) of a zero canvas.

    Returns ``[batch_size, C, height, width]`` (in channels_last memory order when asked). Coords
    must be unique (as :func:`pillar_index` returns them) and inside the canvas; a coordinate
    outside raises an error (int32 and int64 coords alike, checked before any narrowing).
    Differentiable with respect to ``pillar_feats``.
    """
    return ops.scatter_to_canvas(pillar_feats, coords, batch_size, height, width, channels_last)


@torch.library.register_fake("polarstream::scatter_to_canvas")
def _(pillar_feats, coords, batch_size, height, width, channels_last):
    out = pillar_feats.new_empty((batch_size, pillar_feats.shape[1], height, width))
    return out.contiguous(memory_format=torch.channels_last) if channels_last else out


def _setup(ctx, inputs, output):
    ctx.save_for_backward(inputs[1])


def _backward(ctx, grad):
    (coords,) = ctx.saved_tensors
    coords = coords.long()
    # grad[b, :, row, col] for every pillar -> [M, C]
    return grad[coords[:, 0], :, coords[:, 1], coords[:, 2]], None, None, None, None, None


torch.library.register_autograd("polarstream::scatter_to_canvas", _backward, setup_context=_setup)
