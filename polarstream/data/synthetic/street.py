"""Procedural street layout: a gently curved main road with a cross street, sidewalks, terrain,
parking lots (other flat ground), buildings, trees, hedges, poles, signs and static clutter."""
from dataclasses import dataclass, field
from typing import List, Tuple

import numpy as np

from polarstream.data.classes import official_category_indices
from polarstream.data.synthetic.raycast import Primitives

RAW = official_category_indices()

ROAD_HALF_WIDTH = 8.8         # main road: 2 lanes each way (centres 1.75, 5.25) + bike lane (7.9)
SIDEWALK_OUTER = 11.8         # main road sidewalk from 8.8 to 11.8 m off the centre line
CROSS_ROAD_HALF_WIDTH = 6.5
CROSS_SIDEWALK_OUTER = 9.5
LANES_FORWARD = (-1.75, -5.25)   # lanes driving towards +s (right-hand traffic)
LANES_BACKWARD = (1.75, 5.25)    # lanes driving towards -s
BIKE_LANE = 7.9


@dataclass(frozen=True)
class RoadFrame:
    """Curvilinear road coordinates (s along the centre line, d to its left) over the world plane.

    origin (x, y) and heading are the centre line's start pose; curvature k (1/m, + = left turn).
    """
    origin: Tuple[float, float]
    heading: float
    curvature: float

    def to_world(self, s, d):
        """(s, d) arrays -> world (x, y, heading of the centre line at s)."""
        s, d = np.asarray(s, float), np.asarray(d, float)
        k = self.curvature
        if k == 0:
            lx, ly, lh = s, d, np.zeros_like(s)
        else:
            r = 1.0 / k
            lx, ly, lh = (r - d) * np.sin(k * s), r - (r - d) * np.cos(k * s), k * s
        c, si = np.cos(self.heading), np.sin(self.heading)
        return (self.origin[0] + c * lx - si * ly, self.origin[1] + si * lx + c * ly, lh + self.heading)

    def _local(self, x, y):
        """World (x, y) arrays -> coordinates in the frame of the centre line's start pose."""
        c, si = np.cos(self.heading), np.sin(self.heading)
        dx, dy = np.asarray(x, float) - self.origin[0], np.asarray(y, float) - self.origin[1]
        return c * dx + si * dy, -si * dx + c * dy

    def lateral(self, x, y):
        """World (x, y) arrays -> d alone (as to_road, without the cost of s)."""
        lx, ly = self._local(x, y)
        k = self.curvature
        if k == 0:
            return ly
        r = 1.0 / k
        return r - np.sign(r) * np.hypot(lx, ly - r)

    def to_road(self, x, y):
        """World (x, y) arrays -> (s, d)."""
        lx, ly = self._local(x, y)
        k = self.curvature
        if k == 0:
            return lx, ly
        r = 1.0 / k
        sign = np.sign(r)
        vx, vy = lx, ly - r
        rho = np.hypot(vx, vy)
        ux, uy = sign * vx / rho, sign * vy / rho
        return np.arctan2(ux, -uy) / k, r - sign * rho


@dataclass
class Lot:
    """A parking lot (flat.other) on one side of the main road: s in [s0, s1], |d| in [d0, d1]."""
    side: int
    s0: float
    s1: float
    d0: float
    d1: float


@dataclass
class StreetLayout:
    """The static world: road frames, lots and the static solids (boxes and ellipsoids)."""
    main: RoadFrame
    cross: RoadFrame
    cross_s: float
    lots: List[Lot]
    boxes: Primitives = field(default=None)
    ellipsoids: Primitives = field(default=None)

    def ground_label(self, x, y):
        """Raw lidarseg label (N,) uint8 of the ground at world points x, y (N,)."""
        d, v = self.main.lateral(x, y), self.cross.lateral(x, y)
        ad, av = np.abs(d), np.abs(v)
        label = np.full(np.shape(x), RAW['flat.terrain'], dtype=np.uint8)
        near = np.flatnonzero((ad >= min((l.d0 for l in self.lots), default=np.inf))
                              & (ad <= max((l.d1 for l in self.lots), default=-np.inf)))
        if len(near):   # stations s only where a lot may be
            s, side, distance = self.main.to_road(x[near], y[near])[0], np.sign(d[near]), ad[near]
            for lot in (l for l in self.lots if l.s0 <= s.max() and l.s1 >= s.min()):
                inside = ((s >= lot.s0) & (s <= lot.s1) & (side == lot.side) & (distance >= lot.d0)
                          & (distance <= lot.d1))
                label[near[inside]] = RAW['flat.other']
        label[(ad < SIDEWALK_OUTER) | (av < CROSS_SIDEWALK_OUTER)] = RAW['flat.sidewalk']
        label[(ad < ROAD_HALF_WIDTH) | (av < CROSS_ROAD_HALF_WIDTH)] = RAW['flat.driveable_surface']
        return label

    def near_cross_street(self, s, margin):
        """True where main-road station s lies within the cross street (+ margin m)."""
        return np.abs(np.asarray(s) - self.cross_s) < CROSS_SIDEWALK_OUTER + margin


