"""Point files without nuScenes tables: .bin (nuScenes and KITTI layouts), .npy, .pcd; poses."""

import glob
import os

import numpy as np
import pytest

from polarstream.data.point_files import (folder_layout, folder_sweep_records, read_point_file,
                                          read_poses, sweep_files)
from polarstream.data.sweeps import load_lidar_file


def _nuscenes_bins(root):
    return sorted(glob.glob(os.path.join(root, 'sweeps', 'LIDAR_TOP', '*.bin')))[:6]


def _write_pcd(path, points, binary):
    header = ('# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity t\nSIZE 4 4 4 4 4\n'
              'TYPE F F F F F\nCOUNT 1 1 1 1 1\n'
              f'WIDTH {len(points)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\n'
              f'DATA {"binary" if binary else "ascii"}\n')
    extra = np.column_stack([points, np.zeros(len(points), np.float32)]).astype(np.float32)
    with open(path, 'wb') as f:
        f.write(header.encode())
        if binary:
            f.write(extra.tobytes())
        else:
            np.savetxt(f, extra, fmt='%.9g')


def test_every_format_reads_the_same_points(tiny_dataroot, tmp_path):
    sources = _nuscenes_bins(tiny_dataroot)
    assert sources
    for source in sources:
        expected = load_lidar_file(source)
        np.testing.assert_array_equal(read_point_file(source, 'nuscenes'), expected)
        np.save(tmp_path / 'a.npy', expected)
        np.testing.assert_array_equal(read_point_file(str(tmp_path / 'a.npy')), expected)
        for binary in (True, False):
            _write_pcd(tmp_path / 'a.pcd', expected, binary)
            np.testing.assert_array_equal(read_point_file(str(tmp_path / 'a.pcd')), expected)
        kitti = expected.copy()
        kitti[:, 3] /= 255.0
        kitti.tofile(tmp_path / 'k.bin')
        np.testing.assert_allclose(read_point_file(str(tmp_path / 'k.bin'), 'kitti'), expected,
                                   rtol=1e-6)


def test_the_bin_layout_is_told_from_the_sizes_or_asked_for(tmp_path, rng):
    nuscenes = []
    for i, n in enumerate((7, 9, 8)):
        path = str(tmp_path / f'{i}.bin')
        rng.standard_normal((n, 5)).astype(np.float32).tofile(path)
        nuscenes.append(path)
    assert folder_layout(nuscenes) == 'nuscenes'
    with pytest.raises(ValueError, match='--layout'):
        folder_layout(nuscenes[2:])  # 8 x 20 bytes also fits 10 KITTI rows
    assert folder_layout(nuscenes[2:], 'kitti') == 'kitti'
    with pytest.raises(ValueError, match='kitti rows'):
        folder_layout(nuscenes[:1], 'kitti')
    (tmp_path / 'odd.bin').write_bytes(b'\0' * 6)
    with pytest.raises(ValueError, match='either layout'):
        read_point_file(str(tmp_path / 'odd.bin'))


def test_bad_files_and_folders_get_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        sweep_files(str(tmp_path / 'missing'))
    with pytest.raises(ValueError, match='no point files'):
        sweep_files(str(tmp_path))
    np.save(tmp_path / 'a.npy', np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r'\[N, 4\]'):
        read_point_file(str(tmp_path / 'a.npy'))
    (tmp_path / 'b.bin').write_bytes(b'\0' * 80)
    with pytest.raises(ValueError, match='mixes'):
        sweep_files(str(tmp_path))
    (tmp_path / 'c.pcd').write_bytes(b'FIELDS x y z\nDATA ascii\n0 0 0\n')
    with pytest.raises(ValueError, match='intensity'):
        read_point_file(str(tmp_path / 'c.pcd'))
    (tmp_path / 'd.pcd').write_bytes(b'FIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\n'
                                     b'POINTS 1\nDATA binary_compressed\n')
    with pytest.raises(ValueError, match='not supported'):
        read_point_file(str(tmp_path / 'd.pcd'))


def test_poses_in_every_layout_and_their_checks(tmp_path, rng):
    yaw = rng.uniform(-3, 3, 4)
    poses = np.tile(np.eye(4), (4, 1, 1))
    poses[:, 0, 0], poses[:, 0, 1] = np.cos(yaw), -np.sin(yaw)
    poses[:, 1, 0], poses[:, 1, 1] = np.sin(yaw), np.cos(yaw)
    poses[:, :3, 3] = rng.uniform(-50, 50, (4, 3))
    np.save(tmp_path / 'p.npy', poses)
    np.savetxt(tmp_path / 'p16.txt', poses.reshape(4, 16), fmt='%.17g')
    np.savetxt(tmp_path / 'p12.txt', poses[:, :3].reshape(4, 12), fmt='%.17g')
    for name in ('p.npy', 'p16.txt', 'p12.txt'):
        np.testing.assert_array_equal(read_poses(str(tmp_path / name), 4), poses)
    np.testing.assert_array_equal(read_poses(None, 2), np.tile(np.eye(4), (2, 1, 1)))
    with pytest.raises(ValueError, match='4 poses for 3 sweeps'):
        read_poses(str(tmp_path / 'p.npy'), 3)
    poses[1, :3, :3] *= 2
    np.save(tmp_path / 'bad.npy', poses)
    with pytest.raises(ValueError, match='rigid'):
        read_poses(str(tmp_path / 'bad.npy'), 4)
    records = folder_sweep_records(['a', 'b', 'c', 'd'], read_poses(str(tmp_path / 'p.npy'), 4), 2,
                                   10, 0.05)
    assert [r['path'] for r in records] == ['c', 'b', 'a']
    np.testing.assert_allclose(records[0]['lidar_from_sweep'], np.eye(4), atol=1e-12)
    np.testing.assert_allclose([r['time_lag'] for r in records], [0.0, 0.05, 0.1])
