"""Helpers shared by the model and streaming tests: lidar-like sector points."""

import numpy as np
import pytest
import torch


def lidar_points(rng, num_points, max_range=48.0):
    """[N, 5] float32 x, y, z, intensity, time_lag of a ring-like cloud around the sensor."""
    r = rng.uniform(1.0, max_range, num_points)
    theta = rng.uniform(-np.pi, np.pi, num_points)
    z = rng.normal(-1.5, 0.5, num_points)
    return np.column_stack([r * np.cos(theta), r * np.sin(theta), z,
                            rng.uniform(0, 255, num_points),
                            rng.choice([0.0, 0.05, 0.1], num_points)]).astype(np.float32)


@pytest.fixture(autouse=False)
def one_thread():
    """Runs a test on one intra-op thread: the tiny test networks are launch-bound, and extra
    threads only contend."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
