"""Lidarseg (.bin) and panoptic (.npz) prediction files in the devkit's result layout.

Layout under a results folder: ``lidarseg/<split>/<lidar_token>_lidarseg.bin`` (uint8, 1..16 per
key-frame point) and ``panoptic/<split>/<lidar_token>_panoptic.npz`` (key ``data``, uint16
seg_class * 1000 + instance, instance 0 for stuff), each folder with a ``submission.json``.
"""
import json
import os

import numpy as np

NUM_CHALLENGE_CLASSES = 16
_SUBMISSION_META = {'meta': {'use_camera': False, 'use_lidar': True, 'use_radar': False, 'use_map': False,
                             'use_external': False}}


def _folder(results_dir: str, task: str, split: str) -> str:
    folder = os.path.join(results_dir, task, split)
    os.makedirs(folder, exist_ok=True)
    meta = os.path.join(folder, 'submission.json')
    if not os.path.exists(meta):
        with open(meta, 'w') as f:
            json.dump(_SUBMISSION_META, f)
    return folder


def write_lidarseg(results_dir: str, split: str, lidar_token: str, labels: np.ndarray) -> str:
    """Write per-point 16-class predictions (M,) with values in 1..16."""
    labels = np.asarray(labels).reshape(-1)
    if labels.size == 0 or labels.min() < 1 or labels.max() > NUM_CHALLENGE_CLASSES:
        raise ValueError(f'{lidar_token}: lidarseg predictions must be in 1..{NUM_CHALLENGE_CLASSES}')
    path = os.path.join(_folder(results_dir, 'lidarseg', split), f'{lidar_token}_lidarseg.bin')
    labels.astype(np.uint8).tofile(path)
    return path


def write_panoptic(results_dir: str, split: str, lidar_token: str, panoptic: np.ndarray) -> str:
    """Write per-point panoptic predictions (M,) = seg_class * 1000 + instance (class in 1..16, instance < 1000)."""
    panoptic = np.asarray(panoptic).reshape(-1).astype(np.int64)
    semantic = panoptic // 1000
    if panoptic.size == 0 or panoptic.min() < 0 or semantic.min() < 1 or semantic.max() > NUM_CHALLENGE_CLASSES:
        raise ValueError(f'{lidar_token}: panoptic predictions must be class * 1000 + instance, class in '
                         f'1..{NUM_CHALLENGE_CLASSES}')
    path = os.path.join(_folder(results_dir, 'panoptic', split), f'{lidar_token}_panoptic.npz')
    np.savez_compressed(path, data=panoptic.astype(np.uint16))
    return path
