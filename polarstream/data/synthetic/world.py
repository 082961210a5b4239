"""One synthetic scene: static street, agents and the ego trajectory, scanned by the lidar."""
from dataclasses import dataclass

import numpy as np
from pyquaternion import Quaternion

from polarstream.data.synthetic.agents import Agents, agent_parts, agent_poses, agent_solids, spawn_agents
from polarstream.data.synthetic.raycast import Hits, Primitives, cast, ground_distance
from polarstream.data.synthetic.raygrid import RayGrid
from polarstream.data.synthetic.sensor import LidarSpec, ray_directions, sensor_to_ego
from polarstream.data.synthetic.street import (LANES_FORWARD, RAW, SIDEWALK_OUTER, StreetLayout,
                                               build_layout)


@dataclass
class Sweep:
    """One lidar sweep: points (N, 5) float32 (x, y, z, intensity, ring) in the sensor frame, in
    firing order; raw lidarseg label (N,) uint8; panoptic instance id (N,) int32 (0 = stuff)."""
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
        self._parts = agent_parts(self.agents)
        rays, self._ring = ray_directions(spec)
        self._rays = np.ascontiguousarray(rays.T)   # (3, R) sensor frame
        self._rng = rng
        self._sensor_to_ego = sensor_to_ego()
        # The ego moves on flat ground with yaw only, so in the frame that follows the sensor's
        # position and the ego heading (the "heading frame") the rays and the ground never change.
        self._grid = RayGrid(self._sensor_to_ego[:3, :3] @ self._rays, spec.beams)
        self._origin = np.array([0.0, 0.0, self._sensor_to_ego[2, 3]])
        self._t_ground = ground_distance(self._origin, self._grid.d[2], spec.max_range)

    def ego_heading(self, t: float) -> float:
        """Ego yaw (rad) at time t."""
        return float(self.layout.main.to_world(self.ego_speed * t, LANES_FORWARD[0])[2])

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
        return self._measure(self._surface_hits(t))

    def _surface_hits(self, t: float) -> Hits:
        """Nearest surface (solid or ground) along every ray at time t, cast in the heading frame."""
        spec, grid = self.spec, self._grid
        sensor_xy, heading = self.sensor_pose(t)[:2, 3], self.ego_heading(t)
        xy, yaw = agent_poses(self.agents, self.layout, t)
        solids = [Primitives.concatenate(kind, [static, agent_solids(parts, xy, yaw)]).in_frame(sensor_xy, heading)
                  for kind, static, parts in (('box', self.layout.boxes, self._parts[0]),
                                              ('ellipsoid', self.layout.ellipsoids, self._parts[1]))]
        hits = cast(self._origin, grid, solids, spec.max_range)
        ground = np.flatnonzero(self._t_ground < hits.t)
        distance = self._t_ground[ground]
        local_x, local_y = distance * np.take(grid.d[0], ground), distance * np.take(grid.d[1], ground)
        c, s = np.cos(heading), np.sin(heading)
        label = self.layout.ground_label(sensor_xy[0] + c * local_x - s * local_y,
                                         sensor_xy[1] + s * local_x + c * local_y)
        hits.t[ground], hits.label[ground], hits.instance[ground] = distance, label, 0
        hits.reflectance[ground] = _GROUND_REFLECTANCE[label]
        hits.cos_incidence[ground] = -np.take(grid.d32[2], ground)
        return hits

    def _measure(self, hits: Hits) -> Sweep:
        """The returns of one revolution: dropout, spurious returns, range noise and intensity."""
        spec, rng, n = self.spec, self._rng, len(hits.t)
        spurious = rng.random(n, dtype=np.float32) < spec.noise_rate
        dropped = rng.random(n, dtype=np.float32) < spec.dropout
        returned = (hits.t >= spec.min_range) & (hits.t <= spec.max_range)
        kept = np.flatnonzero((spurious | returned) & ~dropped)
        label, instance = hits.label[kept], hits.instance[kept]
        reflectance, cos_incidence, distance = hits.reflectance[kept], hits.cos_incidence[kept], hits.t[kept]
        noisy = np.flatnonzero(spurious[kept])
        label[noisy], instance[noisy] = RAW['noise'], 0
        distance[noisy] = rng.uniform(spec.min_range, 25.0, len(noisy))
        distance = (distance + spec.range_noise * rng.standard_normal(len(kept))).astype(np.float32)
        intensity = 255.0 * reflectance * (0.25 + 0.75 * cos_incidence) * (1.0 - (0.5 / spec.max_range) * distance)
        intensity += 2.0 * rng.standard_normal(len(kept), dtype=np.float32)
        intensity = np.clip(np.round(intensity), 0, 255)
        intensity[noisy] = rng.integers(0, 8, len(noisy))
        points = np.empty((len(kept), 5), np.float32)
        for axis in range(3):
            points[:, axis] = distance * np.take(self._rays[axis], kept)
        points[:, 3] = intensity
        points[:, 4] = np.take(self._ring, kept)
        return Sweep(points, label, instance)


_GROUND_REFLECTANCE = np.zeros(max(RAW.values()) + 1, np.float32)
_GROUND_REFLECTANCE[[RAW['flat.driveable_surface'], RAW['flat.sidewalk'], RAW['flat.terrain'],
                     RAW['flat.other']]] = (0.12, 0.25, 0.3, 0.18)


def _clear_site(layout: StreetLayout, side: int, site_s: float):
    """Remove static solids from the construction site (|s - site_s| < 12, beyond the sidewalk)."""
    for name in ('boxes', 'ellipsoids'):
        prims = getattr(layout, name)
        s, d = layout.main.to_road(prims.center[:, 0], prims.center[:, 1])
        inside = (np.abs(s - site_s) < 12.0) & (np.sign(d) == side) & (np.abs(d) > SIDEWALK_OUTER)
        setattr(layout, name, prims.take(~inside))
