"""One synthetic scene: static street, agents and the ego trajectory, scanned by the lidar."""
from dataclasses import dataclass

import numpy as np
from pyquaternion import Quaternion

from polarstream.data.synthetic.agents import Agents, agent_poses, agent_solids, spawn_agents
from polarstream.data.synthetic.raycast import Primitives, cast, ground_distance
from polarstream.data.synthetic.sensor import LidarSpec, ray_directions, sensor_to_ego
from polarstream.data.synthetic.street import (LANES_FORWARD, RAW, SIDEWALK_OUTER, StreetLayout,
                                               build_layout)


@dataclass
class Sweep:
    """One lidar sweep: points (N, 5) float32 (x, y, z, intensity, ring) in the sensor frame, in
    firing order; raw lidarseg label (N,) uint8; panoptic instance id (N,) int64 (0 = stuff)."""
    points: np.ndarray
    label: np.ndarray
    instance: np.ndarray


class World:
    """A random street scene of the given duration (s), driven through by the ego vehicle."""

    def __init__(self, seed: int, duration: float, spec: LidarSpec = LidarSpec()):
        rng = np.random.default_rng(seed)
        self.spec = spec
        self.ego_speed = float(rng.uniform(4.0, 10.0))
        path = self.ego_speed * duration
        cross_s = float(rng.uniform(0.35, 0.75) * path + 20.0)
        s_range = (-110.0, path + 130.0)
        layout = build_layout(rng, s_range, cross_s)
        side = -layout.lots[0].side   # the construction site faces the lot behind the ego start
        site_s = float(rng.uniform(0.2, 0.6) * path)
        if abs(site_s - cross_s) < 25:
            site_s = cross_s - 25.0
        _clear_site(layout, side, site_s)
        self.layout: StreetLayout = layout
        self.agents: Agents = spawn_agents(rng, layout, self.ego_speed, duration, side, site_s)
        self._rays, self._ring = ray_directions(spec)
        self._rng = rng
        self._sensor_to_ego = sensor_to_ego()

    def ego_pose(self, t: float):
        """Ego pose at time t: (translation (3,), rotation Quaternion), yaw only, on the ground."""
        x, y, heading = self.layout.main.to_world(self.ego_speed * t, LANES_FORWARD[0])
        return np.array([float(x), float(y), 0.0]), Quaternion(axis=[0, 0, 1], angle=float(heading))

    def sensor_pose(self, t: float):
        """4x4 transform from the sensor frame to the world frame at time t."""
        translation, rotation = self.ego_pose(t)
        ego = np.eye(4)
        ego[:3, :3], ego[:3, 3] = rotation.rotation_matrix, translation
        return ego @ self._sensor_to_ego

    def boxes(self, t: float):
        """Annotation boxes at time t: centres (K, 3), sizes (K, 3) as (l, w, h), yaws (K,)."""
        xy, yaw = agent_poses(self.agents, self.layout, t)
        centre = np.concatenate([xy, self.agents.size[:, 2:3] / 2], axis=1)
        return centre, self.agents.size.copy(), yaw

    def scan(self, t: float) -> Sweep:
        """Cast one full revolution at time t (the world is frozen during the revolution)."""
        spec, rng = self.spec, self._rng
        pose = self.sensor_pose(t)
        origin, rotation = pose[:3, 3], pose[:3, :3]
        directions = self._rays @ rotation.T
        xy, yaw = agent_poses(self.agents, self.layout, t)
        agent_boxes, agent_ellipsoids = agent_solids(self.agents, xy, yaw)
        solids = [Primitives.concatenate('box', [self.layout.boxes, agent_boxes]),
                  Primitives.concatenate('ellipsoid', [self.layout.ellipsoids, agent_ellipsoids])]
        hits = cast(origin, directions, solids, spec.max_range)
        t_ground = ground_distance(origin, directions, spec.max_range)
        on_ground = t_ground < hits.t
        distance = np.where(on_ground, t_ground, hits.t)
        normal = np.where(on_ground[:, None], np.array([0.0, 0.0, 1.0]), hits.normal)
        hit_points = origin + distance[:, None] * directions
        label = np.where(on_ground, 0, hits.label)
        ground = np.flatnonzero(on_ground)
        label[ground] = self.layout.ground_label(hit_points[ground, 0], hit_points[ground, 1])
        instance = np.where(on_ground, 0, hits.instance)
        reflectance = np.where(on_ground, _ground_reflectance(label), hits.reflectance)

        n = len(directions)
        spurious = rng.random(n) < spec.noise_rate
        distance = np.where(spurious, rng.uniform(spec.min_range, 25.0, n), distance)
        label = np.where(spurious, RAW['noise'], label)
        instance = np.where(spurious, 0, instance)
        keep = np.isfinite(distance) & (distance >= spec.min_range) & (rng.random(n) >= spec.dropout)
        distance = np.where(keep, distance + rng.normal(0.0, spec.range_noise, n), 0.0)

        cos_incidence = np.abs((normal * directions).sum(1))
        intensity = 255.0 * reflectance * (0.25 + 0.75 * cos_incidence) * (1.0 - 0.5 * distance / spec.max_range)
        intensity = np.clip(np.round(intensity + rng.normal(0.0, 2.0, n)), 0, 255)
        intensity = np.where(spurious, rng.integers(0, 8, n), intensity)

        points = np.concatenate([distance[:, None] * self._rays, intensity[:, None], self._ring[:, None]], 1)
        return Sweep(points[keep].astype(np.float32), label[keep].astype(np.uint8), instance[keep])


_GROUND_REFLECTANCE = {RAW['flat.driveable_surface']: 0.12, RAW['flat.sidewalk']: 0.25,
                       RAW['flat.terrain']: 0.3, RAW['flat.other']: 0.18}


def _ground_reflectance(label):
    out = np.zeros(len(label))
    for raw, value in _GROUND_REFLECTANCE.items():
        out[label == raw] = value
    return out


def _clear_site(layout: StreetLayout, side: int, site_s: float):
    """Remove static solids from the construction site (|s - site_s| < 12, beyond the sidewalk)."""
    for name in ('boxes', 'ellipsoids'):
        prims = getattr(layout, name)
        s, d = layout.main.to_road(prims.center[:, 0], prims.center[:, 1])
        inside = (np.abs(s - site_s) < 12.0) & (np.sign(d) == side) & (np.abs(d) > SIDEWALK_OUTER)
        keep = ~inside
        setattr(layout, name, Primitives(prims.kind, *[getattr(prims, f)[keep] for f in
                                                       ('center', 'size', 'yaw', 'label', 'instance',
                                                        'reflectance')]))
