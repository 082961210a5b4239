"""The RPN backbone with plain ops: every 3x3 conv reads its padded input from a padding callback."""

import torch
import torch.nn.functional as F

from plain_pytorch.layers import batch_norm, conv_norm_relu
from polarstream.models.backbone import RPNBackbone


def plain_backbone(canvas: torch.Tensor, backbone: RPNBackbone, padding) -> torch.Tensor:
    """Canvas ``[B, Cin, H, W]`` -> features ``[B, 3 * up, H / 4, W / 4]`` with ``backbone``'s
    weights; ``padding(layer, x)`` gives the ``[B, C, h + 2, w + 2]`` input of 3x3 conv ``layer``."""
    x, layer, outputs = canvas, 0, []
    for block in backbone.blocks:
        for module, norm in zip(block.convs, block.norms):
            x = F.conv2d(padding(layer, x), module.weight, None, module.stride)
            x = torch.relu(batch_norm(x, norm))
            layer += 1
        outputs.append(x)
    first, middle, last = backbone.deblocks
    transposed = last[0]
    up = [conv_norm_relu(outputs[0], first), conv_norm_relu(outputs[1], middle),
          torch.relu(batch_norm(F.conv_transpose2d(outputs[2], transposed.weight, None,
                                                   transposed.stride), last[1]))]
    return torch.cat(up, 1)
