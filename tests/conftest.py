"""Shared fixtures: a fresh random seed per test, or per module for module-scoped fixtures
(printed, so a failure can be replayed with POLARSTREAM_SEED=<seed>), and the devices to run on."""

import os
import random

import numpy as np
import pytest
import torch

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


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


requires_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
