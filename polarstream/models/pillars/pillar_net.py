"""Dynamic-pillar feature net (DESIGN.md §2.4-2.5) on a polar or Cartesian grid."""

from typing import Optional

import torch
from torch import nn

from polarstream.models.config import PillarConfig
from polarstream.models.pillars.pillar_canvas import NUM_DECORATIONS, Pillars, pillar_canvas
from polarstream.models.pillars.pillar_net_inference import InferencePillarNet
from polarstream.nn.fold_chain import require_type
from polarstream.ops import Grid


class PillarFeatureNet(nn.Module):
    """Points ``[N, 5]`` (x, y, z, intensity, time_lag) -> canvas ``[B, channels[1], H, W]``.

    Every point inside ``grid`` is used; points outside it or with any non-finite value (x, y, z,
    intensity or time lag) are dropped. Two layers:
    Linear(16 -> c0) + BN + ReLU, pillar max, concat (2 * c0), Linear(2 * c0 -> c1) + BN + ReLU,
    pillar max. BatchNorm statistics are over the points kept.
    """

    def __init__(self, config: PillarConfig):
        super().__init__()
        c0, c1 = config.channels
        norm = dict(eps=config.norm_eps, momentum=config.norm_momentum)
        self.out_channels = c1
        self.max_pillars = config.max_pillars
        self.layer0 = nn.Sequential(nn.Linear(NUM_DECORATIONS, c0, bias=False),
                                    nn.BatchNorm1d(c0, **norm), nn.ReLU())
        self.layer1 = nn.Sequential(nn.Linear(2 * c0, c1, bias=False),
                                    nn.BatchNorm1d(c1, **norm), nn.ReLU())

    def forward(self, points: torch.Tensor, grid: Grid, batch_size: int = 1,
                batch: Optional[torch.Tensor] = None) -> Pillars:
        """``points [N, 5]`` in the grid's frame, ``batch [N]`` sample index (all 0 if None)."""
        return pillar_canvas(self.layer0, self.layer1, points, grid, batch_size, batch)

    def inference_form(self, memory_format: torch.memory_format,
                       output_dtype: torch.dtype) -> nn.Module:
        """This net (eval mode) with its batch norms folded into the linears, on the bounded
        pillar index (fixed shapes, no host synchronisation; points indexed at full precision;
        the canvas in ``memory_format``; ``output_dtype`` does not apply to it); raises
        ``TypeError`` for a subclass, which it does not cover."""
        require_type(self, PillarFeatureNet, "pillar_net")
        return InferencePillarNet(self, memory_format)
