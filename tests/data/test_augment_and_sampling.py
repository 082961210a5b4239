"""Global augmentation keeps the scene consistent; class-balanced sampling balances classes;
the collate keeps per-sector point sets and indices."""
import os

import numpy as np
import pytest
import torch

from polarstream.data.augment import GlobalAugmentation, apply_augmentation
from polarstream.data.collate import SectorDataset, make_dataloader
from polarstream.data.sampling import ClassBalancedSampler, class_balanced_indices, visible_box_classes
from polarstream.data.sectors import unslice


@pytest.fixture
def rng():
    seed = int.from_bytes(os.urandom(4), 'little')
    print(f'seed {seed}')
    return np.random.default_rng(seed)


def _inside(points, boxes):
    """(N, K) bool: point n inside box k (x, y, z, l, w, h, yaw)."""
    rel = points[:, None, :3].astype(np.float64) - boxes[None, :, :3]
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    local = np.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1], rel[..., 2]], -1)
    return np.all(np.abs(local) <= boxes[None, :, 3:6] / 2, axis=-1)


def test_points_inside_boxes_stay_inside(rng):
    k = 30
    boxes = np.concatenate([rng.uniform(-40, 40, (k, 2)), rng.normal(0, 1, (k, 1)), rng.uniform(0.5, 8, (k, 3)),
                            rng.uniform(-np.pi, np.pi, (k, 1))], 1)
    local = rng.uniform(-0.499, 0.499, (k, 50, 3)) * boxes[:, None, 3:6]
    c, s = np.cos(boxes[:, 6])[:, None], np.sin(boxes[:, 6])[:, None]
    xyz = np.stack([c * local[..., 0] - s * local[..., 1], s * local[..., 0] + c * local[..., 1], local[..., 2]], -1)
    xyz = (xyz + boxes[:, None, :3]).reshape(-1, 3)
    points = np.concatenate([xyz, np.zeros((len(xyz), 2))], 1).astype(np.float32)
    owner = np.repeat(np.arange(k), 50)
    item = {'points': points, 'boxes': boxes.astype(np.float32), 'velocities': np.zeros((k, 2), np.float32)}
    for flip_x in (False, True):
        for flip_y in (False, True):
            params = {'flip_x': flip_x, 'flip_y': flip_y, 'angle': float(rng.uniform(-0.39, 0.39)),
                      'scale': float(rng.uniform(0.95, 1.05)), 'translation': rng.normal(0, 0.2, 3)}
            out = apply_augmentation(item, params)
            inside = _inside(out['points'], out['boxes'].astype(np.float64))
            assert inside[np.arange(len(owner)), owner].all(), params


def test_augmentation_of_a_real_sample_is_consistent(dataset, rng):
    item = dataset[1]
    out = GlobalAugmentation()(item, rng)
    matrix = out['augmentation']
    keep = item['num_box_points'] > 0
    before = _inside(item['points'][:item['num_keyframe_points']], item['boxes'][keep].astype(np.float64))
    after = _inside(out['points'][:item['num_keyframe_points']], out['boxes'][keep].astype(np.float64))
    assert np.array_equal(before, after)
    # Velocity follows the linear part of the transform; yaw follows the heading vector.
    linear = matrix[:3, :3]
    v = np.concatenate([item['velocities'], np.zeros((len(item['velocities']), 1))], 1) @ linear.T
    finite = np.isfinite(item['velocities']).all(1)
    np.testing.assert_allclose(out['velocities'][finite], v[finite, :2], atol=1e-4)
    heading = np.stack([np.cos(item['boxes'][:, 6]), np.sin(item['boxes'][:, 6]), 0 * item['boxes'][:, 6]], 1) @ linear.T
    np.testing.assert_allclose(np.cos(np.arctan2(heading[:, 1], heading[:, 0]) - out['boxes'][:, 6]), 1, atol=1e-5)
    # The ego motion still maps the previous cloud's newest sweep onto the current cloud's second sweep.
    n_key, n_first = item['num_keyframe_points'], int((item['prev_points'][:, 4] == 0).sum())
    moved = out['prev_points'][:n_first, :3].astype(np.float64) @ out['prev_to_current'][:3, :3].T + \
        out['prev_to_current'][:3, 3]
    np.testing.assert_allclose(moved, out['points'][n_key:n_key + n_first, :3], atol=2e-3)
    assert np.allclose(out['prev_to_current'][:3, :3] @ out['prev_to_current'][:3, :3].T, np.eye(3), atol=1e-9)


def test_class_balanced_sampling_balances_classes(rng):
    sample_classes = [np.array([0, 0, 1])] * 90 + [np.array([2])] * 10
    indices = class_balanced_indices(sample_classes, 10, rng)
    assert len(indices) == 3 * (190 // 3)                    # 3 present classes, 190 (sample, class) pairs
    assert (indices >= 90).sum() == len(indices) // 3         # the rare class gets its full third
    with pytest.raises(ValueError, match='class 12'):
        class_balanced_indices([np.array([12])], 10, rng)


def test_sampler_and_collate_keep_sector_sets(dataset):
    sampler = ClassBalancedSampler(visible_box_classes(dataset), 10, seed=int.from_bytes(os.urandom(2), 'little'))
    assert len(list(sampler)) == len(sampler)
    sectors = SectorDataset(dataset, 4, GlobalAugmentation(), seed=1)
    loader = make_dataloader(sectors, batch_size=2, sampler=sampler)
    batch = next(iter(loader))
    assert len(batch['sectors']) == 4 and batch['prev_to_current'].shape == (2, 4, 4)
    for b in range(2):
        parts = [(s['features'][s['batch_index'] == b], s['indices'][s['batch_index'] == b]) for s in batch['sectors']]
        total = int(batch['num_points'][b])
        lags = unslice([f[:, 6].numpy() for f, _ in parts], [i.numpy() for _, i in parts], total)
        assert (lags[:int(batch['num_keyframe_points'][b])] == 0).all()
        for s in batch['sectors']:
            mine = s['batch_index'] == b
            is_key = s['indices'][mine] < batch['num_keyframe_points'][b]
            assert torch.all(s['seg_labels'][mine][~is_key] == -1) and torch.all(s['seg_labels'][mine][is_key] >= 0)
    assert batch['sectors'][0]['boxes'].shape[:2] == batch['sectors'][0]['mask'].shape
