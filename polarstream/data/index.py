"""Per-sample index built once from the devkit tables and cached on disk.

Each entry holds everything a sample needs (file paths, the transforms of its sweeps into the key
frame's lidar frame, time lags, ground-truth boxes in the lidar frame), so loading a sample never
touches the devkit tables again. The cache is plain JSON (arrays as dtype, shape and values), so
reading a cache file can never run code, whatever the file holds.
"""
import hashlib
import json
import os
from functools import reduce
from typing import Dict, List, Optional

import numpy as np
from nuscenes import NuScenes
from nuscenes.eval.detection.utils import category_to_detection_name
from nuscenes.utils.geometry_utils import transform_matrix
from nuscenes.utils.splits import create_splits_scenes
from pyquaternion import Quaternion

from polarstream.data.classes import DETECTION_CLASSES, category_mapper, raw_to_seg_lookup
from polarstream.data.frames import global_boxes_to_lidar

INDEX_FORMAT = 2


def split_sample_tokens(nusc: NuScenes, split: str) -> List[str]:
    """Sample tokens of the devkit split ``split`` (only scenes present in this dataset), in scene order."""
    splits = create_splits_scenes()
    if split not in splits:
        raise ValueError(f'unknown split {split!r}; choose one of {sorted(splits)}')
    wanted = set(splits[split])
    tokens = []
    for scene in nusc.scene:
        if scene['name'] not in wanted:
            continue
        token = scene['first_sample_token']
        while token:
            tokens.append(token)
            token = nusc.get('sample', token)['next']
    if not tokens:
        raise ValueError(f'split {split!r} has no scene in {nusc.dataroot} ({nusc.version})')
    return tokens


def _pose_matrix(record, inverse=False):
    return transform_matrix(record['translation'], Quaternion(record['rotation']), inverse=inverse)


def _sample_entry(nusc: NuScenes, sample_token: str, history: int) -> Dict:
    sample = nusc.get('sample', sample_token)
    lidar_token = sample['data']['LIDAR_TOP']
    ref = nusc.get('sample_data', lidar_token)
    ref_pose = nusc.get('ego_pose', ref['ego_pose_token'])
    ref_cs = nusc.get('calibrated_sensor', ref['calibrated_sensor_token'])
    ref_from_global = _pose_matrix(ref_cs, inverse=True) @ _pose_matrix(ref_pose, inverse=True)
    global_from_lidar = _pose_matrix(ref_pose) @ _pose_matrix(ref_cs)
    sweeps, record = [], ref
    while len(sweeps) < history:
        pose = nusc.get('ego_pose', record['ego_pose_token'])
        cs = nusc.get('calibrated_sensor', record['calibrated_sensor_token'])
        matrix = reduce(np.dot, [ref_from_global, _pose_matrix(pose), _pose_matrix(cs)])
        sweeps.append({'path': record['filename'], 'lidar_from_sweep': matrix,
                       'time_lag': 1e-6 * ref['timestamp'] - 1e-6 * record['timestamp']})
        if record['prev'] == '':
            break
        record = nusc.get('sample_data', record['prev'])

    anns = [nusc.get('sample_annotation', t) for t in sample['anns']]
    anns = [a for a in anns if category_to_detection_name(a['category_name']) is not None]
    velocity = np.array([nusc.box_velocity(a['token'])[:2] for a in anns]).reshape(-1, 2)
    boxes, lidar_velocity = global_boxes_to_lidar([a['translation'] for a in anns], [a['size'] for a in anns],
                                                  [a['rotation'] for a in anns], velocity, global_from_lidar)
    entry = {
        'sample_token': sample_token, 'lidar_token': lidar_token, 'timestamp': sample['timestamp'],
        'scene_name': nusc.get('scene', sample['scene_token'])['name'],
        'global_from_lidar': global_from_lidar, 'sweeps': sweeps,
        'boxes': boxes.astype(np.float32), 'velocities': lidar_velocity.astype(np.float32),
        'labels': np.array([DETECTION_CLASSES.index(category_to_detection_name(a['category_name']))
                            for a in anns], dtype=np.int64),
        'num_box_points': np.array([a['num_lidar_pts'] + a['num_radar_pts'] for a in anns], dtype=np.int64),
        'lidarseg_path': None, 'panoptic_path': None,
    }
    if hasattr(nusc, 'lidarseg'):
        entry['lidarseg_path'] = nusc.get('lidarseg', lidar_token)['filename']
    if hasattr(nusc, 'panoptic'):
        entry['panoptic_path'] = nusc.get('panoptic', lidar_token)['filename']
    return entry


