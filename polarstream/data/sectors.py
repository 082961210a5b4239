"""Azimuth sectors (DESIGN.md section 1).

Sector i of n covers azimuth [THETA_MIN + i*D, THETA_MIN + (i+1)*D) with D = THETA_RANGE / n. The
range [-3.1488, 3.1488) is a little wider than [-pi, pi], so every atan2 lies inside it; a point
belongs to sector ``clamp(floor((theta - THETA_MIN) / D), 0, n - 1)``, which puts every point in
exactly one sector. Boxes are assigned by the azimuth of their centre with the same rule.

Each sector is processed in the canonical frame of sector 0: x, y rotated by -i*D, box yaw and
velocity likewise, and theta_canonical = theta - i*D (not re-wrapped, so it always lies in sector
0's azimuth range).
"""
import math
from dataclasses import dataclass
from typing import List, Sequence, TypeVar

import numpy as np
import torch

from polarstream.data.sector_counts import SECTOR_COUNTS

THETA_MIN = -3.1488
THETA_RANGE = 6.2976
FEATURES = ('r', 'theta', 'z', 'x', 'y', 'intensity', 'time_lag')
ArrayOrTensor = TypeVar('ArrayOrTensor', np.ndarray, torch.Tensor)


def sector_width(num_sectors: int) -> float:
    """Azimuth width D (rad) of one sector."""
    if num_sectors not in SECTOR_COUNTS:
        raise ValueError(f'num_sectors must be one of {SECTOR_COUNTS}, got {num_sectors}')
    return THETA_RANGE / num_sectors


def sector_of(theta: np.ndarray, num_sectors: int) -> np.ndarray:
    """Sector index (N,) int64 of azimuths theta (N,)."""
    width = sector_width(num_sectors)
    return np.clip(np.floor((np.asarray(theta, float) - THETA_MIN) / width), 0, num_sectors - 1).astype(np.int64)


def sector_angle(sector: int, num_sectors: int) -> float:
    """Rotation (rad, CCW) from the canonical frame of sector 0 to the frame of ``sector``."""
    return sector * sector_width(num_sectors) if num_sectors > 1 else 0.0


def rotate_xy(xy: ArrayOrTensor, angle: float) -> ArrayOrTensor:
    """Rotates the (x, y) of the last dimension of ``xy [..., 2]`` (points or vectors, a numpy
    array or a torch tensor) counter-clockwise by ``angle`` (rad); the result has ``xy``'s dtype.
    An array is rotated in float64, a tensor in its own dtype."""
    x, y = xy[..., 0], xy[..., 1]
    if isinstance(xy, np.ndarray):
        c, s = np.cos(angle), np.sin(angle)
        return np.stack([c * x - s * y, s * x + c * y], axis=-1).astype(xy.dtype)
    return rotate_xy_by(xy, math.cos(angle), math.sin(angle))


def rotate_xy_by(xy: torch.Tensor, cos, sin) -> torch.Tensor:
    """:func:`rotate_xy` of a tensor by the angle's cosine and sine: Python floats, or, for a
    float32 / float64 tensor, 0-dim tensors of its dtype (e.g. from a device table: nothing is
    read back), which give the same bits as the floats they hold."""
    x, y = xy[..., 0], xy[..., 1]
    return torch.stack((cos * x - sin * y, sin * x + cos * y), dim=-1)


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (angle + np.pi) % (2 * np.pi) - np.pi


@dataclass
class PointSector:
    """Points of one sector in its canonical frame.

    features (Ni, 7) float32: r, theta - i*D, z, x, y (rotated by -i*D), intensity, time_lag;
    indices (Ni,) int64: rows of the original cloud, increasing.
    """
    sector: int
    features: np.ndarray
    indices: np.ndarray


@dataclass
class BoxSector:
    """Boxes of one sector in its canonical frame: boxes (Ki, 7), velocities (Ki, 2), indices (Ki,)."""
    sector: int
    boxes: np.ndarray
    velocities: np.ndarray
    indices: np.ndarray


def slice_points(points: np.ndarray, num_sectors: int) -> List[PointSector]:
    """Split a cloud (N, 5) (x, y, z, intensity, time_lag) into canonical sectors."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 5:
        raise ValueError(f'points must be (N, 5) x, y, z, intensity, time_lag; got {points.shape}')
    width = sector_width(num_sectors)
    theta = np.arctan2(points[:, 1], points[:, 0])
    r = np.hypot(points[:, 0], points[:, 1])
    sector = sector_of(theta, num_sectors)
    out = []
    for i in range(num_sectors):
        idx = np.flatnonzero(sector == i)
        xy = rotate_xy(points[idx, :2].astype(np.float64), -i * width)
        features = np.stack([r[idx], theta[idx] - i * width, points[idx, 2], xy[:, 0], xy[:, 1],
                             points[idx, 3], points[idx, 4]], axis=1).astype(np.float32)
        out.append(PointSector(i, features, idx))
    return out


def boxes_to_canonical(boxes: np.ndarray, velocities: np.ndarray, sector: int, num_sectors: int):
    """Rotate boxes (K, 7) and velocities (K, 2) of ``sector`` into the canonical frame."""
    return _rotate_boxes(boxes, velocities, -sector * sector_width(num_sectors))


def boxes_from_canonical(boxes: np.ndarray, velocities: np.ndarray, sector: int, num_sectors: int):
    """Inverse of boxes_to_canonical."""
    return _rotate_boxes(boxes, velocities, sector * sector_width(num_sectors))


def _rotate_boxes(boxes, velocities, angle):
    boxes = np.array(boxes, dtype=np.float64).reshape(-1, 7)
    velocities = np.array(velocities, dtype=np.float64).reshape(-1, 2)
    boxes[:, :2] = rotate_xy(boxes[:, :2], angle)
    boxes[:, 6] = wrap_angle(boxes[:, 6] + angle)
    return boxes, rotate_xy(velocities, angle)


def slice_boxes(boxes: np.ndarray, velocities: np.ndarray, num_sectors: int) -> List[BoxSector]:
    """Assign boxes (K, 7) to sectors by the azimuth of their centre; canonical frame per sector."""
    boxes = np.asarray(boxes).reshape(-1, 7)
    sector = sector_of(np.arctan2(boxes[:, 1], boxes[:, 0]), num_sectors)
    out = []
    for i in range(num_sectors):
        idx = np.flatnonzero(sector == i)
        b, v = boxes_to_canonical(boxes[idx], np.asarray(velocities).reshape(-1, 2)[idx], i, num_sectors)
        out.append(BoxSector(i, b.astype(np.float32), v.astype(np.float32), idx))
    return out


def unslice(values: Sequence[np.ndarray], indices: Sequence[np.ndarray], total: int) -> np.ndarray:
    """Scatter per-sector values (Ni, ...) back to the original order (total, ...).

    Raises ValueError unless the sector indices cover 0..total-1 exactly once.
    """
    flat = np.concatenate([np.asarray(i, dtype=np.int64) for i in indices])
    if len(flat) != total or np.any(np.bincount(flat, minlength=total) != 1):
        raise ValueError('sector indices must cover every point exactly once')
    stacked = np.concatenate([np.asarray(v) for v in values])
    out = np.empty((total,) + stacked.shape[1:], dtype=stacked.dtype)
    out[flat] = stacked
    return out