class _SolidList:
    """Accumulates solids in road coordinates and converts them to world Primitives."""

    def __init__(self, frame: RoadFrame):
        self.frame = frame
        self.rows = {'box': [], 'ellipsoid': []}

    def add(self, kind, s, d, z_center, size, label, reflectance, yaw_offset=0.0, instance=0):
        self.rows[kind].append((s, d, z_center, *size, yaw_offset, RAW[label], instance, reflectance))

    def build(self, kind) -> Primitives:
        rows = np.array(self.rows[kind], dtype=float).reshape(-1, 10)
        x, y, heading = self.frame.to_world(rows[:, 0], rows[:, 1])
        center = np.stack([x, y, rows[:, 2]], 1)
        return Primitives(kind, center, rows[:, 3:6], heading + rows[:, 6], rows[:, 7].astype(np.int64),
                          rows[:, 8].astype(np.int64), rows[:, 9])


def build_layout(rng: np.random.Generator, s_range: Tuple[float, float], cross_s: float) -> StreetLayout:
    """Random static street along main-road stations s_range, with a cross street at cross_s."""
    curvature = rng.choice([-1, 1]) * rng.uniform(1 / 450, 1 / 200)
    main = RoadFrame((0.0, 0.0), float(rng.uniform(-np.pi, np.pi)), float(curvature))
    cx, cy, ch = main.to_world(cross_s, 0.0)
    cross = RoadFrame((float(cx), float(cy)), float(ch) + np.pi / 2, 0.0)
    lots = _make_lots(rng, s_range, cross_s)
    layout = StreetLayout(main, cross, cross_s, lots)
    solids = _SolidList(main)
    _add_buildings(rng, layout, solids, s_range)
    _add_roadside(rng, layout, solids, s_range)
    layout.boxes = solids.build('box')
    layout.ellipsoids = solids.build('ellipsoid')
    return layout


def _make_lots(rng, s_range, cross_s) -> List[Lot]:
    """Parking lots; one always lies just behind the ego start (s in [-35, -5])."""
    first_side = int(rng.choice([-1, 1]))
    lots = [Lot(first_side, -35.0, -5.0, SIDEWALK_OUTER + 1.5, SIDEWALK_OUTER + rng.uniform(14, 20))]
    for side in (-1, 1):
        s = s_range[0] + rng.uniform(0, 30)
        while s < s_range[1] - 30:
            if side == first_side and s < 5.0 and s + 45 > -35.0:
                s = 5.0 + rng.uniform(2, 10)
                continue
            length = rng.uniform(25, 45)
            if abs(s + length / 2 - cross_s) > length / 2 + CROSS_SIDEWALK_OUTER + 4 and rng.random() < 0.45:
                lots.append(Lot(side, s, s + length, SIDEWALK_OUTER + 1.5, SIDEWALK_OUTER + rng.uniform(14, 20)))
            s += length + rng.uniform(10, 40)
    return lots


def _blocked(layout: StreetLayout, side, s0, s1, d_max):
    """True if [s0, s1] on this side overlaps the cross street or a lot nearer than d_max."""
    if np.any(layout.near_cross_street(np.array([s0, s1, (s0 + s1) / 2]), 3.0)):
        return True
    if s0 < layout.cross_s < s1:
        return True
    return any(l.side == side and s0 < l.s1 + 2 and s1 > l.s0 - 2 and l.d0 < d_max for l in layout.lots)