def build_index(nusc: NuScenes, split: str, nsweeps: int = 10) -> Dict:
    """Index of every key frame of ``split``.

    Each entry keeps nsweeps + 1 sweeps (newest first, the key frame itself first) so that the
    previous accumulated cloud, which ends one sweep earlier, can be built too.
    """
    if nsweeps < 1:
        raise ValueError('nsweeps must be >= 1')
    has_labels = hasattr(nusc, 'lidarseg') or hasattr(nusc, 'panoptic')
    return {'format': INDEX_FORMAT, 'version': nusc.version, 'split': split, 'nsweeps': nsweeps,
            'raw_to_seg': raw_to_seg_lookup(category_mapper(nusc)) if has_labels else None,
            'samples': [_sample_entry(nusc, t, nsweeps + 1) for t in split_sample_tokens(nusc, split)]}


def _fingerprint(dataroot: str, version: str, split: str, nsweeps: int) -> str:
    parts = [os.path.abspath(dataroot), version, split, str(nsweeps), str(INDEX_FORMAT)]
    for table in ('sample_data', 'sample_annotation', 'lidarseg', 'panoptic'):
        path = os.path.join(dataroot, version, f'{table}.json')
        if os.path.exists(path):
            stat = os.stat(path)
            parts += [table, str(stat.st_size), str(stat.st_mtime_ns)]
    return hashlib.sha1('|'.join(parts).encode()).hexdigest()


def _encoded(value):
    """``value`` as JSON data: numpy arrays become ``{"ndarray": dtype, "shape", "values"}``."""
    if isinstance(value, np.ndarray):
        return {"ndarray": value.dtype.str, "shape": list(value.shape),
                "values": value.ravel().tolist()}
    if isinstance(value, dict):
        return {str(k): _encoded(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_encoded(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _decoded(value):
    """The inverse of :func:`_encoded` (floats round-trip exactly through JSON)."""
    if isinstance(value, dict):
        if set(value) == {"ndarray", "shape", "values"}:
            return np.array(value["values"], dtype=np.dtype(value["ndarray"])).reshape(value["shape"])
        return {k: _decoded(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_decoded(v) for v in value]
    return value


def _read_cache(path: str, key: str) -> Optional[Dict]:
    """The index cached at ``path`` if it is a readable cache of fingerprint ``key``, else None."""
    try:
        with open(path) as f:
            index = _decoded(json.load(f))
    except (OSError, ValueError, TypeError, KeyError):
        return None
    return index if isinstance(index, dict) and index.get('fingerprint') == key else None


def default_cache_dir() -> str:
    """$POLARSTREAM_CACHE, else $XDG_CACHE_HOME/polarstream, else ~/.cache/polarstream."""
    if os.environ.get('POLARSTREAM_CACHE'):
        return os.environ['POLARSTREAM_CACHE']
    return os.path.join(os.environ.get('XDG_CACHE_HOME', os.path.expanduser('~/.cache')), 'polarstream')


def require_tables(dataroot: str, version: str) -> None:
    """Raises FileNotFoundError (naming ``--dataroot``) unless ``dataroot`` holds the tables of
    ``version``."""
    if not os.path.isfile(os.path.join(dataroot, version, 'sample.json')):
        raise FileNotFoundError(f'--dataroot {dataroot!r}: no nuScenes {version} tables there '
                                '(make a dataset with polarstream synth)')


def load_index(dataroot: str, version: str, split: str, nsweeps: int = 10, cache_dir: Optional[str] = None,
               nusc: Optional[NuScenes] = None) -> Dict:
    """The cached index of (dataroot, version, split, nsweeps); built (and cached) when missing or stale.

    The cache key covers the dataroot path and the size and modification time of its tables; a
    cache file that is not valid JSON of that key is rebuilt.
    """
    require_tables(dataroot, version)
    key = _fingerprint(dataroot, version, split, nsweeps)
    path = os.path.join(cache_dir or default_cache_dir(), 'index', f'{version}_{split}_{key[:16]}.json')
    cached = _read_cache(path, key) if os.path.exists(path) else None
    if cached is not None:
        return cached
    nusc = nusc or NuScenes(version=version, dataroot=dataroot, verbose=False)
    index = build_index(nusc, split, nsweeps)
    index['fingerprint'] = key
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = f'{path}.{os.getpid()}.tmp'
    with open(tmp, 'w') as f:
        json.dump(_encoded(index), f)
    os.replace(tmp, path)
    return index
