"""Fixtures of the data tests: the validation key frames of the tiny synthetic dataset."""

import pytest

from polarstream.data.dataset import LidarKeyframeDataset


@pytest.fixture(scope='module')
def dataset(tiny_dataroot, tiny_nusc, cache_dir):
    return LidarKeyframeDataset(tiny_dataroot, split='mini_val', cache_dir=cache_dir, nusc=tiny_nusc)
