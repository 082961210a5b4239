"""Exact ray casting of one lidar revolution against yaw-oriented boxes and ellipsoids and the
ground plane.

A solid is tested only against the rays that can reach it: the rays inside its azimuth span (seen
from the ray origin) on the beams whose elevations meet its height range (``RayGrid.pairs``). The
bounds hold for the whole solid, so culling never loses a hit; a sweep costs tens of thousands of
ray-solid tests instead of rays x solids.
"""
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from polarstream.data.synthetic.raygrid import RayGrid

_INSIDE = 0.05   # m: a ray origin this close to a solid's footprint sees it all around
_MARGIN = 1e-6   # rad added to every azimuth and elevation bound against rounding
_FIELDS = ('center', 'size', 'yaw', 'label', 'instance', 'reflectance')


@dataclass
class Primitives:
    """A set of solids of one kind (P solids).

    kind: 'box' (size = full extents along the yaw-rotated local x, y, z) or 'ellipsoid'
      (size = semi-axes along the yaw-rotated local x, y, z).
    center (P, 3), size (P, 3), yaw (P,), label (P,) raw lidarseg index, instance (P,) panoptic
    instance id (0 for stuff), reflectance (P,) in [0, 1].
    """
    kind: str
    center: np.ndarray
    size: np.ndarray
    yaw: np.ndarray
    label: np.ndarray
    instance: np.ndarray
    reflectance: np.ndarray

    def __len__(self):
        return len(self.center)

    def take(self, index) -> 'Primitives':
        """The solids at ``index`` (integer array or boolean mask)."""
        return Primitives(self.kind, *[getattr(self, f)[index] for f in _FIELDS])

    def in_frame(self, origin_xy, heading: float) -> 'Primitives':
        """The same solids in the frame with its origin at origin_xy (2,) and its x axis at
        angle heading about z (heights unchanged)."""
        c, s = np.cos(heading), np.sin(heading)
        dx, dy = self.center[:, 0] - origin_xy[0], self.center[:, 1] - origin_xy[1]
        center = np.stack([c * dx + s * dy, c * dy - s * dx, self.center[:, 2]], 1)
        return Primitives(self.kind, center, self.size, self.yaw - heading, self.label, self.instance,
                          self.reflectance)

    @staticmethod
    def concatenate(kind: str, parts):
        """Join several Primitives of the same kind."""
        parts = [p for p in parts if len(p)]
        if not parts:
            return Primitives(kind, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0),
                              np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
        return Primitives(kind, *[np.concatenate([getattr(p, f) for p in parts]) for f in _FIELDS])


@dataclass
class Hits:
    """Nearest hit per ray (R rays): distance t (inf = none), |cosine| of the incidence angle
    (float32) and the hit solid's label (uint8), instance (int32) and reflectance (float32), all
    0 where t is inf."""
    t: np.ndarray
    cos_incidence: np.ndarray
    label: np.ndarray
    instance: np.ndarray
    reflectance: np.ndarray


def cast(origin: np.ndarray, grid: RayGrid, solids: Sequence[Primitives], max_range: float) -> Hits:
    """Nearest solid hit for every ray of the grid.

    Origin, rays and solids share one frame with z up and the ground at z = 0.
    :param origin: (3,) ray origin.
    :param grid: the revolution's rays.
    :param solids: Primitives of kind 'box' or 'ellipsoid'.
    :param max_range: hits farther than this are ignored (m).
    """
    best = np.full(grid.size, np.inf)
    found = []
    for prims in solids:
        view = (_BoxView if prims.kind == 'box' else _EllipsoidView)(origin, prims, max_range)
        if not len(view.index):
            continue
        ray, solid = grid.pairs(*view.rows())
        t, cos_incidence = view.intersect(grid, ray, solid)
        hit = np.flatnonzero(t <= max_range)
        ray, solid, t, cos_incidence = ray[hit], solid[hit], t[hit].astype(np.float64), cos_incidence[hit]
        np.minimum.at(best, ray, t)
        found.append((prims, view, ray, solid, t, cos_incidence))
    hits = Hits(best, np.zeros(grid.size, np.float32), np.zeros(grid.size, np.uint8),
                np.zeros(grid.size, np.int32), np.zeros(grid.size, np.float32))
    for prims, view, ray, solid, t, cos_incidence in found:
        win = np.flatnonzero(t == best[ray])
        ray, solid = ray[win], solid[win]
        hits.cos_incidence[ray] = cos_incidence[win]
        source = view.index[solid]
        hits.label[ray] = prims.label[source]
        hits.instance[ray] = prims.instance[source]
        hits.reflectance[ray] = prims.reflectance[source]
    return hits


