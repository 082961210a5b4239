"""Exact conversions of boxes between the nuScenes global frame and a lidar frame.

Project boxes are ``(x, y, z, l, w, h, yaw)`` in the lidar frame, l along the heading, yaw CCW
from +x. nuScenes boxes are gravity aligned in the global frame (``wlh`` and a yaw quaternion).
Because LIDAR_TOP is tilted by a fraction of a degree, the lidar-frame yaw is defined as the
azimuth of the box heading projected onto the lidar xy-plane, and the lidar-frame velocity as the
xy part of the global (vx, vy, 0) expressed in the lidar frame. Both maps are inverted exactly,
so ground truth taken to the lidar frame and written back scores perfectly.
"""
import numpy as np
from pyquaternion import Quaternion


def rigid_inverse(matrix: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform."""
    inverse = np.eye(4)
    inverse[:3, :3] = matrix[:3, :3].T
    inverse[:3, 3] = -matrix[:3, :3].T @ matrix[:3, 3]
    return inverse


def is_rigid_pose(pose: np.ndarray, tolerance: float = 1e-4) -> bool:
    """True for a finite 4x4 pose ``[[R, t], [0, 1]]`` with ``R`` orthonormal (within
    ``tolerance``): the poses the streaming runtime and the point-file readers accept."""
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        return False
    rotation = pose[:3, :3]
    return bool(close_to(pose[3], _LAST_ROW, tolerance)
                and close_to(rotation.T @ rotation, _IDENTITY, tolerance))


_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])
_IDENTITY = np.eye(3)


def close_to(a: np.ndarray, b: np.ndarray, atol: float) -> bool:
    """``np.allclose(a, b, atol=atol)`` (rtol 1e-5, NaN never close) for same-shape float
    arrays, without its overhead (a per-sector check of the streaming runtime)."""
    return bool((np.abs(a - b) <= atol + 1e-5 * np.abs(b)).all())


def global_boxes_to_lidar(translation, wlh, rotation, velocity, global_from_lidar):
    """nuScenes global boxes -> lidar-frame boxes.

    :param translation: (K, 3) centres; wlh: (K, 3); rotation: K quaternions (w, x, y, z);
        velocity: (K, 2) global vx, vy (NaN allowed); global_from_lidar: (4, 4).
    :return: boxes (K, 7) float64, velocities (K, 2) float64.
    """
    translation, wlh, velocity = (np.asarray(a, float).reshape(-1, n) for a, n in
                                  ((translation, 3), (wlh, 3), (velocity, 2)))
    lidar_from_global = rigid_inverse(global_from_lidar)
    rot = lidar_from_global[:3, :3]
    centre = translation @ rot.T + lidar_from_global[:3, 3]
    heading = np.array([Quaternion(q).rotation_matrix[:, 0] for q in rotation]).reshape(-1, 3) @ rot.T
    yaw = np.arctan2(heading[:, 1], heading[:, 0])
    lidar_velocity = np.concatenate([velocity, np.zeros((len(velocity), 1))], 1) @ rot.T
    boxes = np.concatenate([centre, wlh[:, [1, 0, 2]], yaw[:, None]], 1)
    return boxes, lidar_velocity[:, :2]


def lidar_boxes_to_global(boxes, velocity, global_from_lidar):
    """Lidar-frame boxes -> nuScenes global boxes (the exact inverse of global_boxes_to_lidar).

    :param boxes: (K, 7); velocity: (K, 2) lidar-frame vx, vy; global_from_lidar: (4, 4).
    :return: translation (K, 3), wlh (K, 3), global yaw (K,), global velocity (K, 2).
    """
    boxes = np.asarray(boxes, float).reshape(-1, 7)
    velocity = np.asarray(velocity, float).reshape(-1, 2)
    rot = global_from_lidar[:3, :3]
    translation = boxes[:, :3] @ rot.T + global_from_lidar[:3, 3]
    yaw = boxes[:, 6]
    normal = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], 1) @ rot.T
    heading = np.stack([normal[:, 1], -normal[:, 0], np.zeros_like(yaw)], 1)
    forward = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], 1) @ rot.T
    heading *= np.where((heading * forward).sum(1) < 0, -1.0, 1.0)[:, None]
    global_yaw = np.arctan2(heading[:, 1], heading[:, 0])
    global_velocity = np.linalg.solve(rot.T[:2, :2][None], velocity[..., None])[..., 0] if len(velocity) else \
        np.zeros((0, 2))
    return translation, boxes[:, [4, 3, 5]], global_yaw, global_velocity


def yaw_quaternion(yaw: float) -> Quaternion:
    """Rotation about +z by yaw (rad)."""
    return Quaternion(axis=[0.0, 0.0, 1.0], angle=float(yaw))