def _add_buildings(rng, layout, solids, s_range):
    for side in (-1, 1):
        s = s_range[0]
        while s < s_range[1]:
            length, depth = rng.uniform(8, 30), rng.uniform(8, 20)
            near = rng.uniform(15, 22)
            height = rng.choice([rng.uniform(4, 9), rng.uniform(9, 24)])
            if not _blocked(layout, side, s, s + length, near + depth + 40):
                solids.add('box', s + length / 2, side * (near + depth / 2), height / 2, (length, depth, height),
                           'static.manmade', rng.uniform(0.25, 0.5))
                if rng.random() < 0.35:   # hedge in front of the building
                    solids.add('box', s + length / 2, side * (near - 1.2), 0.6, (length * 0.8, 0.9, 1.2),
                               'static.vegetation', rng.uniform(0.3, 0.45))
            elif not layout.near_cross_street(s + length / 2, 3.0) and rng.random() < 0.6:
                # Fence along the back of a lot.
                lot_far = max((l.d1 for l in layout.lots if l.side == side and l.s0 < s + length and l.s1 > s),
                              default=near)
                solids.add('box', s + length / 2, side * (lot_far + 1.0), 0.8, (length, 0.15, 1.6),
                           'static.manmade', rng.uniform(0.4, 0.6))
            s += length + rng.uniform(1, 9)


def _add_roadside(rng, layout, solids, s_range):
    """Trees, bushes, street lights, signs and static clutter along both sidewalks."""
    for side in (-1, 1):
        for s in np.arange(s_range[0], s_range[1], 24.0) + rng.uniform(0, 24):
            if layout.near_cross_street(s, 0.5):
                continue
            d = side * (ROAD_HALF_WIDTH + 0.4)
            solids.add('box', s, d, 4.0, (0.25, 0.25, 8.0), 'static.manmade', 0.55)
            solids.add('box', s, d - side * 0.9, 7.9, (0.3, 1.8, 0.2), 'static.manmade', 0.55)
        s = s_range[0] + rng.uniform(0, 10)
        while s < s_range[1]:
            if not layout.near_cross_street(s, 1.0) and not _in_lot(layout, side, s):
                trunk = rng.uniform(2.0, 3.5)
                radius, half_height = rng.uniform(1.5, 2.8), rng.uniform(1.2, 2.2)
                d = side * (SIDEWALK_OUTER + 1.0)
                solids.add('box', s, d, trunk / 2, (0.35, 0.35, trunk), 'static.vegetation', 0.35)
                solids.add('ellipsoid', s, d, trunk + 0.7 * half_height, (radius, radius, half_height),
                           'static.vegetation', rng.uniform(0.3, 0.5))
            if rng.random() < 0.5 and not _in_lot(layout, side, s + 4):
                r = rng.uniform(0.5, 1.1)
                solids.add('ellipsoid', s + 4, side * (SIDEWALK_OUTER + rng.uniform(2.5, 5)), 0.3,
                           (r, r, rng.uniform(0.5, 0.9)), 'static.vegetation', 0.4)
            s += rng.uniform(7, 16)
        for s in rng.uniform(*s_range, size=int((s_range[1] - s_range[0]) / 25)):
            if layout.near_cross_street(s, 1.0):
                continue
            kind = rng.integers(3)
            if kind == 0:    # traffic sign
                d = side * (ROAD_HALF_WIDTH + 0.6)
                solids.add('box', s, d, 1.4, (0.08, 0.08, 2.8), 'static.manmade', 0.5)
                solids.add('box', s, d, 2.6, (0.05, 0.7, 0.7), 'static.manmade', 0.9, yaw_offset=0.0)
            elif kind == 1:  # bench
                solids.add('box', s, side * (SIDEWALK_OUTER - 0.5), 0.25, (1.8, 0.5, 0.5), 'static.other', 0.4)
            else:            # utility box
                solids.add('box', s, side * (SIDEWALK_OUTER - 0.4), 0.6, (0.6, 0.5, 1.2), 'static.other', 0.45)


def _in_lot(layout, side, s):
    return any(l.side == side and l.s0 - 1 < s < l.s1 + 1 for l in layout.lots)
