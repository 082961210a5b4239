"""Write a synthetic dataset in the exact nuScenes on-disk layout (version v1.0-mini).

Scenes take the devkit's mini split names (mini_val: scene-0103, scene-0916; mini_train: the other
eight), so the devkit's split tools and evaluators work unchanged. Each scene has 10 lead-in sweeps
before its first key frame, so every key frame has 10 sweeps of history (and the previous
accumulated cloud exists too). Sweeps run at 20 Hz, key frames at 2 Hz.
"""
import json
import multiprocessing
import os
import shutil
import time
from dataclasses import asdict, dataclass
from typing import Dict, List

import numpy as np
from nuscenes.eval.detection.utils import category_to_detection_name
from nuscenes.utils.data_classes import Box
from nuscenes.utils.geometry_utils import points_in_box
from nuscenes.utils.splits import mini_train, mini_val
from PIL import Image
from pyquaternion import Quaternion

from polarstream.data.attributes import attribute_from_speed
from polarstream.data.synthetic.settings import SynthConfig
from polarstream.data.synthetic.sensor import LIDAR_TOP_ROTATION, LIDAR_TOP_TRANSLATION, LidarSpec
from polarstream.data.synthetic.tables import (LIDAR_CHANNEL, VERSION, attribute_records, category_records,
                                               make_token, sensor_record, visibility_records, visibility_token)
from polarstream.data.synthetic.world import World

SWEEP_HZ = 20
SWEEPS_PER_KEYFRAME = 10
LEAD_IN_SWEEPS = 10
# Dataset sizes of ``polarstream synth --size``: (train scenes, val scenes, key frames per scene).
_TABLES = ('category', 'attribute', 'visibility', 'instance', 'sensor', 'calibrated_sensor', 'ego_pose',
           'log', 'scene', 'sample', 'sample_data', 'sample_annotation', 'map', 'lidarseg', 'panoptic')
_SCENE_TABLES = ('log', 'calibrated_sensor', 'scene', 'sample', 'sample_data', 'ego_pose',
                 'sample_annotation', 'instance', 'lidarseg', 'panoptic')
_OUTPUT_DIRS = (VERSION, 'samples', 'sweeps', 'lidarseg', 'panoptic', 'maps')


@dataclass(frozen=True)
class _SceneJob:
    config: SynthConfig
    index: int
    name: str


def scene_names(config: SynthConfig) -> List[str]:
    """Scene names in generation order: the val scenes first, then the train scenes."""
    return list(mini_val[:config.val_scenes]) + list(mini_train[:config.train_scenes])


def generate_dataset(config: SynthConfig) -> Dict:
    """Generate every scene (in parallel over config.workers processes) and write all tables.

    :return: summary dict (scenes, samples, sweeps, points, bytes, seconds).
    """
    config.validate()
    start = time.time()
    _prepare_dataroot(config)
    jobs = [_SceneJob(config, i, name) for i, name in enumerate(scene_names(config))]
    if config.workers > 1 and len(jobs) > 1:
        with multiprocessing.get_context('fork').Pool(min(config.workers, len(jobs))) as pool:
            results = pool.map(_generate_scene, jobs)
    else:
        results = [_generate_scene(job) for job in jobs]
    tables = {name: [] for name in _TABLES}
    for result in results:
        for name in _SCENE_TABLES:
            tables[name].extend(result[name])
    tables['category'] = category_records()
    tables['attribute'] = attribute_records()
    tables['visibility'] = visibility_records()
    tables['sensor'] = [sensor_record()]
    map_token = make_token(config.seed, 'map')
    tables['map'] = [{'token': map_token, 'log_tokens': [log['token'] for log in tables['log']],
                      'category': 'semantic_prior', 'filename': f'maps/{map_token}.png'}]
    Image.fromarray(np.zeros((4, 4), np.uint8)).save(os.path.join(config.dataroot, 'maps', f'{map_token}.png'))
    for name in _TABLES:
        with open(os.path.join(config.dataroot, VERSION, f'{name}.json'), 'w') as f:
            json.dump(tables[name], f)
    summary = {'scenes': len(jobs), 'samples': len(tables['sample']), 'sweeps': len(tables['sample_data']),
               'annotations': len(tables['sample_annotation']),
               'points': int(sum(r['points'] for r in results)),
               'bytes': _folder_bytes(config.dataroot), 'seconds': round(time.time() - start, 2)}
    with open(os.path.join(config.dataroot, 'synthetic.json'), 'w') as f:
        json.dump({'config': asdict(config), 'summary': summary}, f, indent=2)
    return summary


