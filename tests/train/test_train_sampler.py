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


def test_run_batches_span_the_remaining_epochs_and_mark_their_ends(seed):
    from polarstream.train.sampler import RunBatches

    def order(epoch):
        return epoch_order(5, seed, epoch)

    batches = RunBatches(order, rank=0, world_size=1, batch_size=2, start_epoch=1, start_batch=1,
                         epochs=3)
    got = list(batches)
    first, second = order(1).tolist(), order(2).tolist()
    assert got == [[(1, first[2]), (1, first[3])], [(1, first[4])],
                   [(2, second[0]), (2, second[1])], [(2, second[2]), (2, second[3])],
                   [(2, second[4])]]
    assert list(batches.plan()) == [(1, False), (1, True), (2, False), (2, False), (2, True)]
    assert len(batches) == 5
    # a process's share, as EpochShardSampler cuts it
    shard = RunBatches(order, rank=1, world_size=2, batch_size=2, start_epoch=0, start_batch=0,
                       epochs=1)
    assert [k for batch in shard for _, k in batch] == list(EpochShardSampler(order(0), 1, 2))
    # resumed after an epoch's last batch: nothing left of it
    assert RunBatches(order, 0, 1, 2, 1, 3, 2).epoch_batches(1) == []


def test_batch_keys_carry_their_epoch_into_the_augmentation(tiny_dataroot, cache_dir, seed):
    from polarstream.data.augment import GlobalAugmentation
    from polarstream.data.dataset import LidarKeyframeDataset
    from polarstream.train.batches import EpochAugmentedSectors

    dataset = LidarKeyframeDataset(tiny_dataroot, split="mini_train", nsweeps=1, cache_dir=cache_dir)
    items = EpochAugmentedSectors(dataset, 2, GlobalAugmentation(), seed)
    keyed = items[(3, 1)]["points"]  # items.epoch is still 0: the key's epoch counts
    items.epoch = 3
    assert np.array_equal(keyed, items[1]["points"])
    assert not np.array_equal(keyed, items[(4, 1)]["points"])
