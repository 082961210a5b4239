"""Inference form of the RPN backbone: every conv carries its folded batch norm, channels_last."""

from typing import Any, Optional, Tuple

import torch
from torch import nn

from polarstream import ops
from polarstream.models.backbone.conv_block import PaddedConvBlock
from polarstream.models.backbone.padding import Padding, padded_relu
from polarstream.nn.fold_chain import fold_chain, parameter_dtype, require_children, require_type
from polarstream.nn.separate_bias import bias_in_relu_pass, conv_relu, conv_without_bias


class InferenceBackbone(nn.Module):
    """Canvas ``[B, Cin, H, W]`` -> features ``[B, 3 * up, H / 4, W / 4]`` as
    :class:`RPNBackbone` (without memory fusion) in eval mode computes it, with the same
    ``padding(layer, x)`` contract.

    ``blocks[b][i]`` is (3x3 conv i of block b with its batch norm folded, ReLU); inside a block
    each ReLU writes straight into the next conv's padded input when the padding allows it
    (``padded_relu``), on a GPU with the conv's bias: cuDNN's conv leaves the bias to a separate
    add over the whole output, which the ReLU's pass then does (the same rounding, bit for bit);
    the block's last conv likewise has its bias and ReLU in one pass (``conv_relu``).
    On a GPU the deblocks' bias and ReLU are likewise one pass that writes each deblock's output
    into its channels of the concatenated features (no add, ReLU or cat of their own). On a CPU
    the convs add their own bias, as before. ``separate_bias`` (None: on a GPU) chooses. The
    canvas is cast to the weights' dtype and ``memory_format`` on entry.
    """

    def __init__(self, backbone: nn.Module, memory_format: torch.memory_format):
        super().__init__()
        if getattr(backbone, "fusion", None) is not None:
            raise TypeError(f"backbone has a memory fusion ({type(backbone.fusion).__name__}, a "
                            "streaming baseline's); the inference form supports the backbone "
                            "without memory only")
        require_children(backbone, {"blocks", "deblocks"}, "backbone")
        blocks = []
        for b, block in enumerate(backbone.blocks):
            where = f"backbone.blocks[{b}]"
            require_type(block, PaddedConvBlock, where)
            require_children(block, {"convs", "norms"}, where)
            if len(block.convs) != len(block.norms):
                raise ValueError(f"{where} has {len(block.convs)} convs and "
                                 f"{len(block.norms)} norms")
            blocks.append(nn.ModuleList(
                fold_chain((conv, norm, nn.ReLU()), f"{where}.convs[{i}]")
                for i, (conv, norm) in enumerate(zip(block.convs, block.norms))))
        for chain in (chain for block in blocks for chain in block):
            if len(chain) != 2 or not isinstance(chain[1], nn.ReLU):
                raise TypeError(f"a folded backbone conv must be (conv, ReLU), got {chain}")
        self.blocks = nn.ModuleList(blocks)
        self.deblocks = nn.ModuleList(fold_chain(deblock, f"backbone.deblocks[{i}]")
                                      for i, deblock in enumerate(backbone.deblocks))
        if len(self.deblocks) != len(self.blocks):
            raise ValueError(f"backbone has {len(self.blocks)} blocks and {len(self.deblocks)} "
                             "deblocks")
        self.out_channels = backbone.out_channels
        self.conv_strides: Tuple[int, ...] = tuple(backbone.conv_strides)
        self.memory_format = memory_format
        # the convs' bias added in the ReLU's pass (polarstream.nn.separate_bias): None on a GPU
        # only, True / False always / never
        self.separate_bias: Optional[bool] = None

    def forward(self, canvas: torch.Tensor, padding: Padding, state: Any = None) -> torch.Tensor:
        """``state`` is accepted for :class:`RPNBackbone`'s signature; without a memory fusion
        there is nothing to read or write."""
        x = canvas.to(parameter_dtype(self), memory_format=self.memory_format)
        separate_bias = bias_in_relu_pass(x, self.separate_bias)
        layer, outputs = 0, []
        for block in self.blocks:
            padded = padding(layer, x)
            for i, (conv, _) in enumerate(block):
                if i + 1 < len(block):  # the ReLU writes into the next conv's padded input
                    padded = _conv_into_next_input(padding, layer + 1, conv, padded,
                                                   separate_bias)
                else:  # the block's output, with the bias in the ReLU's pass on a GPU
                    x = conv_relu(conv, padded, separate_bias)
                layer += 1
            outputs.append(x)
        if not separate_bias or not all(_conv_relu(d) for d in self.deblocks):
            return torch.cat([deblock(y) for deblock, y in zip(self.deblocks, outputs)], dim=1)
        return _deblocks_into_one(self.deblocks, outputs, self.memory_format)


def _conv_into_next_input(padding: Padding, layer: int, conv: nn.Conv2d, padded: torch.Tensor,
                          separate_bias: bool) -> torch.Tensor:
    """``padded_relu(padding, layer, conv(padded))``; with ``separate_bias`` the conv runs without
    its bias and the ReLU's pass adds it."""
    if not separate_bias or conv.bias is None:
        return padded_relu(padding, layer, conv(padded))
    return padded_relu(padding, layer, conv_without_bias(conv, padded), conv.bias)


def _conv_relu(chain: nn.Sequential) -> bool:
    """Whether a folded deblock is (conv or transposed conv with a bias, ReLU)."""
    return (len(chain) == 2 and type(chain[0]) in (nn.Conv2d, nn.ConvTranspose2d)
            and chain[0].bias is not None and type(chain[1]) is nn.ReLU)


def _deblocks_into_one(deblocks: nn.ModuleList, inputs, memory_format) -> torch.Tensor:
    """``cat([deblock(x) for ...], dim=1)`` on a GPU: each (conv, ReLU) deblock's conv without
    its bias, then ``fill_context_halo_`` with no halo writes ``relu(y + bias)`` into the
    deblock's channels of the output."""
    outputs = [conv_without_bias(chain[0], x) for chain, x in zip(deblocks, inputs)]
    b, _, h, w = outputs[0].shape
    features = torch.empty(b, sum(y.shape[1] for y in outputs), h, w, dtype=outputs[0].dtype,
                           device=outputs[0].device, memory_format=memory_format)
    start = 0
    for chain, y in zip(deblocks, outputs):
        ops.fill_context_halo_(features[:, start:start + y.shape[1]], None, None, 0, 0,
                               relu_input=y, relu_bias=chain[0].bias)
        start += y.shape[1]
    return features