def _prepare_dataroot(config: SynthConfig):
    existing = [d for d in _OUTPUT_DIRS if os.path.exists(os.path.join(config.dataroot, d))]
    if existing and not config.overwrite:
        raise FileExistsError(f'{config.dataroot} already holds {existing}; pass --overwrite to replace them')
    for d in existing:
        shutil.rmtree(os.path.join(config.dataroot, d))
    for d in (VERSION, f'samples/{LIDAR_CHANNEL}', f'sweeps/{LIDAR_CHANNEL}', f'lidarseg/{VERSION}',
              f'panoptic/{VERSION}', 'maps'):
        os.makedirs(os.path.join(config.dataroot, d), exist_ok=True)


def _folder_bytes(root):
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, files in os.walk(root) for f in files)


def _scene_seed(config: SynthConfig, index: int) -> int:
    return int(np.random.SeedSequence([config.seed, index]).generate_state(1)[0])


def _generate_scene(job: _SceneJob) -> Dict:
    """Scan one scene and write its point clouds and labels; return its table records."""
    config, index, name = job.config, job.index, job.name
    spec = LidarSpec(azimuth_steps=config.azimuth_steps)
    duration = (config.keyframes - 1) / 2.0
    world = World(_scene_seed(config, index), duration, spec)
    token = lambda *parts: make_token(config.seed, name, *parts)  # noqa: E731
    out = {t: [] for t in _SCENE_TABLES}
    log_token, calib_token, scene_token = token('log'), token('calibrated_sensor'), token('scene')
    logfile = f'synthetic-{config.seed}-{name}'
    out['log'].append({'token': log_token, 'logfile': logfile, 'vehicle': 'synthetic-ego',
                       'date_captured': '2018-08-01', 'location': 'synthetic-city'})
    out['calibrated_sensor'].append({'token': calib_token, 'sensor_token': sensor_record()['token'],
                                     'translation': list(LIDAR_TOP_TRANSLATION),
                                     'rotation': list(LIDAR_TOP_ROTATION), 'camera_intrinsic': []})
    base_us = 1533000000000000 + (config.seed % 1000) * 10**11 + index * 3600 * 10**6
    sample_tokens = [token('sample', k) for k in range(config.keyframes)]
    num_sweeps = LEAD_IN_SWEEPS + (config.keyframes - 1) * SWEEPS_PER_KEYFRAME + 1
    sd_tokens = [token('sample_data', k) for k in range(num_sweeps)]
    instance_tokens = [token('instance', k) for k in range(len(world.agents))]
    annotations = {k: [] for k in range(len(world.agents))}
    total_points = 0
    for k in range(num_sweeps):
        t = (k - LEAD_IN_SWEEPS) / SWEEP_HZ
        timestamp = base_us + int(round((k - LEAD_IN_SWEEPS) * 10**6 / SWEEP_HZ))
        is_key = k >= LEAD_IN_SWEEPS and (k - LEAD_IN_SWEEPS) % SWEEPS_PER_KEYFRAME == 0
        keyframe = min(max(0, -(-(k - LEAD_IN_SWEEPS) // SWEEPS_PER_KEYFRAME)), config.keyframes - 1)
        sweep = world.scan(t)
        total_points += len(sweep.points)
        folder = 'samples' if is_key else 'sweeps'
        filename = f'{folder}/{LIDAR_CHANNEL}/{logfile}__{LIDAR_CHANNEL}__{timestamp}.pcd.bin'
        sweep.points.tofile(os.path.join(config.dataroot, filename))
        ego_t, ego_q = world.ego_pose(t)
        out['ego_pose'].append({'token': sd_tokens[k], 'timestamp': timestamp, 'rotation': list(ego_q.elements),
                                'translation': ego_t.tolist()})
        out['sample_data'].append({
            'token': sd_tokens[k], 'sample_token': sample_tokens[keyframe], 'ego_pose_token': sd_tokens[k],
            'calibrated_sensor_token': calib_token, 'timestamp': timestamp, 'fileformat': 'pcd',
            'is_key_frame': is_key, 'height': 0, 'width': 0, 'filename': filename,
            'prev': sd_tokens[k - 1] if k > 0 else '', 'next': sd_tokens[k + 1] if k + 1 < num_sweeps else ''})
        if not is_key:
            continue
        out['sample'].append({'token': sample_tokens[keyframe], 'timestamp': timestamp, 'scene_token': scene_token,
                              'prev': sample_tokens[keyframe - 1] if keyframe > 0 else '',
                              'next': sample_tokens[keyframe + 1] if keyframe + 1 < config.keyframes else ''})
        _write_labels(config.dataroot, sd_tokens[k], sweep, out)
        _annotate(world, t, sweep, sample_tokens[keyframe], keyframe, instance_tokens, annotations, token)
    for k, chain in annotations.items():
        for i, ann in enumerate(chain):
            ann['prev'] = chain[i - 1]['token'] if i > 0 else ''
            ann['next'] = chain[i + 1]['token'] if i + 1 < len(chain) else ''
        out['sample_annotation'].extend(chain)
        out['instance'].append({'token': instance_tokens[k], 'category_token': make_token('category',
                                                                                            world.agents.category[k]),
                                'nbr_annotations': len(chain), 'first_annotation_token': chain[0]['token'],
                                'last_annotation_token': chain[-1]['token']})
    out['scene'].append({'token': scene_token, 'log_token': log_token, 'nbr_samples': config.keyframes,
                         'first_sample_token': sample_tokens[0], 'last_sample_token': sample_tokens[-1],
                         'name': name, 'description': f'Synthetic street scene (seed {config.seed}, '
                                                      f'ego speed {world.ego_speed:.1f} m/s).'})
    out['points'] = total_points
    return out


def _write_labels(dataroot, sd_token, sweep, out):
    """Key-frame lidarseg (.bin, uint8 raw index) and panoptic (.npz, uint16 raw*1000+instance)."""
    seg_name = f'lidarseg/{VERSION}/{sd_token}_lidarseg.bin'
    sweep.label.astype(np.uint8).tofile(os.path.join(dataroot, seg_name))
    pan_name = f'panoptic/{VERSION}/{sd_token}_panoptic.npz'
    panoptic = sweep.label.astype(np.int64) * 1000 + sweep.instance
    np.savez_compressed(os.path.join(dataroot, pan_name), data=panoptic.astype(np.uint16))
    out['lidarseg'].append({'token': sd_token, 'sample_data_token': sd_token, 'filename': seg_name})
    out['panoptic'].append({'token': sd_token, 'sample_data_token': sd_token, 'filename': pan_name})


def _annotate(world: World, t, sweep, sample_token, keyframe, instance_tokens, annotations, token):
    """Add one annotation per agent at key-frame time t, with points counted from the sweep."""
    centre, size, yaw = world.boxes(t)
    ahead, _, _ = world.boxes(t + 0.01)
    speed = np.hypot(*(ahead[:, :2] - centre[:, :2]).T) / 0.01
    rotation = np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], 1)
    wlh = size[:, [1, 0, 2]]
    num_points = _points_in_boxes(world.sensor_pose(t), sweep.points, centre, wlh, rotation)
    for k, category in enumerate(world.agents.category):
        detection_name = category_to_detection_name(category)
        attribute = attribute_from_speed(detection_name, float(speed[k])) if detection_name else ''
        annotations[k].append({
            'token': token('annotation', keyframe, k), 'sample_token': sample_token,
            'instance_token': instance_tokens[k], 'visibility_token': visibility_token(int(num_points[k])),
            'attribute_tokens': [make_token('attribute', attribute)] if attribute else [],
            'translation': centre[k].tolist(), 'size': wlh[k].tolist(), 'rotation': rotation[k].tolist(),
            'num_lidar_pts': int(num_points[k]), 'num_radar_pts': 0})


def _points_in_boxes(sensor_pose, points, centre, wlh, rotation):
    """Lidar points per box (K,): the devkit's points_in_box on the sweep's points in the global frame.

    :param sensor_pose: 4x4 sensor-to-global transform; points (N, 5) sensor-frame sweep points;
      centre (K, 3), wlh (K, 3), rotation (K, 4) quaternions (w, x, y, z) of the global boxes.
    Only points in a box's bounding square (found by sorting the points along x) are tested.
    """
    xyz = sensor_pose[:3, :3] @ points[:, :3].T.astype(np.float64) + sensor_pose[:3, 3:]
    order = np.argsort(xyz[0])
    x_sorted = xyz[0, order]
    reach = np.hypot(wlh[:, 0], wlh[:, 1]) / 2 + 0.1
    first = np.searchsorted(x_sorted, centre[:, 0] - reach, 'left')
    stop = np.searchsorted(x_sorted, centre[:, 0] + reach, 'right')
    counts = np.zeros(len(centre), np.int64)
    for k in np.flatnonzero(stop > first):
        near = order[first[k]:stop[k]]
        near = near[np.abs(xyz[1, near] - centre[k, 1]) <= reach[k]]
        if len(near):
            box = Box(centre[k], wlh[k], Quaternion(rotation[k]))
            counts[k] = int(points_in_box(box, xyz[:, near]).sum())
    return counts
