"""Loading key frames: accumulation, motion compensation, labels, boxes, previous cloud, cache."""
import os

import numpy as np
import pytest
from nuscenes.eval.common.utils import quaternion_yaw
from nuscenes.eval.detection.utils import category_to_detection_name
from nuscenes.eval.lidarseg.utils import LidarsegClassMapper
from nuscenes.utils.data_classes import LidarPointCloud
from nuscenes.utils.data_io import load_bin_file
from scipy.spatial import cKDTree

import polarstream.data.dataset as dataset_module
import polarstream.data.index as index_module
from polarstream.data.classes import DETECTION_CLASSES
from polarstream.data.dataset import LidarKeyframeDataset
from polarstream.data.frames import rigid_inverse
from polarstream.data.sweeps import SweepFileCache, accumulate, load_lidar_file


def test_accumulation_matches_devkit_multisweep(tiny_dataroot, tiny_nusc, cache_dir):
    dataset = LidarKeyframeDataset(tiny_dataroot, split='mini_val', min_distance=0.0, cache_dir=cache_dir)
    for i in (0, len(dataset) - 1):
        item = dataset[i]
        sample = tiny_nusc.get('sample', item['sample_token'])
        pc, times = LidarPointCloud.from_file_multisweep(tiny_nusc, sample, 'LIDAR_TOP', 'LIDAR_TOP', nsweeps=10,
                                                         min_distance=0.0)
        assert item['points'].shape == (pc.points.shape[1], 5)
        np.testing.assert_allclose(item['points'][:, :4], pc.points.T, atol=1e-4)
        np.testing.assert_allclose(item['points'][:, 4], times[0], atol=1e-6)


def test_motion_compensation_aligns_static_structure(tiny_dataroot, dataset):
    """Old-sweep points of static structure land on the key frame's surfaces after compensation.
    Residuals are pooled over every sample so that the test does not depend on one scene layout."""
    residuals, uncompensated, motions = [], [], []
    for i in range(len(dataset)):
        item, entry = dataset[i], dataset.samples[i]
        key = item['points'][:item['num_keyframe_points'], :3]
        static = np.isin(item['seg_labels'], [15, 16])            # manmade, vegetation
        if static.sum() < 20:
            continue
        tree = cKDTree(key[static])
        oldest = entry['sweeps'][-1]
        raw = load_lidar_file(os.path.join(tiny_dataroot, oldest['path']))[:, :3].astype(np.float64)
        compensated = raw @ oldest['lidar_from_sweep'][:3, :3].T + oldest['lidar_from_sweep'][:3, 3]
        close = tree.query(compensated, k=8)[0][:, -1] < 1.0   # near a sampled static surface
        residuals.append(_point_to_surface(tree, key[static], compensated[close]))
        uncompensated.append(_point_to_surface(tree, key[static], raw[close]))
        motions.append(np.linalg.norm(oldest['lidar_from_sweep'][:3, 3]))
    residual, before = np.concatenate(residuals), np.concatenate(uncompensated)
    print(f'median point-to-surface residual {np.median(residual):.3f} m over {len(residual)} points '
          f'(same points without compensation: {np.median(before):.3f} m; '
          f'ego moved up to {max(motions):.2f} m)')
    assert max(motions) > 1.0, 'the ego must move for this test to mean anything'
    assert len(residual) > 100
    assert np.median(residual) < 0.05 and np.median(before) > 4 * np.median(residual)


def _point_to_surface(tree, reference, points, k=8):
    """Distance (P,) of each point to the plane through its k nearest reference points."""
    index = tree.query(points, k=k)[1]
    neighbours = reference[index]                                    # (P, k, 3)
    centre = neighbours.mean(axis=1)
    normal = np.linalg.svd(neighbours - centre[:, None])[2][:, -1]    # smallest principal direction
    return np.abs(((points - centre) * normal).sum(axis=1))


