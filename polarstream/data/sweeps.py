"""Multi-sweep accumulation with motion compensation, from index entries."""
import os
from typing import Callable, Dict, List

import numpy as np


def load_lidar_file(path: str) -> np.ndarray:
    """A nuScenes ``.pcd.bin`` as (N, 4) float32 (x, y, z, intensity); the ring column is dropped."""
    scan = np.fromfile(path, dtype=np.float32)
    if scan.size % 5:
        raise ValueError(f'{path}: size is not a multiple of 5 float32 columns')
    return scan.reshape(-1, 5)[:, :4]


def accumulate(dataroot: str, sweeps: List[Dict], reference: np.ndarray, reference_lag: float,
               min_distance: float = 1.0, keep_first: bool = True,
               loader: Callable[[str], np.ndarray] = load_lidar_file):
    """Merge sweeps into one frame.

    :param sweeps: index sweep records (path, lidar_from_sweep (4, 4) into the key frame, time_lag),
        newest first; the first one is the reference sweep.
    :param reference: (4, 4) transform from the key frame's lidar frame to the target frame.
    :param reference_lag: time lag of the target frame's sweep (subtracted from every lag).
    :param min_distance: sweep points with |x| and |y| both below this (m, in their own sensor
        frame, as the devkit's ``remove_close``) are dropped.
    :param keep_first: keep the first sweep whole (a key frame, so that its points stay aligned with
        its label files).
    :param loader: reads one sweep file as (N, 4) float32 x, y, z, intensity.
    :return: points (N, 5) float32 (x, y, z, intensity, time_lag), the first sweep's points first
        in file order; sizes (S,) int64: the number of points kept from each sweep.
    """
    parts = []
    for i, sweep in enumerate(sweeps):
        points = loader(os.path.join(dataroot, sweep['path']))
        if (i > 0 or not keep_first) and min_distance > 0:
            close = (np.abs(points[:, 0]) < min_distance) & (np.abs(points[:, 1]) < min_distance)
            points = points[~close]
        matrix = reference @ sweep['lidar_from_sweep']
        xyz = (matrix[:3, :3] @ points[:, :3].T.astype(np.float64)).T + matrix[:3, 3]
        lag = np.full((len(points), 1), sweep['time_lag'] - reference_lag)
        parts.append(np.concatenate([xyz, points[:, 3:4], lag], axis=1).astype(np.float32))
    return np.concatenate(parts, axis=0), np.array([len(p) for p in parts], dtype=np.int64)


class SweepFileCache:
    """A loader for :func:`accumulate` that reads each file once (the current and the previous
    cloud of a key frame share all but one of their sweeps); the arrays it returns are read-only."""

    def __init__(self, loader: Callable[[str], np.ndarray] = load_lidar_file):
        self.loader = loader
        self.files: Dict[str, np.ndarray] = {}

    def __call__(self, path: str) -> np.ndarray:
        if path not in self.files:
            points = self.loader(path)
            points.flags.writeable = False
            self.files[path] = points
        return self.files[path]