def ground_distance(origin: np.ndarray, dz: np.ndarray, max_range: float) -> np.ndarray:
    """Distance (R,) along each ray to the ground plane z = 0 (inf if not hit within max_range).

    :param dz: (R,) z components of the unit ray directions.
    """
    with np.errstate(divide='ignore', invalid='ignore'):
        t = -origin[2] / dz
    return np.where((dz < 0) & (t <= max_range), t, np.inf)


class _View:
    """The reachable solids of one kind seen from a ray origin (subclasses fill the bounds).

    index (S,): positions of the reachable solids in the Primitives; azimuth (S,) of the centre,
    az_lo / az_hi (S,) span around it (rad), inside (S,) True where the origin is (almost) in the
    footprint, el_lo / el_hi (S,) elevation bounds (rad).
    """
    index: np.ndarray
    azimuth: np.ndarray
    az_lo: np.ndarray
    az_hi: np.ndarray
    inside: np.ndarray
    el_lo: np.ndarray
    el_hi: np.ndarray

    def _set_elevation(self, bottom, top, rho_min, rho_max):
        """Elevation bounds of a solid between heights bottom..top (relative to the origin) whose
        footprint lies at horizontal distances rho_min..rho_max."""
        self.el_lo = np.arctan2(bottom, np.where(bottom <= 0, rho_min, rho_max)) - _MARGIN
        self.el_hi = np.arctan2(top, np.where(top >= 0, rho_min, rho_max)) + _MARGIN

    def rows(self):
        """Azimuth intervals within [-pi, pi] (split at the seam) for RayGrid.pairs."""
        lo = self.azimuth + self.az_lo - _MARGIN
        hi = self.azimuth + self.az_hi + _MARGIN
        lo, hi = np.where(self.inside, -np.pi, lo), np.where(self.inside, np.pi, hi)
        solid = np.arange(len(lo), dtype=np.int32)
        low, high = lo < -np.pi, hi > np.pi
        owner = np.concatenate([solid, solid[low], solid[high]])
        az_lo = np.concatenate([np.maximum(lo, -np.pi), lo[low] + 2 * np.pi, np.full(high.sum(), -np.pi)])
        az_hi = np.concatenate([np.minimum(hi, np.pi), np.full(low.sum(), np.pi), hi[high] - 2 * np.pi])
        return owner, az_lo, az_hi, self.el_lo[owner], self.el_hi[owner]


class _BoxView(_View):
    """Boxes as slabs in their local frames: table (8, S) float32 rows cos yaw, sin yaw and, per
    local axis, the lower and upper face offsets from the ray origin (float32 keeps the many
    ray/box tests fast; offsets are relative to the origin, so they stay accurate to micrometres)."""

    def __init__(self, origin, prims: Primitives, max_range):
        offset = prims.center - origin
        cos, sin = np.cos(prims.yaw), np.sin(prims.yaw)
        half = prims.size / 2
        ox = -(cos * offset[:, 0] + sin * offset[:, 1])     # ray origin in box-local coordinates
        oy = sin * offset[:, 0] - cos * offset[:, 1]
        gap_x, gap_y = np.abs(ox) - half[:, 0], np.abs(oy) - half[:, 1]
        rho_min = np.hypot(np.maximum(gap_x, 0.0), np.maximum(gap_y, 0.0))
        self.index = np.flatnonzero(rho_min <= max_range)
        i = self.index
        cos, sin, ox, oy, half, offset, rho_min = cos[i], sin[i], ox[i], oy[i], half[i], offset[i], rho_min[i]
        hx, hy, hz, oz = half[:, 0], half[:, 1], half[:, 2], -offset[:, 2]
        self.table = np.stack([cos, sin, -hx - ox, hx - ox, -hy - oy, hy - oy, -hz - oz, hz - oz]).astype(np.float32)
        self.azimuth = np.arctan2(offset[:, 1], offset[:, 0])
        u = np.stack([hx, hx, -hx, -hx], 1) - ox[:, None]   # footprint corners relative to the origin
        v = np.stack([hy, -hy, hy, -hy], 1) - oy[:, None]
        corner = np.arctan2(sin[:, None] * u + cos[:, None] * v, cos[:, None] * u - sin[:, None] * v)
        relative = (corner - self.azimuth[:, None] + np.pi) % (2 * np.pi) - np.pi
        self.az_lo, self.az_hi = relative.min(axis=1), relative.max(axis=1)
        self.inside = rho_min <= _INSIDE
        self._set_elevation(offset[:, 2] - hz, offset[:, 2] + hz, rho_min,
                            np.hypot(np.abs(ox) + hx, np.abs(oy) + hy))

    def intersect(self, grid, ray, solid):
        """Entry distance (N,) float32 (inf = miss) of each ray/box pair and |cos| (N,) between the
        ray and the normal of the face it enters."""
        cos, sin, lx, hx, ly, hy, lz, hz = (np.take(row, solid) for row in self.table)
        dx, dy, dz = (np.take(row, ray) for row in grid.d32)
        local = (cos * dx + sin * dy, cos * dy - sin * dx, dz)
        near, far = [], []
        with np.errstate(divide='ignore', invalid='ignore'):
            for lo, hi, d in zip((lx, ly, lz), (hx, hy, hz), local):
                inv = 1.0 / d
                a, b = lo * inv, hi * inv
                near.append(np.fmin(a, b))
                far.append(np.fmax(a, b))
        t = np.maximum(np.maximum(near[0], near[1]), near[2])
        t[(t > np.minimum(np.minimum(far[0], far[1]), far[2])) | (t <= 0)] = np.inf
        face_x, face_y = (near[0] >= near[1]) & (near[0] >= near[2]), near[1] >= near[2]
        return t, np.abs(np.where(face_x, local[0], np.where(face_y, local[1], local[2])))


