"""Data order: a fresh order per epoch (a permutation, or a class-balanced draw), sharded over
the processes and resumable mid-epoch."""
from typing import Iterator, Optional, Sequence

import numpy as np
import torch
from torch.utils.data import Sampler

from polarstream.data.sampling import class_balanced_indices


def epoch_order(length: int, seed: int, epoch: int,
                sample_classes: Optional[Sequence[np.ndarray]] = None,
                num_classes: int = 10) -> torch.Tensor:
    """Sample indices of one epoch: a permutation of ``range(length)``, or with
    ``sample_classes`` (per sample, its visible box classes) a shuffled class-balanced draw
    (CBGS). Both depend only on ``(seed, epoch)``."""
    if length <= 0:
        raise ValueError('the training split is empty')
    generator = torch.Generator().manual_seed(seed * 100003 + epoch)
    if sample_classes is None:
        return torch.randperm(length, generator=generator)
    indices = class_balanced_indices(sample_classes, num_classes,
                                     np.random.default_rng([seed, epoch]))
    return torch.from_numpy(indices)[torch.randperm(len(indices), generator=generator)]


class EpochShardSampler(Sampler):
    """Process ``rank`` of ``world_size``'s share of an epoch's ``order``.

    The order is padded by wrapping so every process gets ``ceil(len / world_size)`` samples, and
    process r takes every world_size-th one; ``start`` skips the first samples of the share
    (resuming mid-epoch).
    """

    def __init__(self, order: torch.Tensor, rank: int, world_size: int, start: int = 0):
        if not 0 <= rank < world_size:
            raise ValueError(f'rank {rank} outside [0, {world_size})')
        if len(order) == 0:
            raise ValueError('an epoch needs at least one sample')
        total = -(-len(order) // world_size) * world_size
        padded = torch.cat([order] * (-(-total // len(order))))[:total]
        self.indices = padded[rank::world_size][start:].tolist()

    def __len__(self) -> int:
        return len(self.indices)

    def __iter__(self) -> Iterator[int]:
        return iter(self.indices)


def shard_size(num_samples: int, world_size: int) -> int:
    """Samples per process of an epoch of ``num_samples``."""
    return -(-num_samples // world_size)
