"""``TrainingCollate`` prepares on the host what the training step would otherwise read back from
the device: the rows of the labelled points and the ego motion between the two sweeps."""

import numpy as np
import pytest
import torch

from polarstream.data.augment import GlobalAugmentation
from polarstream.data.dataset import LidarKeyframeDataset
from polarstream.models import ContextMode, small_config
from polarstream.train.batches import EpochAugmentedSectors, TrainingCollate

pytestmark = pytest.mark.usefixtures("one_thread")


def test_labelled_rows_and_ego_motion_come_with_the_batch(tiny_dataroot, cache_dir, seed):
    config = small_config(4, ContextMode.BIDIRECTIONAL)
    dataset = LidarKeyframeDataset(tiny_dataroot, split="mini_train", nsweeps=2,
                                   with_previous=True, cache_dir=cache_dir)
    items = EpochAugmentedSectors(dataset, config.num_sectors, GlobalAugmentation(), seed)
    batch = TrainingCollate(config)([items[1], items[2]])
    labelled = 0
    for sector in batch["sectors"]:
        rows, labels = sector["seg_rows"], sector["seg_labels"]
        assert rows.dtype == torch.int64
        assert torch.equal(rows, torch.nonzero(labels > 0).squeeze(1))
        labelled += rows.numel()
    assert 0 < labelled < sum(s["seg_labels"].numel() for s in batch["sectors"])
    # (dx, dy, dyaw) maps this sweep's x, y into the previous sweep's frame
    xy = np.random.default_rng(seed).uniform(-50, 50, (20, 2))
    for b, current_from_prev in enumerate(batch["prev_to_current"].numpy()):
        dx, dy, yaw = batch["prev_ego"][b].tolist()
        moved = xy @ np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]]) + [dx, dy]
        homogeneous = np.column_stack([xy, np.zeros(20), np.ones(20)])
        want = (homogeneous @ np.linalg.inv(current_from_prev).T)[:, :2]
        np.testing.assert_allclose(moved, want, atol=1e-6)
    assert batch["prev_ego"].dtype == torch.float64
