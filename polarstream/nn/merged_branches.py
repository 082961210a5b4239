"""Sibling conv branches that read the same input, run as two convs instead of two each."""

from typing import List, Optional, Sequence

import torch
from torch import nn

from polarstream.nn.separate_bias import bias_in_relu_pass, conv_output, conv_relu


def mergeable(chain: nn.Sequential) -> bool:
    """Whether ``chain`` is ``conv, ReLU, conv`` with plain 'same' convs (stride 1, no groups,
    no dilation, zero padding of ``k // 2``): what :class:`MergedConvBranches` merges."""
    if [type(m) for m in chain] != [nn.Conv2d, nn.ReLU, nn.Conv2d]:
        return False
    return all(conv.stride == (1, 1) and conv.dilation == (1, 1) and conv.groups == 1
               and conv.padding_mode == "zeros" and conv.kernel_size[0] == conv.kernel_size[1]
               and conv.padding == (conv.kernel_size[0] // 2,) * 2 and conv.kernel_size[0] % 2
               for conv in (chain[0], chain[2]))


class MergedConvBranches(nn.Module):
    """``[B, Cin, H, W]`` -> ``[B, sum(Cout_i), H, W]``: the maps of the branches
    ``conv_i, ReLU, conv'_i`` stacked in channels in the branches' order (``split`` cuts them
    apart), in two convs: the first convs side by side (one conv to ``sum(C_i)`` hidden
    channels, then one ReLU) and the second ones as one conv with a block-diagonal kernel
    (branch i's outputs read only branch i's hidden channels; the other weights are zero).
    Branches must pass :func:`mergeable` with the same input channels and kernel sizes.

    The zero blocks add exact zeros, so finite features give the branches' results (up to the
    summation order); a non-finite hidden value (an overflow) turns every branch's output at
    that cell non-finite, not only its own branch's.
    """

    def __init__(self, branches: Sequence[nn.Sequential]):
        super().__init__()
        if not branches or not all(mergeable(b) for b in branches):
            raise ValueError("every branch must be conv, ReLU, conv with plain 'same' convs")
        firsts, seconds = [b[0] for b in branches], [b[2] for b in branches]
        for convs in (firsts, seconds):
            if len({c.kernel_size for c in convs}) != 1:
                raise ValueError("the branches' convs at the same depth must share a kernel size")
        if len({c.in_channels for c in firsts}) != 1:
            raise ValueError("the branches must read the same input channels")
        if any(f.out_channels != s.in_channels for f, s in zip(firsts, seconds)):
            raise ValueError("a branch's second conv must read its first conv's outputs")
        self.out_channels: List[int] = [s.out_channels for s in seconds]
        self.first = self._side_by_side(firsts)
        self.second = self._block_diagonal(firsts, seconds)
        # the first conv's bias added in the ReLU's pass (polarstream.nn.separate_bias): None on
        # a GPU only, True / False always / never
        self.separate_bias: Optional[bool] = None

    @staticmethod
    @torch.no_grad()
    def _side_by_side(convs) -> nn.Conv2d:
        w = torch.cat([c.weight for c in convs])
        conv = nn.Conv2d(convs[0].in_channels, w.shape[0], convs[0].kernel_size,
                         padding=convs[0].padding).to(w)
        conv.weight.copy_(w)
        conv.bias.copy_(torch.cat([c.bias if c.bias is not None else w.new_zeros(c.out_channels)
                                   for c in convs]))
        return conv

    @staticmethod
    @torch.no_grad()
    def _block_diagonal(firsts, seconds) -> nn.Conv2d:
        hidden = sum(c.out_channels for c in firsts)
        like = seconds[0].weight
        conv = nn.Conv2d(hidden, sum(c.out_channels for c in seconds), seconds[0].kernel_size,
                         padding=seconds[0].padding).to(like)
        conv.weight.zero_()
        row = col = 0
        for first, second in zip(firsts, seconds):
            conv.weight[row:row + second.out_channels, col:col + first.out_channels] = second.weight
            row, col = row + second.out_channels, col + first.out_channels
        conv.bias.copy_(torch.cat([c.bias if c.bias is not None else like.new_zeros(c.out_channels)
                                   for c in seconds]))
        return conv

    def forward(self, x: torch.Tensor, dtype: Optional[torch.dtype] = None) -> torch.Tensor:
        """The stacked maps; with ``dtype``, contiguous in that dtype (on a GPU the second conv's
        bias is added in the pass that converts them: :func:`~polarstream.nn.separate_bias.
        conv_output`)."""
        separate = bias_in_relu_pass(x, self.separate_bias)
        activated = conv_relu(self.first, x, separate)
        if dtype is None:
            return self.second(activated)
        return conv_output(self.second, activated, dtype, separate)

    def split(self, maps: torch.Tensor) -> List[torch.Tensor]:
        """The branches' maps, channel slices (views) of ``forward``'s output."""
        return list(maps.split(self.out_channels, 1))