def test_labels_come_from_the_devkit_mapper(tiny_dataroot, tiny_nusc, dataset):
    mapper = LidarsegClassMapper(tiny_nusc)
    entry = dataset.samples[2]
    item = dataset[2]
    raw = load_bin_file(os.path.join(tiny_dataroot, entry['lidarseg_path']))
    np.testing.assert_array_equal(item['seg_labels'], mapper.convert_label(raw))
    assert len(item['seg_labels']) == item['num_keyframe_points']
    np.testing.assert_array_equal(item['panoptic_labels'] // 1000, item['seg_labels'])
    things = (item['seg_labels'] >= 1) & (item['seg_labels'] <= 10)
    assert np.all(item['panoptic_labels'][things] % 1000 > 0)
    assert np.all(item['panoptic_labels'][item['seg_labels'] > 10] % 1000 == 0)


def test_boxes_and_velocities_match_the_devkit(tiny_nusc, dataset):
    item = dataset[1]
    _, boxes, _ = tiny_nusc.get_sample_data(item['lidar_token'])
    boxes = [b for b in boxes if category_to_detection_name(b.name) is not None]
    assert len(boxes) == len(item['boxes'])
    centres = np.array([b.center for b in boxes])
    order = [int(np.argmin(np.linalg.norm(centres - c, axis=1))) for c in item['boxes'][:, :3]]
    for row, k in enumerate(order):
        box = boxes[k]
        np.testing.assert_allclose(item['boxes'][row, :3], box.center, atol=1e-4)
        np.testing.assert_allclose(item['boxes'][row, 3:6], box.wlh[[1, 0, 2]], atol=1e-5)
        assert abs(np.sin(item['boxes'][row, 6] - quaternion_yaw(box.orientation))) < 2e-3
        velocity = tiny_nusc.box_velocity(box.token)
        lidar_velocity = rigid_inverse(item['global_from_lidar'])[:3, :3] @ np.array([velocity[0], velocity[1], 0.0])
        np.testing.assert_allclose(item['velocities'][row], lidar_velocity[:2], atol=1e-4)
        assert DETECTION_CLASSES[item['labels'][row]] == category_to_detection_name(box.name)


def test_previous_cloud_ends_one_sweep_earlier(dataset):
    item = dataset[1]
    n_key = item['num_keyframe_points']
    prev = item['prev_points']
    n_first = int((prev[:, 4] == 0).sum())
    assert n_first > 1000 and np.all(prev[:n_first, 4] == 0)
    assert np.all(item['points'][n_key:n_key + n_first, 4] > 0)
    moved = prev[:n_first, :3].astype(np.float64) @ item['prev_to_current'][:3, :3].T + \
        item['prev_to_current'][:3, 3]
    np.testing.assert_allclose(moved, item['points'][n_key:n_key + n_first, :3], atol=1e-3)
    np.testing.assert_allclose(item['points'][n_key:n_key + n_first + 1, 4], [0.05] * n_first + [0.1], atol=1e-4)
    assert prev[:, 4].max() == pytest.approx(0.45, abs=1e-4)


def test_each_sweep_file_is_read_once_per_item(tiny_dataroot, dataset, monkeypatch):
    """The current and the previous cloud share their sweep files' reads; both clouds equal an
    accumulation that reads every file itself."""
    reads = []

    def counting_load(path):
        reads.append(path)
        return load_lidar_file(path)

    monkeypatch.setattr(dataset_module, 'SweepFileCache', lambda: SweepFileCache(counting_load))
    item, sweeps = dataset[1], dataset.samples[1]['sweeps']
    assert len(reads) == len(set(reads)) == min(len(sweeps), dataset.nsweeps + 1)
    points, _ = accumulate(tiny_dataroot, sweeps[:dataset.nsweeps], np.eye(4), 0.0, dataset.min_distance)
    prev, _ = accumulate(tiny_dataroot, sweeps[1:dataset.nsweeps + 1],
                         rigid_inverse(sweeps[1]['lidar_from_sweep']), sweeps[1]['time_lag'],
                         dataset.min_distance, keep_first=False)
    np.testing.assert_array_equal(item['points'], points)
    np.testing.assert_array_equal(item['prev_points'], prev)


def test_cached_sweep_files_are_read_only(tiny_dataroot, dataset):
    files = SweepFileCache()
    path = os.path.join(tiny_dataroot, dataset.samples[0]['sweeps'][0]['path'])
    assert files(path) is files(path)
    with pytest.raises(ValueError, match='read-only'):
        files(path)[0, 0] = 1.0


def test_index_is_cached(tiny_dataroot, cache_dir, monkeypatch, dataset):
    def refuse(*args, **kwargs):
        raise AssertionError('the devkit tables were parsed again')
    monkeypatch.setattr(index_module, 'NuScenes', refuse)
    again = LidarKeyframeDataset(tiny_dataroot, split='mini_val', cache_dir=cache_dir)
    assert [e['sample_token'] for e in again.samples] == [e['sample_token'] for e in dataset.samples]


def test_bad_split_and_dataroot_are_reported(tiny_dataroot, tiny_nusc, tmp_path):
    with pytest.raises(ValueError, match='unknown split'):
        LidarKeyframeDataset(tiny_dataroot, split='nope', cache_dir=str(tmp_path), nusc=tiny_nusc)
    with pytest.raises(FileNotFoundError):
        LidarKeyframeDataset(str(tmp_path / 'missing'), cache_dir=str(tmp_path))
