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
    ``pillar_feats`` (a skipped row gets a zero gradient).
    """
    return ops.scatter_to_canvas(pillar_feats, coords, batch_size, height, width, channels_last,
                                 check)


@torch.library.register_fake("polarstream::scatter_to_canvas")
def _(pillar_feats, coords, batch_size, height, width, channels_last, check=True):
    out = pillar_feats.new_empty((batch_size, pillar_feats.shape[1], height, width))
    return out.contiguous(memory_format=torch.channels_last) if channels_last else out


def _setup(ctx, inputs, output):
    ctx.save_for_backward(inputs[1])


def _backward(ctx, grad):
    (coords,) = ctx.saved_tensors
    coords = coords.long()
    batch, channels, height, width = grad.shape
    if grad.numel() == 0:
        return grad.new_zeros((coords.shape[0], channels)), *(None,) * 6
    axes = [(coords[:, k], size) for k, size in zip(range(3), (batch, height, width))]
    inside = torch.stack([(c >= 0) & (c < size) for c, size in axes]).all(0)
    b, row, col = (c.clamp(0, size - 1) for c, size in axes)
    # grad[b, :, row, col] for every pillar -> [M, C], zero for the skipped rows
    picked = grad[b, :, row, col]
    return picked.where(inside.unsqueeze(1), 0), *(None,) * 6


torch.library.register_autograd("polarstream::scatter_to_canvas", _backward, setup_context=_setup)
