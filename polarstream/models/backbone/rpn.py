"""PointPillars RPN (DESIGN.md §2.6): three strided blocks and three deblocks to stride 4."""

from typing import List, Optional

import torch
from torch import nn

from polarstream.models.backbone.conv_block import PaddedConvBlock
from polarstream.models.backbone.memory import MemoryState
from polarstream.models.backbone.padding import Padding
from polarstream.models.backbone.rpn_inference import InferenceBackbone
from polarstream.models.config import BackboneConfig
from polarstream.nn.fold_chain import require_type


def _conv_norm_relu(conv: nn.Module, channels: int, eps: float, momentum: float) -> nn.Module:
    return nn.Sequential(conv, nn.BatchNorm2d(channels, eps=eps, momentum=momentum), nn.ReLU())


class RPNBackbone(nn.Module):
    """Canvas ``[B, Cin, H, W]`` -> features ``[B, 3 * upsample_channels, H / 4, W / 4]``.

    Blocks at strides 2, 4, 8; deblocks to stride 4: conv 2x2 s2, conv 1x1, deconv 2x2 s2.
    ``conv_strides[l]`` is the stride (relative to the canvas) of the input of 3x3 conv ``l``.
    ``fusion`` (a streaming baseline's memory, :mod:`polarstream.models.backbone.memory`) is
    called as ``fusion(block, x, state)`` on every block's output; what it returns goes on to
    the next block and to the block's deblock.
    """

    def __init__(self, in_channels: int, config: BackboneConfig,
                 fusion: Optional[nn.Module] = None):
        super().__init__()
        eps, momentum = config.norm_eps, config.norm_momentum
        up = config.upsample_channels
        channels_in = (in_channels,) + tuple(config.channels[:-1])
        self.blocks = nn.ModuleList(
            PaddedConvBlock(cin, cout, n, 2, eps, momentum)
            for cin, cout, n in zip(channels_in, config.channels, config.layers))
        c1, c2, c3 = config.channels
        self.deblocks = nn.ModuleList([
            _conv_norm_relu(nn.Conv2d(c1, up, 2, stride=2, bias=False), up, eps, momentum),
            _conv_norm_relu(nn.Conv2d(c2, up, 1, bias=False), up, eps, momentum),
            _conv_norm_relu(nn.ConvTranspose2d(c3, up, 2, stride=2, bias=False), up, eps,
                            momentum),
        ])
        self.out_channels = 3 * up
        strides: List[int] = []
        for block, n in enumerate(config.layers):
            strides += [2 ** block] + [2 ** (block + 1)] * (n - 1)
        self.conv_strides = tuple(strides)
        self.fusion = fusion

    def forward(self, canvas: torch.Tensor, padding: Padding,
                state: Optional[MemoryState] = None) -> torch.Tensor:
        """``state``: the memory state ``fusion`` reads and writes (None: an isolated sector)."""
        x, layer, outputs = canvas, 0, []
        for index, block in enumerate(self.blocks):
            x = block(x, padding, layer)
            layer += len(block.convs)
            if self.fusion is not None:
                x = self.fusion(index, x, state)
            outputs.append(x)
        return torch.cat([deblock(y) for deblock, y in zip(self.deblocks, outputs)], dim=1)

    def inference_form(self, memory_format: torch.memory_format,
                       output_dtype: torch.dtype) -> InferenceBackbone:
        """This backbone (eval mode, without memory fusion) with every batch norm folded into
        its conv, laid out in ``memory_format`` (its features stay in the compute dtype, so
        ``output_dtype`` does not apply); raises ``TypeError`` for a subclass or a memory
        fusion, which it does not cover."""
        require_type(self, RPNBackbone, "backbone")
        return InferenceBackbone(self, memory_format)
