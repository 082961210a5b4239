"""Fixtures shared by every test group: a fresh random seed per test, or per module for
module-scoped fixtures (printed, so a failure can be replayed with POLARSTREAM_SEED=<seed>); the
tiny synthetic dataset (``data_fixtures``); one intra-op thread (``model_fixtures``). On a machine
with a GPU the run stops at once if the extension was built without its CUDA kernels."""

import os
import random

import numpy as np
import pytest
import torch

from data_fixtures import cache_dir, tiny_dataroot, tiny_nusc  # noqa: F401  (fixtures)
from model_fixtures import one_thread  # noqa: F401  (fixture)


def pytest_sessionstart(session):
    """Every CUDA test would fail one by one on an extension built without CUDA kernels."""
    if torch.cuda.is_available():
        from polarstream import ops
        if not ops.cuda_kernels_built():
            raise pytest.UsageError(
                "a CUDA GPU is present but polarstream's extension has no CUDA kernels: rebuild "
                "it with POLARSTREAM_CUDA=1 (python setup.py build_ext --inplace)")


def _fresh_seed() -> int:
    value = int(os.environ.get("POLARSTREAM_SEED", random.SystemRandom().randrange(2**31)))
    print(f"seed={value} (replay with POLARSTREAM_SEED={value})")
    torch.manual_seed(value)
    return value


@pytest.fixture
def seed():
    return _fresh_seed()


@pytest.fixture(scope="module")
def module_seed():
    """The ``seed`` of module-scoped fixtures (one per test module, replayed the same way)."""
    return _fresh_seed()


@pytest.fixture
def rng(seed):
    return np.random.default_rng(seed)
