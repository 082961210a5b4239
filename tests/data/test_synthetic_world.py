"""The synthetic world writes a dataset the unmodified devkit loads, in the nuScenes layout."""
import os

import numpy as np
import pytest
from nuscenes import NuScenes
from nuscenes.utils.data_classes import LidarPointCloud
from nuscenes.utils.geometry_utils import points_in_box
from nuscenes.utils.splits import mini_train, mini_val

from polarstream.cli import main as cli_main
from polarstream.data.synthetic.coverage import split_coverage
from polarstream.data.synthetic.generate import LEAD_IN_SWEEPS, SynthConfig, generate_dataset


def test_devkit_loads_all_tables(tiny_nusc):
    names = sorted(s['name'] for s in tiny_nusc.scene)
    assert names == sorted(list(mini_val) + list(mini_train[:1]))
    assert len(tiny_nusc.sample) == 9
    assert len(tiny_nusc.lidarseg) == len(tiny_nusc.panoptic) == 9
    assert len(tiny_nusc.category) == 32 and sorted(c['index'] for c in tiny_nusc.category) == list(range(32))


def test_sweep_chain_timing_and_key_frames(tiny_nusc):
    for scene in tiny_nusc.scene:
        first = tiny_nusc.get('sample', scene['first_sample_token'])
        record = tiny_nusc.get('sample_data', first['data']['LIDAR_TOP'])
        lead = 0
        while record['prev']:
            record = tiny_nusc.get('sample_data', record['prev'])
            assert not record['is_key_frame'] and record['sample_token'] == first['token']
            lead += 1
        assert lead == LEAD_IN_SWEEPS
        stamps, keys = [], []
        while True:
            stamps.append(record['timestamp'])
            keys.append(record['is_key_frame'])
            if not record['next']:
                break
            record = tiny_nusc.get('sample_data', record['next'])
        assert np.allclose(np.diff(stamps), 50000, atol=1)          # 20 Hz sweeps
        key_stamps = np.array(stamps)[np.array(keys)]
        assert np.allclose(np.diff(key_stamps), 500000, atol=1)     # 2 Hz key frames
        assert len(key_stamps) == scene['nbr_samples']


def test_points_are_five_float32_columns_in_firing_order(tiny_nusc):
    sd_token = tiny_nusc.sample[0]['data']['LIDAR_TOP']
    raw = np.fromfile(tiny_nusc.get_sample_data_path(sd_token), dtype=np.float32)
    assert raw.size % 5 == 0
    points = raw.reshape(-1, 5)
    ring = points[:, 4]
    assert np.all(ring == np.round(ring)) and ring.min() >= 0 and ring.max() <= 31
    azimuth = np.arctan2(points[:, 1], points[:, 0])
    assert np.all(np.diff(azimuth) >= -1e-5), 'points must come in firing (azimuth) order'
    assert 0 <= points[:, 3].min() and points[:, 3].max() <= 255
    labels = np.fromfile(os.path.join(tiny_nusc.dataroot, tiny_nusc.get('lidarseg', sd_token)['filename']), np.uint8)
    assert len(labels) == len(points)


def test_num_lidar_pts_counts_the_points_in_the_box(tiny_nusc):
    sample = tiny_nusc.sample[1]
    sd = tiny_nusc.get('sample_data', sample['data']['LIDAR_TOP'])
    pc = LidarPointCloud.from_file(tiny_nusc.get_sample_data_path(sd['token']))
    _, boxes, _ = tiny_nusc.get_sample_data(sd['token'])
    counts = [tiny_nusc.get('sample_annotation', b.token)['num_lidar_pts'] for b in boxes]
    recount = [int(points_in_box(b, pc.points[:3]).sum()) for b in boxes]
    assert counts == recount
    assert sum(c > 0 for c in counts) >= 10


def test_validation_split_holds_every_class(tiny_nusc):
    assert split_coverage(tiny_nusc, 'mini_val') == {'missing_detection': [], 'missing_seg': []}


def test_generation_is_deterministic_for_a_seed(tmp_path):
    seed = int.from_bytes(os.urandom(2), 'little')
    roots = []
    for name in ('a', 'b'):
        root = str(tmp_path / name)
        generate_dataset(SynthConfig(root, train_scenes=1, val_scenes=0, keyframes=2, seed=seed, azimuth_steps=128))
        roots.append(root)
    files = sorted(os.listdir(os.path.join(roots[0], 'samples', 'LIDAR_TOP')))
    assert files == sorted(os.listdir(os.path.join(roots[1], 'samples', 'LIDAR_TOP'))), f'seed {seed}'
    for table in ('sample_annotation.json', 'sample_data.json', 'ego_pose.json'):
        with open(os.path.join(roots[0], 'v1.0-mini', table)) as a, open(os.path.join(roots[1], 'v1.0-mini', table)) as b:
            assert a.read() == b.read(), f'seed {seed}: {table} differs'
    for f in files:
        a = np.fromfile(os.path.join(roots[0], 'samples', 'LIDAR_TOP', f), np.float32)
        b = np.fromfile(os.path.join(roots[1], 'samples', 'LIDAR_TOP', f), np.float32)
        assert np.array_equal(a, b), f'seed {seed}: {f} differs'
    assert NuScenes('v1.0-mini', roots[0], verbose=False).scene[0]['name'] == mini_train[0]


@pytest.mark.parametrize('kwargs, message', [({'val_scenes': 1}, 'val_scenes'), ({'train_scenes': 9}, 'train_scenes'),
                                             ({'keyframes': 1}, 'keyframes')])
def test_bad_configuration_is_refused(tmp_path, kwargs, message):
    with pytest.raises(ValueError, match=message):
        generate_dataset(SynthConfig(str(tmp_path), **kwargs))


def test_existing_dataset_is_not_overwritten_silently(tiny_dataroot):
    with pytest.raises(FileExistsError):
        generate_dataset(SynthConfig(tiny_dataroot, train_scenes=1, val_scenes=0, keyframes=2))


def test_cli_writes_a_preview_png(tiny_dataroot, tmp_path):
    path = tmp_path / 'bev.png'
    assert cli_main(['synth', '--dataroot', tiny_dataroot, '--preview-only', '--preview', str(path)]) == 0
    with open(path, 'rb') as f:
        assert f.read(8) == b'\x89PNG\r\n\x1a\n'
