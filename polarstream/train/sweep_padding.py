"""Context padding for training one sweep sector by sector (DESIGN.md §3), with gradients.

CPx1: sector i's trailing edge is the last input row of the same conv in sector i-1 of this
sweep, kept *in the graph*, so the loss of sector i trains sector i-1 through its context.
CPx2 adds the leading edge from the previous sweep's conv inputs (computed without gradients by
the streaming context), warped by the ego motion; sector 0's trailing edge also comes from there.
"""
from typing import List, Optional, Sequence

import torch

from polarstream import ops
from polarstream.models.config import ContextMode
from polarstream.ops import PolarGrid


class SweepPadding:
    """``padding(layer, x)`` for the backbone while training the sectors of one sweep in order.

    layer_grids[l]: full-sweep grid of conv l's input; previous[l] ``[B, C, H_l, W_l]``: that
    conv's input in the previous sweep (bidirectional mode; None when there is no previous
    sweep); ego ``[B, 3]``: (dx, dy, dyaw) from current to previous frame coordinates.
    """

    def __init__(self, mode: ContextMode, layer_grids: Sequence[PolarGrid],
                 previous: Optional[Sequence[torch.Tensor]] = None,
                 ego: Optional[torch.Tensor] = None):
        self.mode = ContextMode(mode)
        if previous is not None and self.mode != ContextMode.BIDIRECTIONAL:
            raise ValueError('a previous sweep is only used by the bidirectional context')
        if previous is not None and (ego is None or len(previous) != len(layer_grids)):
            raise ValueError('a previous sweep needs its ego motion and one map per conv')
        self.layer_grids = list(layer_grids)
        self.previous = None if previous is None else [m.detach().float() for m in previous]
        self.ego = None if ego is None else ego.detach().float()
        self.trailing: List[Optional[torch.Tensor]] = [None] * len(self.layer_grids)
        self.sector = -1

    def begin_sector(self, sector: int) -> None:
        """Starts sector ``sector``; sectors must come in order 0, 1, 2, ..."""
        if sector != self.sector + 1:
            raise ValueError(f'sector {sector} after sector {self.sector}: train sectors in order')
        self.sector = sector

    def _warped(self, layer: int, row: int, like: torch.Tensor) -> torch.Tensor:
        rows = torch.tensor([row], dtype=torch.long, device=like.device)
        return ops.warped_rows(self.previous[layer], rows, self.ego,
                               self.layer_grids[layer]).to(like.dtype)

    def __call__(self, layer: int, x: torch.Tensor) -> torch.Tensor:
        if self.mode == ContextMode.NONE:
            return ops.context_pad(x, None, None)
        h = x.shape[2]
        trailing, leading = self.trailing[layer], None
        if self.previous is not None:
            leading = self._warped(layer, (self.sector + 1) * h, x)
            if self.sector == 0:
                trailing = self._warped(layer, -1, x)
        self.trailing[layer] = x[:, :, h - 1:]
        return ops.context_pad(x, None if trailing is None else trailing.to(x.dtype), leading)
