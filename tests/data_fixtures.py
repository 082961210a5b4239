"""Shared fixtures for the data and evaluation tests: one tiny synthetic dataset per session."""
import functools
import os

import pytest
from nuscenes import NuScenes

from polarstream.data.synthetic.generate import SynthConfig, generate_dataset


@functools.lru_cache(maxsize=None)
def _generate(root: str, seed: int) -> str:
    config = SynthConfig(dataroot=root, train_scenes=1, val_scenes=2, keyframes=3, seed=seed,
                         workers=min(3, os.cpu_count() or 1), azimuth_steps=720)
    generate_dataset(config)
    return root


@functools.lru_cache(maxsize=None)
def _session_seed() -> int:
    return int.from_bytes(os.urandom(3), 'little')


@pytest.fixture(scope='module')
def tiny_dataroot(tmp_path_factory):
    """Dataroot of a tiny synthetic dataset (1 train + 2 val scenes, 3 key frames each), generated
    once per session with a fresh seed (printed so a failure can be reproduced)."""
    seed = _session_seed()
    print(f'synthetic dataset seed: {seed}')
    return _generate(str(tmp_path_factory.getbasetemp() / f'synthetic_{seed}'), seed)


@pytest.fixture(scope='module')
def tiny_nusc(tiny_dataroot):
    return NuScenes(version='v1.0-mini', dataroot=tiny_dataroot, verbose=False)


@pytest.fixture(scope='module')
def cache_dir(tmp_path_factory):
    return str(tmp_path_factory.getbasetemp() / 'index_cache')
