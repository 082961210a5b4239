"""The pose checks of the streaming runtime: ``close_to`` is ``np.allclose`` without its overhead,
and ``is_rigid_pose`` accepts exactly the finite rigid 4x4 poses."""

import numpy as np
import pytest

from polarstream.data.frames import close_to, is_rigid_pose


def _random_rigid(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    pose = np.eye(4)
    pose[:3, :3] = q * np.sign(np.linalg.det(q))
    pose[:3, 3] = rng.normal(0, 100, 3)
    return pose


def test_close_to_is_allclose(rng):
    specials = np.array([0.0, 1.0, -1.0, 1e-7, 1e30, np.inf, -np.inf, np.nan])
    for _ in range(300):
        shape = (4, 4) if rng.random() < 0.5 else (3,)
        b = rng.normal(0, 10 ** rng.uniform(-8, 3), shape)
        a = b + rng.normal(0, 10 ** rng.uniform(-9, 0), shape)
        if rng.random() < 0.3:
            a.flat[rng.integers(a.size)] = rng.choice(specials)
        if rng.random() < 0.1:
            b.flat[rng.integers(b.size)] = rng.choice(specials[:5])  # the reference is finite
        atol = 10 ** rng.uniform(-8, -2)
        assert close_to(a, b, atol) == np.allclose(a, b, atol=atol), (a, b, atol)


def test_rigid_poses_pass_and_broken_ones_fail(rng):
    for _ in range(50):
        pose = _random_rigid(rng)
        assert is_rigid_pose(pose)
        broken = pose.copy()
        kind = rng.integers(4)
        if kind == 0:
            broken[rng.integers(4), rng.integers(4)] = rng.choice([np.nan, np.inf])
        elif kind == 1:
            broken[3, rng.integers(4)] += 0.01
        elif kind == 2:
            broken[:3, :3] *= 1.01  # scaled: not orthonormal
        else:
            broken = broken[:3]
        assert not is_rigid_pose(broken)


@pytest.mark.parametrize("tolerance", [1e-4, 1e-6])
def test_a_pose_within_the_tolerance_is_rigid(rng, tolerance):
    pose = _random_rigid(rng)
    pose[:3, :3] += rng.uniform(-1, 1, (3, 3)) * tolerance * 0.1
    assert is_rigid_pose(pose, tolerance)
