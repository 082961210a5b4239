"""The recurrent memory of the streaming baselines: the backbone's fusion module and its state.

:func:`memory_fusion` builds the module the backbone calls on every block output (its weights
are part of the model); :func:`memory_state` builds the state it reads and writes, which
belongs to whoever runs the sectors in order (the streaming runtime, or the training loss for
one sweep). Both are None for ``MemoryMode.NONE``.
"""

from typing import Optional, Protocol, Union

import torch
from torch import nn

from polarstream.models.backbone.sector_lstm import SectorLSTM, SectorLSTMState
from polarstream.models.backbone.sweep_memory import SweepMemoryFusion, SweepMemoryState
from polarstream.models.config import MemoryMode, ModelConfig
from polarstream.models.geometry import grid_at_stride


class MemoryState(Protocol):
    """What the runner of a stream calls around the sectors of each sweep."""

    def reset(self) -> None:
        """Forgets the stream."""

    def begin_sector(self, sector: int, ego: Optional[torch.Tensor]) -> None:
        """Sector ``sector`` (increasing within a sweep) comes next; ``ego [B, 3]`` current ->
        previous sweep coordinates, or None."""

    def end_sweep(self) -> None:
        """The sweep is over."""

    def nbytes(self) -> int:
        """Bytes of the tensors held."""


def block_stride(block: int) -> int:
    """Stride of block ``block``'s output relative to the canvas (every block halves)."""
    return 2 ** (block + 1)


def memory_fusion(config: ModelConfig) -> Optional[nn.Module]:
    """The backbone's fusion module for ``config.memory``."""
    if config.memory == MemoryMode.SECTOR_LSTM:
        return SectorLSTM(config.backbone, config.sector_lstm)
    if config.memory == MemoryMode.SWEEP_MEMORY:
        return SweepMemoryFusion(config.backbone, config.sweep_memory)
    return None


def memory_state(config: ModelConfig) -> Optional[Union[SectorLSTMState, SweepMemoryState]]:
    """A fresh state for a stream (or one training sweep) of ``config``'s network."""
    if config.memory == MemoryMode.SECTOR_LSTM:
        return SectorLSTMState()
    if config.memory == MemoryMode.SWEEP_MEMORY:
        grids = {b: grid_at_stride(config.sector_grid, block_stride(b))
                 for b in config.sweep_memory.blocks}
        return SweepMemoryState(grids, config.num_sectors)
    return None
