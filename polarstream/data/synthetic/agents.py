"""Annotated objects of the synthetic world: catalogue, spawning, motion and solid parts.

Every agent moves along a road frame (main road or cross street) in curvilinear coordinates:
s(t) = s0 + v t, d(t) = d0 + a sin(w t + phase). Moving agents face their direction of motion;
still agents keep a fixed yaw relative to the road. Speeds are either 0 or >= 0.8 m/s.
"""
from dataclasses import dataclass
from typing import List

import numpy as np

from polarstream.data.synthetic.raycast import Primitives
from polarstream.data.synthetic.street import (BIKE_LANE, LANES_BACKWARD, LANES_FORWARD, RAW,
                                               SIDEWALK_OUTER, StreetLayout)

# Mean size (length along heading, width, height) in metres per category and state.
SIZES = {
    'vehicle.car': (4.6, 1.95, 1.7), 'vehicle.truck': (7.0, 2.5, 2.9), 'vehicle.bus.rigid': (11.0, 2.95, 3.4),
    'vehicle.bus.bendy': (17.5, 2.95, 3.3), 'vehicle.trailer': (10.0, 2.9, 3.8),
    'vehicle.construction': (6.4, 2.8, 3.2), 'human.pedestrian.adult': (0.7, 0.65, 1.75),
    'human.pedestrian.child': (0.5, 0.5, 1.25), 'human.pedestrian.police_officer': (0.7, 0.65, 1.8),
    'human.pedestrian.construction_worker': (0.7, 0.65, 1.78), 'vehicle.motorcycle': (2.1, 0.8, 1.5),
    'vehicle.bicycle': (1.75, 0.6, 1.7), 'movable_object.trafficcone': (0.41, 0.41, 1.0),
    'movable_object.barrier': (0.5, 2.5, 1.0), 'movable_object.pushable_pullable': (0.6, 0.6, 1.1),
}
PARKED_CYCLE_HEIGHT = {'vehicle.bicycle': 1.1, 'vehicle.motorcycle': 1.2}

# Solid parts in box-local fractions: (kind, x centre / l, y centre / w, z bottom / h, z top / h,
# length / l, width / w). The parts stay inside the (slightly shrunk) annotation box.
_PEDESTRIAN = [('box', 0.0, 0.0, 0.0, 0.86, 0.55, 0.7), ('ellipsoid', 0.0, 0.0, 0.86, 1.0, 0.42, 0.45)]
_CYCLE_FRAME = ('box', 0.0, 0.0, 0.05, 0.55, 0.95, 0.35)
_RIDER = ('box', -0.1, 0.0, 0.45, 1.0, 0.3, 0.8)
_PARKED_CYCLE = ('box', 0.0, 0.0, 0.08, 1.0, 0.95, 0.35)
PARTS = {
    'vehicle.car': [('box', 0.0, 0.0, 0.12, 0.55, 1.0, 1.0), ('box', -0.05, 0.0, 0.55, 1.0, 0.55, 0.92)],
    'vehicle.truck': [('box', 0.38, 0.0, 0.1, 0.8, 0.22, 1.0), ('box', -0.11, 0.0, 0.12, 1.0, 0.76, 1.0)],
    'vehicle.bus.rigid': [('box', 0.0, 0.0, 0.08, 1.0, 1.0, 1.0)],
    'vehicle.bus.bendy': [('box', 0.22, 0.0, 0.08, 1.0, 0.55, 1.0), ('box', -0.28, 0.0, 0.08, 1.0, 0.43, 1.0)],
    'vehicle.trailer': [('box', 0.0, 0.0, 0.28, 1.0, 1.0, 1.0), ('box', 0.46, 0.0, 0.1, 0.28, 0.06, 0.1)],
    'vehicle.construction': [('box', -0.1, 0.0, 0.1, 0.45, 0.8, 1.0), ('box', 0.1, 0.0, 0.45, 1.0, 0.35, 0.8),
                             ('box', 0.42, 0.0, 0.25, 0.6, 0.16, 0.3)],
    'human.pedestrian.adult': _PEDESTRIAN, 'human.pedestrian.child': _PEDESTRIAN,
    'human.pedestrian.police_officer': _PEDESTRIAN, 'human.pedestrian.construction_worker': _PEDESTRIAN,
    'movable_object.trafficcone': [('box', 0.0, 0.0, 0.0, 0.06, 1.0, 1.0),
                                   ('ellipsoid', 0.0, 0.0, 0.04, 1.0, 0.55, 0.55)],
    'movable_object.barrier': [('box', 0.0, 0.0, 0.0, 1.0, 0.9, 0.98)],
    'movable_object.pushable_pullable': [('box', 0.0, 0.0, 0.0, 1.0, 0.95, 0.95)],
}
REFLECTANCE = {'vehicle': 0.45, 'human': 0.3, 'movable_object.trafficcone': 0.85,
               'movable_object.barrier': 0.6, 'movable_object.pushable_pullable': 0.35}