class _EllipsoidView(_View):
    """Ellipsoids as unit spheres in their scaled local frames: table (9, S) rows cos yaw, sin yaw,
    the ray origin (x, y, z) in local coordinates in units of the semi-axes, the inverse semi-axes
    (x, y, z) and |scaled origin|^2 - 1."""

    def __init__(self, origin, prims: Primitives, max_range):
        offset = prims.center - origin
        radius = prims.size[:, :2].max(axis=1)   # the footprint lies in this circle
        distance = np.hypot(offset[:, 0], offset[:, 1])
        rho_min = np.maximum(distance - radius, 0.0)
        self.index = np.flatnonzero(rho_min <= max_range)
        i = self.index
        offset, radius, distance, rho_min = offset[i], radius[i], distance[i], rho_min[i]
        cos, sin = np.cos(prims.yaw[i]), np.sin(prims.yaw[i])
        inverse = 1.0 / prims.size[i]
        scaled = np.stack([-(cos * offset[:, 0] + sin * offset[:, 1]), sin * offset[:, 0] - cos * offset[:, 1],
                           -offset[:, 2]], 1) * inverse
        self.table = np.concatenate([[cos, sin], scaled.T, inverse.T, [(scaled * scaled).sum(1) - 1.0]])
        self.azimuth = np.arctan2(offset[:, 1], offset[:, 0])
        half = np.arcsin(np.clip(radius / np.maximum(distance, 1e-9), 0.0, 1.0))
        self.az_lo, self.az_hi = -half, half
        self.inside = distance <= radius + _INSIDE
        self._set_elevation(offset[:, 2] - prims.size[i, 2], offset[:, 2] + prims.size[i, 2], rho_min,
                            distance + radius)

    def intersect(self, grid, ray, solid):
        """Entry distance (N,) (inf = miss) of each ray/ellipsoid pair and |cos| (N,) between the
        ray and the surface normal where it enters."""
        cos, sin, ox, oy, oz, ix, iy, iz, c = (np.take(row, solid) for row in self.table)
        wx, wy, wz = (np.take(row, ray) for row in grid.d)
        wx, wy = cos * wx + sin * wy, cos * wy - sin * wx   # local direction
        dx, dy, dz = wx * ix, wy * iy, wz * iz
        a = dx * dx + dy * dy + dz * dz
        b = ox * dx + oy * dy + oz * dz
        disc = b * b - a * c
        with np.errstate(invalid='ignore'):
            t = (-b - np.sqrt(disc)) / a
        t = np.where((disc >= 0) & (t > 0), t, np.inf)
        step = np.where(np.isfinite(t), t, 0.0)
        nx, ny, nz = (ox + step * dx) * ix, (oy + step * dy) * iy, (oz + step * dz) * iz   # gradient
        norm = np.maximum(np.sqrt(nx * nx + ny * ny + nz * nz), 1e-12)
        return t, (np.abs(nx * wx + ny * wy + nz * wz) / norm).astype(np.float32)
