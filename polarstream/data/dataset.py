"""Key-frame dataset on top of the devkit (real nuScenes or the synthetic world, same code)."""
import os
from typing import Dict, Optional

import numpy as np
from torch.utils.data import Dataset

from polarstream.data.frames import rigid_inverse
from polarstream.data.index import load_index
from polarstream.data.sweeps import SweepFileCache, accumulate


class LidarKeyframeDataset(Dataset):
    """One item per key frame of a devkit split.

    An item is a dict of numpy arrays, all in the key frame's LIDAR_TOP frame:

    - ``points`` (N, 5) float32: x, y, z, intensity, time_lag (s) of the key frame and its
      ``nsweeps - 1`` previous sweeps, motion compensated; the key frame's own points come first,
      in file order (``num_keyframe_points`` of them);
    - ``seg_labels`` (M,) int64: 16-class lidarseg labels of the key-frame points (0 = ignore),
      via the devkit's ``LidarsegClassMapper``; ``panoptic_labels`` (M,) int64: seg class * 1000 +
      instance id (0 for stuff) -- both only when the dataset has those labels;
    - ``boxes`` (K, 7) float32 (x, y, z, l, w, h, yaw), ``velocities`` (K, 2) float32 (devkit
      ``box_velocity``; NaN where it cannot be estimated), ``labels`` (K,) int64 indices into
      ``DETECTION_CLASSES``, ``num_box_points`` (K,) int64 lidar + radar points in the box;
    - ``prev_points`` (N', 5) float32: the accumulated cloud that ends one sweep earlier, in that
      sweep's own lidar frame, with lags relative to it (its newest sweep is filtered by
      ``min_distance`` like every non-key sweep); ``prev_to_current`` (4, 4) float64: the ego
      motion taking that frame to the key frame's frame (absent when the key frame is the first sweep);
    - ``global_from_lidar`` (4, 4) float64, ``sample_token``, ``lidar_token``.
    """

    def __init__(self, dataroot: str, version: str = 'v1.0-mini', split: str = 'mini_train', nsweeps: int = 10,
                 min_distance: float = 1.0, with_previous: bool = True, cache_dir: Optional[str] = None,
                 nusc=None):
        self.dataroot = dataroot
        self.nsweeps = nsweeps
        self.min_distance = min_distance
        self.with_previous = with_previous
        self.version = version
        self.split = split
        self.index = load_index(dataroot, version, split, nsweeps, cache_dir, nusc)
        self.samples = self.index['samples']

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> Dict:
        entry = self.samples[i]
        sweeps = entry['sweeps']
        files = SweepFileCache()
        points, sizes = accumulate(self.dataroot, sweeps[:self.nsweeps], np.eye(4), 0.0,
                                   self.min_distance, loader=files)
        num_key = int(sizes[0])
        item = {'points': points, 'num_keyframe_points': num_key, 'boxes': entry['boxes'],
                'velocities': entry['velocities'], 'labels': entry['labels'],
                'num_box_points': entry['num_box_points'], 'global_from_lidar': entry['global_from_lidar'],
                'sample_token': entry['sample_token'], 'lidar_token': entry['lidar_token']}
        item.update(self.keyframe_labels(i))
        for key in ('seg_labels', 'panoptic_labels'):
            if key in item and len(item[key]) != num_key:
                raise ValueError(f'{entry["lidar_token"]}: {key} has {len(item[key])} entries for {num_key} points')
        if self.with_previous and len(sweeps) > 1:
            current_from_prev = sweeps[1]['lidar_from_sweep']
            item['prev_points'], _ = accumulate(self.dataroot, sweeps[1:self.nsweeps + 1],
                                                rigid_inverse(current_from_prev), sweeps[1]['time_lag'],
                                                self.min_distance, keep_first=False, loader=files)
            item['prev_to_current'] = current_from_prev
        return item

    def keyframe_labels(self, i: int) -> Dict:
        """``seg_labels`` and ``panoptic_labels`` (see the class docstring) of key frame i, where present."""
        entry, lookup, labels = self.samples[i], self.index['raw_to_seg'], {}
        if entry['lidarseg_path']:
            raw = np.fromfile(os.path.join(self.dataroot, entry['lidarseg_path']), dtype=np.uint8)
            labels['seg_labels'] = lookup[raw]
        if entry['panoptic_path']:
            panoptic = np.load(os.path.join(self.dataroot, entry['panoptic_path']))['data'].astype(np.int64)
            labels['panoptic_labels'] = lookup[panoptic // 1000] * 1000 + panoptic % 1000
        return labels