_SHRINK = 0.03  # m kept between a part and its annotation box on each side


@dataclass
class Agents:
    """K agents as parallel arrays; instance ids are 1..K in this order."""
    category: List[str]
    frame: np.ndarray      # (K,) 0 = main road, 1 = cross street
    s0: np.ndarray
    d0: np.ndarray
    speed: np.ndarray      # (K,) signed speed along s (m/s)
    weave: np.ndarray      # (K,) lateral amplitude (m)
    omega: np.ndarray
    phase: np.ndarray
    yaw_offset: np.ndarray  # (K,) yaw relative to the road for still agents
    size: np.ndarray       # (K, 3) l, w, h
    with_rider: np.ndarray  # (K,) bool, cycles only

    def __len__(self):
        return len(self.category)

    @property
    def moving(self):
        return self.speed != 0


def agent_poses(agents: Agents, layout: StreetLayout, t: float):
    """World pose of every agent at time t.

    :return: (xy (K, 2), yaw (K,)) with the box centre at height size[:, 2] / 2.
    """
    xy, road_heading = _positions(agents, layout, t)
    ahead, _ = _positions(agents, layout, t + 1e-3)
    motion_yaw = np.arctan2(ahead[:, 1] - xy[:, 1], ahead[:, 0] - xy[:, 0])
    yaw = np.where(agents.moving, motion_yaw, road_heading + agents.yaw_offset)
    return xy, (yaw + np.pi) % (2 * np.pi) - np.pi


def _positions(agents, layout, t):
    s = agents.s0 + agents.speed * t
    d = agents.d0 + agents.weave * np.sin(agents.omega * t + agents.phase)
    xy = np.zeros((len(agents), 2))
    heading = np.zeros(len(agents))
    for frame_id, frame in enumerate((layout.main, layout.cross)):
        m = agents.frame == frame_id
        x, y, h = frame.to_world(s[m], d[m])
        xy[m, 0], xy[m, 1], heading[m] = x, y, h
    return xy, heading


@dataclass
class AgentParts:
    """The solid parts of one kind of all agents, in agent-local coordinates (Q parts).

    kind 'box' or 'ellipsoid'; agent (Q,) index of the owning agent; offset (Q, 2) part centre
    along the agent's heading and to its left; z (Q,) part centre height; size (Q, 3) box extents
    or ellipsoid semi-axes; label (Q,) raw lidarseg index, instance (Q,) = agent + 1, reflectance (Q,).
    """
    kind: str
    agent: np.ndarray
    offset: np.ndarray
    z: np.ndarray
    size: np.ndarray
    label: np.ndarray
    instance: np.ndarray
    reflectance: np.ndarray


def agent_parts(agents: Agents):
    """The solid parts of every agent -> (box parts, ellipsoid parts) AgentParts."""
    rows = {'box': [], 'ellipsoid': []}
    for k, category in enumerate(agents.category):
        l, w, h = agents.size[k]
        if category in PARKED_CYCLE_HEIGHT:
            parts = [_CYCLE_FRAME, _RIDER] if agents.with_rider[k] else [_PARKED_CYCLE]
        else:
            parts = PARTS[category]
        reflectance = next(v for key, v in REFLECTANCE.items() if category.startswith(key))
        for kind, fx, fy, z0, z1, fl, fw in parts:
            size = (max(fl * l - 2 * _SHRINK, 0.05), max(fw * w - 2 * _SHRINK, 0.05),
                    max((z1 - z0) * h - _SHRINK, 0.03))
            if kind == 'ellipsoid':
                size = (size[0] / 2, size[1] / 2, size[2] / 2)
            rows[kind].append((k, fx * l, fy * w, (z0 + z1) / 2 * h, *size, RAW[category], k + 1, reflectance))
    out = []
    for kind in ('box', 'ellipsoid'):
        a = np.array(rows[kind], dtype=float).reshape(-1, 10)
        out.append(AgentParts(kind, a[:, 0].astype(np.int64), a[:, 1:3], a[:, 3], a[:, 4:7],
                              a[:, 7].astype(np.int64), a[:, 8].astype(np.int64), a[:, 9]))
    return tuple(out)


