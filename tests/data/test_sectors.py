"""Sector slicing: partition, canonical frame, inverse mapping, box assignment."""
import math
import os

import numpy as np
import pytest
import torch

from polarstream.data.sectors import (SECTOR_COUNTS, THETA_MIN, boxes_from_canonical, rotate_xy,
                                      rotate_xy_by, sector_of,
                                      sector_width, slice_boxes, slice_points, unslice)


@pytest.fixture
def rng():
    seed = int.from_bytes(os.urandom(4), 'little')
    print(f'seed {seed}')
    return np.random.default_rng(seed)


def _cloud(rng, n=5000):
    xy = rng.normal(0, 20, (n, 2))
    # Points exactly on the -pi / +pi seam and on sector boundaries of the finest split.
    edges = THETA_MIN + np.arange(33) * sector_width(32)
    edge_angles = np.concatenate([[np.pi, -np.pi], np.clip(edges, -np.pi, np.pi)])
    xy[:len(edge_angles)] = 10 * np.stack([np.cos(edge_angles), np.sin(edge_angles)], 1)
    xy[len(edge_angles)] = [-5.0, 0.0]       # atan2 = +pi exactly
    xy[len(edge_angles) + 1] = [-5.0, -0.0]  # atan2 = -pi exactly
    return np.concatenate([xy, rng.normal(0, 1, (n, 1)), rng.uniform(0, 255, (n, 1)),
                           rng.uniform(0, 0.45, (n, 1))], 1).astype(np.float32)


@pytest.mark.parametrize('n', SECTOR_COUNTS)
def test_sectors_partition_the_cloud_and_round_trip(rng, n):
    points = _cloud(rng)
    sectors = slice_points(points, n)
    assert len(sectors) == n
    indices = np.concatenate([s.indices for s in sectors])
    assert np.array_equal(np.sort(indices), np.arange(len(points)))     # union = all, none twice
    width = sector_width(n)
    for s in sectors:
        theta_c = s.features[:, 1]
        assert np.all(theta_c >= THETA_MIN - 1e-6) and np.all(theta_c < THETA_MIN + width + 1e-6)
        back = rotate_xy(s.features[:, 3:5].astype(np.float64), s.sector * width)
        np.testing.assert_allclose(back, points[s.indices, :2], atol=1e-4)
        np.testing.assert_allclose(s.features[:, 0], np.hypot(*points[s.indices, :2].T), rtol=1e-6)
        np.testing.assert_allclose(s.features[:, 2], points[s.indices, 2])
        np.testing.assert_allclose(s.features[:, 5:7], points[s.indices, 3:5])
    restored = unslice([s.features[:, 5] for s in sectors], [s.indices for s in sectors], len(points))
    np.testing.assert_array_equal(restored, points[:, 3])


def test_slicing_an_empty_cloud():
    sectors = slice_points(np.zeros((0, 5), np.float32), 4)
    assert [s.sector for s in sectors] == [0, 1, 2, 3]
    assert all(s.features.shape == (0, 7) and len(s.indices) == 0 for s in sectors)


def test_sector_rule_at_the_edges():
    n = 8
    width = sector_width(n)
    assert sector_of(np.array([-np.pi]), n)[0] == 0 and sector_of(np.array([np.pi]), n)[0] == n - 1
    boundary = THETA_MIN + 3 * width
    assert list(sector_of(np.array([boundary - 1e-9, boundary + 1e-9]), n)) == [2, 3]
    assert list(sector_of(np.array([-10.0, 10.0]), n)) == [0, n - 1]   # clamped


@pytest.mark.parametrize('n', SECTOR_COUNTS)
def test_boxes_follow_their_centre_and_round_trip(rng, n):
    k = 200
    boxes = np.concatenate([rng.normal(0, 25, (k, 2)), rng.normal(0, 1, (k, 1)), rng.uniform(0.5, 10, (k, 3)),
                            rng.uniform(-np.pi, np.pi, (k, 1))], 1)
    velocities = rng.normal(0, 5, (k, 2))
    parts = slice_boxes(boxes, velocities, n)
    assert np.array_equal(np.sort(np.concatenate([p.indices for p in parts])), np.arange(k))
    for p in parts:
        expected = sector_of(np.arctan2(boxes[p.indices, 1], boxes[p.indices, 0]), n)
        assert np.all(expected == p.sector)
        b, v = boxes_from_canonical(p.boxes, p.velocities, p.sector, n)
        np.testing.assert_allclose(b[:, :6], boxes[p.indices, :6], atol=1e-4)
        np.testing.assert_allclose(np.cos(b[:, 6] - boxes[p.indices, 6]), 1.0, atol=1e-6)
        np.testing.assert_allclose(v, velocities[p.indices], atol=1e-4)
        canonical_theta = np.arctan2(p.boxes[:, 1], p.boxes[:, 0])
        theta = np.arctan2(boxes[p.indices, 1], boxes[p.indices, 0])
        np.testing.assert_allclose(np.cos(canonical_theta - (theta - p.sector * sector_width(n))), 1.0, atol=1e-6)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match='num_sectors'):
        slice_points(np.zeros((3, 5), np.float32), 3)
    with pytest.raises(ValueError, match=r'\(N, 5\)'):
        slice_points(np.zeros((3, 4), np.float32), 2)
    with pytest.raises(ValueError, match='exactly once'):
        unslice([np.zeros(2)], [np.array([0, 0])], 2)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_rotation_by_tensors_is_rotation_by_the_angle(rng, dtype):
    """rotate_xy_by (a device table's cosine and sine) and Detections.rotated_by give the bits of
    rotate_xy and Detections.rotated with the Python angle."""
    from polarstream.models.postprocess import Detections
    for angle in [0.0, math.pi, -math.pi / 3, *rng.uniform(-10, 10, 20)]:
        angle = float(angle)
        cos, sin, turn = (torch.tensor(v, dtype=torch.float64).to(dtype)
                          for v in (math.cos(angle), math.sin(angle), angle))
        xy = torch.from_numpy(rng.normal(scale=50, size=(200, 2))).to(dtype)
        assert torch.equal(rotate_xy_by(xy, cos, sin), rotate_xy(xy, angle))
        boxes = torch.from_numpy(rng.normal(scale=10, size=(40, 7))).to(dtype)
        detections = Detections(boxes, torch.from_numpy(rng.normal(size=(40, 2))).to(dtype),
                                torch.rand(40, dtype=dtype), torch.zeros(40, dtype=torch.long))
        for got, want in zip(detections.rotated_by(cos, sin, turn), detections.rotated(angle)):
            assert torch.equal(got, want)
