"""Streaming a folder of sweep files (no nuScenes tables), on files the synthetic world wrote."""

import json
import os
import shutil

import numpy as np
import pytest
import torch

from polarstream.data.point_files import read_poses
from polarstream.data.sweeps import load_lidar_file
from polarstream.models import PolarStreamModel, small_config
from polarstream.streaming import StreamingRuntime
from polarstream.streaming.folder_stream import folder_sweeps, stream_sweep


def _scene_sweeps(nusc, count):
    """The first ``count`` lidar sweeps of the first scene (time order): paths and poses."""
    scene = nusc.scene[0]
    record = nusc.get('sample_data', nusc.get('sample', scene['first_sample_token'])['data']['LIDAR_TOP'])
    paths, poses = [], []
    while len(paths) < count:
        ego = nusc.get('ego_pose', record['ego_pose_token'])
        sensor = nusc.get('calibrated_sensor', record['calibrated_sensor_token'])
        from nuscenes.utils.geometry_utils import transform_matrix
        from pyquaternion import Quaternion
        poses.append(transform_matrix(ego['translation'], Quaternion(ego['rotation']))
                     @ transform_matrix(sensor['translation'], Quaternion(sensor['rotation'])))
        paths.append(os.path.join(nusc.dataroot, record['filename']))
        record = nusc.get('sample_data', record['next'])
    return paths, np.stack(poses)


@pytest.fixture(scope='module')
def sweep_folder(tiny_nusc, tmp_path_factory):
    folder = tmp_path_factory.mktemp('sweeps')
    paths, poses = _scene_sweeps(tiny_nusc, 5)
    for k, path in enumerate(paths):
        shutil.copy(path, folder / f'{k:04d}.bin')
    np.savetxt(folder.parent / 'poses.txt', poses.reshape(len(poses), 16), fmt='%.17g')
    return str(folder), str(folder.parent / 'poses.txt'), paths


def _stream(folder, poses, out, nsweeps, layout='auto'):
    torch.manual_seed(0)
    runtime = StreamingRuntime(PolarStreamModel(small_config(4)).eval())
    return [stream_sweep(runtime, sweep, out)
            for sweep in folder_sweeps(folder, poses, layout, nsweeps)]


def test_a_folder_streams_every_sweep_and_writes_boxes_and_labels(sweep_folder, tmp_path):
    folder, poses, paths = sweep_folder
    results = _stream(folder, poses, str(tmp_path), nsweeps=3)
    assert len(results) == 5
    for k, path in enumerate(paths):
        own = len(load_lidar_file(path))
        labels = np.load(tmp_path / 'labels' / f'{k:04d}.npz')
        assert labels['labels'].shape == (own,) and labels['panoptic'].shape == (own,)
        assert labels['labels'].min() >= 1 and labels['labels'].max() <= 16
        assert np.array_equal(labels['panoptic'] // 1000, labels['labels'])
        boxes = json.load(open(tmp_path / 'boxes' / f'{k:04d}.json'))
        assert len(boxes['boxes']) == results[k].detections.boxes.shape[0]
        np.testing.assert_allclose(boxes['world_from_lidar'], read_poses(poses, 5)[k])


def test_the_same_sweeps_as_npy_stream_identically(sweep_folder, tmp_path):
    folder, poses, paths = sweep_folder
    npy = tmp_path / 'npy'
    npy.mkdir()
    for k, path in enumerate(paths):
        np.save(npy / f'{k:04d}.npy', load_lidar_file(path))
    a = _stream(folder, poses, str(tmp_path / 'a'), nsweeps=2)
    b = _stream(str(npy), poses, str(tmp_path / 'b'), nsweeps=2)
    for x, y in zip(a, b):
        assert torch.equal(x.detections.boxes, y.detections.boxes)
        assert torch.equal(x.labels, y.labels)


def test_one_sweep_per_cloud_streams_the_file_as_it_is(sweep_folder, tmp_path):
    folder, poses, paths = sweep_folder
    sweeps = list(folder_sweeps(folder, poses, 'auto', 1))
    points = load_lidar_file(paths[2])
    np.testing.assert_array_equal(sweeps[2].points[:, :4], points)
    assert np.all(sweeps[2].points[:, 4] == 0) and sweeps[2].num_own == len(points)


@pytest.mark.parametrize('period', [0.05, 0.1])
def test_earlier_sweeps_lag_by_the_sweep_period(sweep_folder, period):
    folder, poses, paths = sweep_folder
    sweep = list(folder_sweeps(folder, poses, 'auto', 3, sweep_period=period))[2]
    lags = sweep.points[:, 4]
    assert np.all(lags[:sweep.num_own] == 0)
    assert set(np.unique(lags[sweep.num_own:]).tolist()) == {np.float32(period), np.float32(2 * period)}


def test_bad_arguments_are_refused(sweep_folder, tmp_path):
    folder, poses, _ = sweep_folder
    with pytest.raises(ValueError, match='nsweeps'):
        next(folder_sweeps(folder, poses, 'auto', 0))
    with pytest.raises(ValueError, match='poses for'):
        np.savetxt(tmp_path / 'short.txt', np.eye(4).reshape(1, 16))
        next(folder_sweeps(folder, str(tmp_path / 'short.txt')))
