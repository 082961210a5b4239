"""Han et al.'s stateful RNN (paper §5.2): an LSTM carried from sector to sector within a sweep.

For each sector, block 3's output ``x [B, C, h, w]`` is max-pooled over space to ``[B, C]``,
one ``LSTMCell`` step updates the state ``(h, c)`` carried from the preceding sectors of the
sweep, and the new hidden state, tiled over the map, is fused with ``x`` by a 1x1 conv + BN +
ReLU back to C channels. The state starts from zeros at every sweep.
"""

from typing import Optional, Tuple

import torch
from torch import nn

from polarstream.models.config import BackboneConfig, SectorLSTMConfig


class SectorLSTMState:
    """The LSTM state ``(h, c)``, each ``[B, hidden]``, of the sweep being processed.

    Gradients flow through it while training (the sectors of a sweep form one recurrence);
    ``end_sweep`` and ``reset`` drop it. A missing sector (never run) leaves it as it is; an
    empty sector runs the network and steps it like any other.
    """

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.hidden: Optional[Tuple[torch.Tensor, torch.Tensor]] = None

    def begin_sector(self, sector: int, ego: Optional[torch.Tensor]) -> None:
        """Nothing to prepare: the LSTM reads only what the preceding sectors left."""

    def end_sweep(self) -> None:
        self.reset()

    def nbytes(self) -> int:
        return 0 if self.hidden is None else sum(t.numel() * t.element_size() for t in self.hidden)


class SectorLSTM(nn.Module):
    """``fusion(block, x, state)`` for :class:`RPNBackbone`: acts on the last block's output.

    ``state`` None runs the sector alone (zero initial state, nothing kept).
    """

    def __init__(self, backbone: BackboneConfig, config: SectorLSTMConfig):
        super().__init__()
        channels, hidden = backbone.channels[-1], config.hidden_channels
        self.block = len(backbone.channels) - 1
        self.cell = nn.LSTMCell(channels, hidden)
        self.fuse = nn.Sequential(
            nn.Conv2d(channels + hidden, channels, 1, bias=False),
            nn.BatchNorm2d(channels, eps=backbone.norm_eps, momentum=backbone.norm_momentum),
            nn.ReLU())

    def forward(self, block: int, x: torch.Tensor,
                state: Optional[SectorLSTMState]) -> torch.Tensor:
        if block != self.block:
            return x
        previous = None if state is None else state.hidden
        if previous is not None and previous[0].shape[0] != x.shape[0]:
            raise ValueError(f"the LSTM state holds {previous[0].shape[0]} samples, the sector "
                             f"{x.shape[0]}")
        pooled = x.amax(dim=(2, 3))
        if previous is not None:
            previous = tuple(t.to(pooled.dtype) for t in previous)
        hidden, cell = self.cell(pooled, previous)
        if state is not None:
            state.hidden = (hidden, cell)
        tiled = hidden.to(x.dtype)[:, :, None, None].expand(-1, -1, x.shape[2], x.shape[3])
        return self.fuse(torch.cat((x, tiled), dim=1))
