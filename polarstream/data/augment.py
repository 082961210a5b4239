"""Train-time global augmentation of a whole sample, applied before sector slicing (DESIGN.md 2.2).

One similarity transform A = translate . scale . rotate_z . flips is drawn per sample and applied
to the points, the box centres, sizes and velocities, and to the previous accumulated cloud; the
ego motion between the two clouds becomes A T A^-1 so that both stay consistent.
"""
from dataclasses import dataclass
from typing import Dict, Tuple

import numpy as np

from polarstream.data.sectors import wrap_angle


@dataclass(frozen=True)
class GlobalAugmentation:
    """flip_x: probability of mirroring across the x axis (y -> -y); flip_y: across the y axis
    (x -> -x); rotation: yaw range (rad); scale: factor range; translation_std: per-axis std (m)."""
    flip_x: float = 0.5
    flip_y: float = 0.5
    rotation: Tuple[float, float] = (-0.3925, 0.3925)
    scale: Tuple[float, float] = (0.95, 1.05)
    translation_std: float = 0.2

    def draw(self, rng: np.random.Generator) -> Dict:
        """Random parameters: flip_x, flip_y (bool), angle, scale, translation (3,)."""
        return {'flip_x': bool(rng.random() < self.flip_x), 'flip_y': bool(rng.random() < self.flip_y),
                'angle': float(rng.uniform(*self.rotation)), 'scale': float(rng.uniform(*self.scale)),
                'translation': rng.normal(0.0, self.translation_std, 3)}

    def __call__(self, item: Dict, rng: np.random.Generator) -> Dict:
        """Augmented copy of a dataset item (see LidarKeyframeDataset); adds ``augmentation`` (4, 4)."""
        return apply_augmentation(item, self.draw(rng))


def augmentation_matrix(params: Dict) -> np.ndarray:
    """4x4 similarity transform of the parameters (flips first, then rotation, scale, translation)."""
    flip = np.diag([-1.0 if params['flip_y'] else 1.0, -1.0 if params['flip_x'] else 1.0, 1.0])
    c, s = np.cos(params['angle']), np.sin(params['angle'])
    matrix = np.eye(4)
    matrix[:3, :3] = params['scale'] * np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ flip
    matrix[:3, 3] = params['translation']
    return matrix


def _transform_points(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    out = points.copy()
    out[:, :3] = (points[:, :3].astype(np.float64) @ matrix[:3, :3].T + matrix[:3, 3]).astype(points.dtype)
    return out


def transform_boxes(boxes: np.ndarray, velocities: np.ndarray, params: Dict):
    """Apply augmentation parameters to boxes (K, 7) and velocities (K, 2)."""
    matrix = augmentation_matrix(params)
    boxes = np.array(boxes, dtype=np.float64).reshape(-1, 7)
    yaw = boxes[:, 6]
    if params['flip_x']:
        yaw = -yaw
    if params['flip_y']:
        yaw = np.pi - yaw
    out = boxes.copy()
    out[:, :3] = boxes[:, :3] @ matrix[:3, :3].T + matrix[:3, 3]
    out[:, 3:6] = boxes[:, 3:6] * params['scale']
    out[:, 6] = wrap_angle(yaw + params['angle'])
    v = np.concatenate([np.asarray(velocities, float).reshape(-1, 2), np.zeros((len(boxes), 1))], 1)
    return out.astype(np.float32), (v @ matrix[:3, :3].T)[:, :2].astype(np.float32)


def apply_augmentation(item: Dict, params: Dict) -> Dict:
    """Augmented copy of an item for the given parameters."""
    matrix = augmentation_matrix(params)
    out = dict(item)
    out['points'] = _transform_points(item['points'], matrix)
    out['boxes'], out['velocities'] = transform_boxes(item['boxes'], item['velocities'], params)
    if 'prev_points' in item:
        out['prev_points'] = _transform_points(item['prev_points'], matrix)
        out['prev_to_current'] = matrix @ item['prev_to_current'] @ np.linalg.inv(matrix)
    out['augmentation'] = matrix
    return out
