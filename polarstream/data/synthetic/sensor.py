"""The simulated spinning lidar: beam layout, firing order and the LIDAR_TOP mount."""
from dataclasses import dataclass

import numpy as np
from pyquaternion import Quaternion

# Mount of LIDAR_TOP on the ego vehicle (ego frame: x forward, y left, z up, origin on the ground
# below the rear axle), taken from a real nuScenes calibration: the sensor's +x points to the
# vehicle's right, with about half a degree of roll and pitch.
LIDAR_TOP_TRANSLATION = (0.943713, 0.0, 1.84023)
LIDAR_TOP_ROTATION = (0.7077955119163518, -0.006492242056004365, 0.010646214713995808,
                      -0.7063073142877817)  # (w, x, y, z)


@dataclass(frozen=True)
class LidarSpec:
    """A 32-beam spinning lidar like the nuScenes HDL-32E.

    beams: number of lasers, evenly spaced in elevation over [min_elevation_deg, max_elevation_deg].
    azimuth_steps: firings per revolution (each firing shoots all beams at one azimuth).
    max_range / min_range: returns outside (m) are dropped.
    range_noise: std of the gaussian range noise (m).
    dropout: probability that a return is lost.
    noise_rate: probability that a firing yields a spurious return (labelled 'noise').
    """
    beams: int = 32
    min_elevation_deg: float = -30.67
    max_elevation_deg: float = 10.67
    azimuth_steps: int = 1084
    max_range: float = 70.0
    min_range: float = 1.0
    range_noise: float = 0.015
    dropout: float = 0.02
    noise_rate: float = 0.0005

    def __post_init__(self):
        if self.beams < 1 or self.azimuth_steps < 8:
            raise ValueError('LidarSpec needs beams >= 1 and azimuth_steps >= 8')
        if not 0 < self.min_range < self.max_range:
            raise ValueError('LidarSpec needs 0 < min_range < max_range')


def ray_directions(spec: LidarSpec):
    """Unit ray directions in the sensor frame, in firing order.

    Firings sweep azimuth from -pi counter-clockwise; each firing lists the beams from the lowest
    to the highest.
    :return: (directions (R, 3) float64, ring (R,) int64) with R = azimuth_steps * beams.
    """
    elevation = np.deg2rad(np.linspace(spec.min_elevation_deg, spec.max_elevation_deg, spec.beams))
    azimuth = -np.pi + (np.arange(spec.azimuth_steps) + 0.5) * (2 * np.pi / spec.azimuth_steps)
    az, el = np.meshgrid(azimuth, elevation, indexing='ij')
    directions = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    ring = np.broadcast_to(np.arange(spec.beams), az.shape)
    return directions.reshape(-1, 3), ring.reshape(-1).astype(np.int64)


def sensor_to_ego() -> np.ndarray:
    """4x4 transform from the LIDAR_TOP frame to the ego frame."""
    matrix = np.eye(4)
    matrix[:3, :3] = Quaternion(LIDAR_TOP_ROTATION).rotation_matrix
    matrix[:3, 3] = LIDAR_TOP_TRANSLATION
    return matrix
