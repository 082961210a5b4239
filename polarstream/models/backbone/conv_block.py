"""A block of 3x3 convs whose inputs come padded from a :class:`Padding` (context padding)."""

import torch
from torch import nn

from polarstream.models.backbone.padding import Padding


class PaddedConvBlock(nn.Module):
    """3x3 convs (the first with ``stride``), each fed by ``padding`` and followed by BN + ReLU."""

    def __init__(self, in_channels: int, out_channels: int, num_convs: int, stride: int,
                 eps: float, momentum: float):
        super().__init__()
        self.convs = nn.ModuleList(
            nn.Conv2d(in_channels if i == 0 else out_channels, out_channels, 3,
                      stride=stride if i == 0 else 1, padding=0, bias=False)
            for i in range(num_convs))
        self.norms = nn.ModuleList(nn.BatchNorm2d(out_channels, eps=eps, momentum=momentum)
                                   for _ in range(num_convs))

    def forward(self, x: torch.Tensor, padding: Padding, first_layer: int) -> torch.Tensor:
        for i, (conv, norm) in enumerate(zip(self.convs, self.norms)):
            x = torch.relu(norm(conv(padding(first_layer + i, x))))
        return x
