"""Detection results JSON in the nuScenes submission format (global frame)."""
import json
import math
from typing import Dict, Iterable, List

import numpy as np

from polarstream.data.attributes import attribute_from_speed
from polarstream.data.classes import DETECTION_CLASSES
from polarstream.data.frames import lidar_boxes_to_global, yaw_quaternion

LIDAR_META = {'use_camera': False, 'use_lidar': True, 'use_radar': False, 'use_map': False, 'use_external': False}


def lidar_detections_to_results(sample_token: str, global_from_lidar: np.ndarray, boxes: np.ndarray,
                                velocities: np.ndarray, labels: np.ndarray, scores: np.ndarray) -> List[Dict]:
    """Detections of one sample in its lidar frame -> nuScenes result records.

    :param boxes: (K, 7) x, y, z, l, w, h, yaw; velocities: (K, 2) vx, vy (lidar frame);
        labels: (K,) indices into DETECTION_CLASSES; scores: (K,) in [0, 1].
    The attribute name comes from the speed (``attribute_from_speed``).
    """
    boxes = np.asarray(boxes, float).reshape(-1, 7)
    velocities = np.asarray(velocities, float).reshape(-1, 2)
    labels, scores = np.asarray(labels).reshape(-1), np.asarray(scores, float).reshape(-1)
    if not len(boxes) == len(velocities) == len(labels) == len(scores):
        raise ValueError('boxes, velocities, labels and scores must have the same length')
    if not np.all(np.isfinite(boxes)) or np.any(boxes[:, 3:6] <= 0):
        raise ValueError(f'{sample_token}: boxes must be finite with positive sizes')
    if np.any((labels < 0) | (labels >= len(DETECTION_CLASSES))):
        raise ValueError(f'{sample_token}: labels must be in 0..{len(DETECTION_CLASSES) - 1}')
    if not np.all(np.isfinite(scores)):
        raise ValueError(f'{sample_token}: scores must be finite')
    velocities = np.where(np.isfinite(velocities), velocities, 0.0)
    translation, wlh, yaw, global_velocity = lidar_boxes_to_global(boxes, velocities, global_from_lidar)
    records = []
    for k in range(len(boxes)):
        name = DETECTION_CLASSES[int(labels[k])]
        vx, vy = (float(v) for v in global_velocity[k])
        records.append({'sample_token': sample_token, 'translation': [float(v) for v in translation[k]],
                        'size': [float(v) for v in wlh[k]], 'rotation': [float(v) for v in yaw_quaternion(yaw[k]).elements],
                        'velocity': [vx, vy], 'detection_name': name, 'detection_score': float(scores[k]),
                        'attribute_name': attribute_from_speed(name, math.hypot(vx, vy))})
    return records


def write_detection_results(path: str, results: Dict[str, List[Dict]], sample_tokens: Iterable[str],
                            meta: Dict = None, max_boxes_per_sample: int = 500) -> str:
    """Write the results JSON: every token of ``sample_tokens`` appears (``[]`` when it has no box).

    Keeps the ``max_boxes_per_sample`` highest-scoring boxes per sample (the devkit's limit).
    """
    sample_tokens = list(sample_tokens)
    unknown = set(results) - set(sample_tokens)
    if unknown:
        raise ValueError(f'results for {len(unknown)} sample tokens outside the evaluated samples')
    out = {}
    for token in sample_tokens:
        records = sorted(results.get(token, []), key=lambda r: -r['detection_score'])
        out[token] = records[:max_boxes_per_sample]
    with open(path, 'w') as f:
        json.dump({'meta': dict(meta or LIDAR_META), 'results': out}, f)
    return path
