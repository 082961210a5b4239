"""Epoch order and its sharding over processes: complete, disjoint, resumable, reproducible."""

import numpy as np
import pytest
import torch

from polarstream.train.sampler import EpochShardSampler, epoch_order, shard_size


def test_shards_cover_the_epoch_and_start_skips_a_prefix(seed):
    order = epoch_order(7, seed, 3)
    assert sorted(order.tolist()) == list(range(7))
    shards = [list(EpochShardSampler(order, rank, 3)) for rank in range(3)]
    assert [len(s) for s in shards] == [shard_size(7, 3)] * 3
    flat = [i for s in zip(*shards) for i in s]
    assert flat[:7] == order.tolist()  # padded by wrapping around
    assert list(EpochShardSampler(order, 1, 3, start=2)) == shards[1][2:]
    with pytest.raises(ValueError, match="rank"):
        EpochShardSampler(order, 3, 3)


def test_orders_depend_only_on_seed_and_epoch(seed):
    assert torch.equal(epoch_order(50, seed, 1), epoch_order(50, seed, 1))
    assert not torch.equal(epoch_order(50, seed, 1), epoch_order(50, seed, 2))
    with pytest.raises(ValueError, match="empty"):
        epoch_order(0, seed, 0)


def test_class_balanced_order_repeats_the_samples_of_rare_classes(seed):
    classes = [np.array([0])] * 8 + [np.array([0, 3])]  # class 3 in one sample of nine
    order = epoch_order(len(classes), seed, 0, classes, num_classes=10)
    counts = np.bincount(order.numpy(), minlength=9)
    assert len(order) == 2 * ((8 + 1 + 1) // 2)  # per class: (9 + 1 holders) / 2 classes
    assert counts[8] >= len(order) // 2  # the only holder of class 3 fills half the epoch
    assert torch.equal(order, epoch_order(len(classes), seed, 0, classes, num_classes=10))
