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
        self._rows: Optional[List[torch.Tensor]] = None  # the previous sweep's, this sector's
        self._sector_ids: Optional[torch.Tensor] = None

    def begin_sector(self, sector: int) -> None:
        """Starts sector ``sector``; sectors must come in order 0, 1, 2, ..."""
        if sector != self.sector + 1:
            raise ValueError(f'sector {sector} after sector {self.sector}: train sectors in order')
        self.sector = sector
        self._rows = None

    def _previous_rows(self, layer: int, x: torch.Tensor) -> torch.Tensor:
        """``[B, C, R, W]``: the previous sweep's rows that pad this sector at conv ``layer``
        (row 0 the leading edge; row 1, in sector 0 only, the trailing edge at the seam), warped
        by the ego motion; every conv's in one call at the sector's first conv, with the sector
        index read on the device (no copy from the host, which would wait for the device)."""
        if self._rows is None:
            num_sectors = self.layer_grids[layer].shape[0] // x.shape[2]
            if self._sector_ids is None or self._sector_ids.device != x.device:
                self._sector_ids = torch.arange(num_sectors, device=x.device)
            self._rows = ops.sector_context_rows(
                self.previous, self._sector_ids[self.sector], self.ego, self.layer_grids,
                num_sectors, seam=self.sector == 0)
        return self._rows[layer].to(x.dtype)

    def __call__(self, layer: int, x: torch.Tensor) -> torch.Tensor:
        if self.mode == ContextMode.NONE:
            return ops.context_pad(x, None, None)
        h = x.shape[2]
        trailing, leading = self.trailing[layer], None
        if self.previous is not None:
            rows = self._previous_rows(layer, x)
            leading = rows[:, :, :1]
            if self.sector == 0:
                trailing = rows[:, :, 1:]
        self.trailing[layer] = x[:, :, h - 1:]
        return ops.context_pad(x, None if trailing is None else trailing.to(x.dtype), leading)
