"""Data order: a fresh order per epoch (a permutation, or a class-balanced draw), sharded over
the processes and resumable mid-epoch."""
from typing import Callable, Dict, Iterator, List, Optional, Sequence, Tuple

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


class RunBatches(Sampler):
    """The batches of a run's remaining epochs, for one DataLoader that serves them all, so that
    its workers prepare the next epoch's first batches while this epoch's last ones train.

    Epoch ``e`` (from ``start_epoch`` to ``epochs - 1``) is this process's share of ``order(e)``
    (:class:`EpochShardSampler`) cut into batches of ``batch_size`` (the last one may be
    short); the first epoch starts at batch ``start_batch`` (resuming). A batch is a list of
    ``(epoch, index)`` keys, so the workers' copies of the dataset augment for each sample's
    epoch (:class:`~polarstream.train.batches.EpochAugmentedSectors`).
    """

    def __init__(self, order: Callable[[int], torch.Tensor], rank: int, world_size: int,
                 batch_size: int, start_epoch: int, start_batch: int, epochs: int):
        self.order, self.rank, self.world_size = order, rank, world_size
        self.batch_size, self.start_epoch, self.start_batch = batch_size, start_epoch, start_batch
        self.epochs = epochs
        self._batches: Dict[int, List[List[Tuple[int, int]]]] = {}  # by epoch, drawn once

    def epoch_batches(self, epoch: int) -> List[List[Tuple[int, int]]]:
        """The batches of ``epoch`` that the run still trains."""
        if epoch not in self._batches:
            start = self.start_batch * self.batch_size if epoch == self.start_epoch else 0
            keys = [(epoch, index) for index in EpochShardSampler(self.order(epoch), self.rank,
                                                                   self.world_size, start)]
            self._batches[epoch] = [keys[k:k + self.batch_size]
                                    for k in range(0, len(keys), self.batch_size)]
        return self._batches[epoch]

    def plan(self) -> Iterator[Tuple[int, bool]]:
        """Per batch of :meth:`__iter__`, in the same order: its epoch and whether it is the
        epoch's last."""
        for epoch in range(self.start_epoch, self.epochs):
            count = len(self.epoch_batches(epoch))
            yield from ((epoch, k == count - 1) for k in range(count))

    def __iter__(self) -> Iterator[List[Tuple[int, int]]]:
        for epoch in range(self.start_epoch, self.epochs):
            yield from self.epoch_batches(epoch)

    def __len__(self) -> int:
        return sum(len(self.epoch_batches(epoch))
                   for epoch in range(self.start_epoch, self.epochs))


def shard_size(num_samples: int, world_size: int) -> int:
    """Samples per process of an epoch of ``num_samples``."""
    return -(-num_samples // world_size)