def agent_solids(parts: AgentParts, xy: np.ndarray, yaw: np.ndarray) -> Primitives:
    """World solids of the parts for agent poses xy (K, 2), yaw (K,)."""
    part_yaw = yaw[parts.agent]
    c, s = np.cos(part_yaw), np.sin(part_yaw)
    px, py = parts.offset[:, 0], parts.offset[:, 1]
    centre = np.stack([xy[parts.agent, 0] + c * px - s * py, xy[parts.agent, 1] + s * px + c * py, parts.z], 1)
    return Primitives(parts.kind, centre, parts.size, part_yaw, parts.label, parts.instance, parts.reflectance)


class _Spawner:
    """Collects agent rows."""

    def __init__(self, rng):
        self.rng = rng
        self.rows = []

    def add(self, category, s0, d0, speed=0.0, frame=0, weave=0.0, yaw_offset=0.0, with_rider=False):
        base = SIZES[category]
        size = np.array(base) * self.rng.uniform(0.92, 1.08, size=3)
        if category in PARKED_CYCLE_HEIGHT and not with_rider:
            size[2] = PARKED_CYCLE_HEIGHT[category] * self.rng.uniform(0.92, 1.08)
        omega = self.rng.uniform(0.3, 0.8)
        self.rows.append((category, frame, s0, d0, speed, weave, omega, self.rng.uniform(0, 2 * np.pi),
                          yaw_offset, size, with_rider))
        return size

    def build(self) -> Agents:
        cols = list(zip(*self.rows))
        return Agents(list(cols[0]), np.array(cols[1], np.int64), *[np.array(c, float) for c in cols[2:9]],
                      np.array(cols[9], float).reshape(-1, 3), np.array(cols[10], bool))


_TRAFFIC_MIX = (('vehicle.car', 0.72), ('vehicle.truck', 0.1), ('vehicle.bus.rigid', 0.06),
                ('vehicle.bus.bendy', 0.02), ('vehicle.motorcycle', 0.05), ('truck+trailer', 0.03),
                ('vehicle.construction', 0.02))


def spawn_agents(rng: np.random.Generator, layout: StreetLayout, ego_speed: float, duration: float,
                 construction_side: int, construction_s: float) -> Agents:
    """Populate the street around the ego path s in [0, ego_speed * duration].

    Every scene gets at least one agent of each of the 10 detection classes close to the ego path.
    """
    sp = _Spawner(rng)
    path = ego_speed * duration
    _spawn_traffic(sp, rng, layout, ego_speed, duration, path)
    _spawn_sidewalks(sp, rng, layout, path)
    _spawn_lots(sp, rng, layout, path)
    _spawn_cross_street(sp, rng)
    _spawn_construction(sp, rng, construction_side, construction_s)
    return sp.build()


def _spawn_vehicle(sp, category, s, lane, speed):
    """Add one lane vehicle (or a truck towing a trailer); returns the occupied length."""
    if category == 'truck+trailer':
        truck = sp.add('vehicle.truck', s, lane, speed)
        trailer_l = SIZES['vehicle.trailer'][0]
        back = -np.sign(speed) if speed != 0 else -1.0
        sp.add('vehicle.trailer', s + back * (truck[0] / 2 + 0.8 + trailer_l / 2), lane, speed)
        return truck[0] + trailer_l + 1.0
    return sp.add(category, s, lane, speed)[0]


_GUARANTEED = {LANES_BACKWARD[0]: ('truck+trailer', 'vehicle.car'),
               LANES_BACKWARD[1]: ('vehicle.bus.rigid', 'vehicle.truck'),
               LANES_FORWARD[1]: ('vehicle.motorcycle', 'vehicle.car')}


def _spawn_traffic(sp, rng, layout, ego_speed, duration, path):
    names, probs = zip(*_TRAFFIC_MIX)
    for lane in LANES_FORWARD + LANES_BACKWARD:
        forward = lane < 0
        if lane == LANES_FORWARD[0]:
            speed = ego_speed
        elif forward:
            speed = max(3.0, ego_speed + rng.uniform(-2.0, 2.0))
        else:
            speed = -rng.uniform(6.0, 12.0)
        lo, hi = (-70.0, path + 70.0) if forward else (-30.0, path + abs(speed) * duration + 60.0)
        queue = list(_GUARANTEED.get(lane, ()))   # guaranteed classes meet the ego early in the scene
        s = rng.uniform(8.0, 20.0) if lane in LANES_BACKWARD else rng.uniform(-12.0, 8.0) if queue else \
            lo + rng.uniform(0, 15)
        while s < hi:
            category = queue.pop(0) if queue else rng.choice(names, p=probs)
            if lane == LANES_FORWARD[0] and -18.0 < s < 18.0:   # keep clear around the ego
                s = 18.0
                continue
            length = _spawn_vehicle(sp, category, s, lane, speed)
            s += length + rng.uniform(6.0, 30.0)
    for side in (-1, 1):   # cyclists in the bike lanes; the first one is overtaken by the ego
        s = rng.uniform(5.0, 15.0) if side < 0 else rng.uniform(-10, path + 40)
        while s < path + 60:
            speed = -side * rng.uniform(3.0, 6.0)
            sp.add('vehicle.bicycle', s, side * BIKE_LANE, speed, with_rider=True, weave=0.1)
            s += rng.uniform(25.0, 70.0)


