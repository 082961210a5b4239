"""Shared fixtures: a fresh random seed per test (printed, so a failure can be replayed with
POLARSTREAM_SEED=<seed>) and the devices to run on."""

import os
import random

import numpy as np
import pytest
import torch

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.fixture
def seed():
    value = int(os.environ.get("POLARSTREAM_SEED", random.SystemRandom().randrange(2**31)))
    print(f"seed={value} (replay with POLARSTREAM_SEED={value})")
    torch.manual_seed(value)
    return value


@pytest.fixture
def rng(seed):
    return np.random.default_rng(seed)


requires_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
