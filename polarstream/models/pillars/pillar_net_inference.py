"""Inference form of the pillar feature net: folded linears on the bounded pillar index, points
kept at full precision."""

from typing import Optional

import torch
from torch import nn

from polarstream.models.pillars.pillar_canvas import Pillars, bounded_pillar_canvas
from polarstream.nn.fold_chain import fold_chain, parameter_dtype, require_children
from polarstream.ops import Grid


class InferencePillarNet(nn.Module):
    """Points ``[N, 5]`` -> canvas ``[B, C, H, W]`` in the compute dtype, as
    :class:`~polarstream.models.pillars.PillarFeatureNet` ``net`` in eval mode computes it.

    Pillar indices and decorations are computed from the points in float32 (float64 for a
    float64 network): a bf16 coordinate at 50 m is off by up to 0.1 m, a polar cell's
    width. The decorations are then cast to the compute dtype of the two folded Linear + ReLU.
    Every shape is fixed by the point count and ``max_pillars``
    (:func:`~polarstream.models.pillars.pillar_canvas.bounded_pillar_canvas`): no step waits for
    the device, so a sector step can be captured in a CUDA graph. The canvas comes in
    ``memory_format`` (that of the conv stack), written so by the last pillar max.
    """

    def __init__(self, net: nn.Module,
                 memory_format: torch.memory_format = torch.contiguous_format):
        super().__init__()
        self.channels_last = memory_format == torch.channels_last
        require_children(net, {"layer0", "layer1"}, "pillar_net")
        self.out_channels = net.out_channels
        self.max_pillars = net.max_pillars
        self.layer0 = fold_chain(net.layer0, "pillar_net.layer0")
        self.layer1 = fold_chain(net.layer1, "pillar_net.layer1")

    def forward(self, points: torch.Tensor, grid: Grid, batch_size: int = 1,
                batch: Optional[torch.Tensor] = None) -> Pillars:
        """``points [N, 5]`` in the grid's frame (any float dtype), ``batch [N]`` sample index
        (all 0 if None)."""
        dtype = parameter_dtype(self)
        return bounded_pillar_canvas(self.layer0, self.layer1, points, grid, batch_size, batch,
                                     self.max_pillars,
                                     point_dtype=torch.promote_types(dtype, torch.float32),
                                     dtype=dtype, channels_last=self.channels_last)