def _spawn_sidewalks(sp, rng, layout, path):
    walkers = ('human.pedestrian.adult',) * 12 + ('human.pedestrian.child', 'human.pedestrian.police_officer')
    for side in (-1, 1):
        count = int(6 + path / 8)
        for s in rng.uniform(-30, path + 50, size=count):
            if layout.near_cross_street(s, 1.0):
                continue
            category = rng.choice(walkers)
            if rng.random() < 0.6:
                sp.add(category, s, side * rng.uniform(9.7, 10.5), rng.choice([-1, 1]) * rng.uniform(0.9, 1.6),
                       weave=rng.uniform(0.05, 0.2))
            else:
                sp.add(category, s, side * rng.uniform(9.6, 10.6), yaw_offset=rng.uniform(-np.pi, np.pi))
        for i, s in enumerate(rng.uniform(-10, path + 30, size=rng.integers(2, 5))):
            if layout.near_cross_street(s, 1.0):
                continue
            if i == 0 and side < 0:
                s = rng.uniform(0, path + 10) if not layout.near_cross_street(path / 2, 2.0) else s
            category = 'vehicle.motorcycle' if i == 1 else 'vehicle.bicycle'
            sp.add(category, s, side * (SIDEWALK_OUTER - 0.45), yaw_offset=rng.choice([0.0, np.pi]))
        for s in rng.uniform(-20, path + 40, size=rng.integers(2, 5)):
            if not layout.near_cross_street(s, 1.0):
                sp.add('movable_object.pushable_pullable', s + 1.5, side * (SIDEWALK_OUTER - 0.4),
                       yaw_offset=rng.uniform(-0.3, 0.3))


def _spawn_lots(sp, rng, layout, path):
    for lot in layout.lots:
        if lot.s1 < -60 or lot.s0 > path + 80:
            continue
        for d in (lot.d0 + 3.0, lot.d1 - 3.0):
            for s in np.arange(lot.s0 + 1.6, lot.s1 - 1.4, 2.9):
                u = rng.random()
                if u < 0.6:
                    sp.add('vehicle.car', s, lot.side * d, yaw_offset=np.pi / 2 + rng.uniform(-0.08, 0.08))
        if rng.random() < 0.5 and lot.s1 - lot.s0 > 14:
            category = rng.choice(['vehicle.trailer', 'vehicle.truck', 'vehicle.bus.rigid'])
            sp.add(category, (lot.s0 + lot.s1) / 2, lot.side * (lot.d0 + lot.d1) / 2,
                   yaw_offset=rng.choice([0.0, np.pi]))


def _spawn_cross_street(sp, rng):
    for arm in (-1, 1):   # arm: +u or -u side of the main road
        away_lane, in_lane = (-1.75, 1.75) if arm > 0 else (1.75, -1.75)
        u = arm * rng.uniform(12.0, 20.0)
        for _ in range(rng.integers(1, 3)):
            length = sp.add('vehicle.car', u, away_lane, arm * rng.uniform(5.0, 9.0), frame=1)[0]
            u += arm * (length + rng.uniform(8.0, 20.0))
        sp.add(rng.choice(['vehicle.car', 'vehicle.truck']), arm * 14.0, in_lane, frame=1,
               yaw_offset=0.0 if arm < 0 else np.pi)


def _spawn_construction(sp, rng, side, s_c):
    """A road-side construction zone: machine, barrier row, cones and workers."""
    sp.add('vehicle.construction', s_c + rng.uniform(-2, 2), side * rng.uniform(17.0, 19.0),
           yaw_offset=rng.uniform(-np.pi, np.pi))
    count = int(rng.integers(3, 6))
    for i in range(count):
        sp.add('movable_object.barrier', s_c - 6.0 + 2.6 * i, side * (SIDEWALK_OUTER + 0.7),
               yaw_offset=np.pi / 2)
    for i in range(int(rng.integers(4, 7))):
        sp.add('movable_object.trafficcone', s_c - 7.0 + 2.2 * i, side * (SIDEWALK_OUTER + 0.2))
    for _ in range(int(rng.integers(1, 3))):
        sp.add('human.pedestrian.construction_worker', s_c + rng.uniform(-4, 4), side * rng.uniform(14.0, 15.5),
               yaw_offset=rng.uniform(-np.pi, np.pi))
