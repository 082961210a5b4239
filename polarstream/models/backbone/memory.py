"""The recurrent memory of the streaming baselines: the state's interface and the strides.

The fusion module a backbone calls on every block output (its weights are part of the model)
and the state it reads and writes (which belongs to whoever runs the sectors in order: the
streaming runtime, or the training loss for one sweep) are chosen by ``config.memory``
(:data:`polarstream.models.registry.MEMORIES`).
"""

from typing import Optional, Protocol

import torch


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
