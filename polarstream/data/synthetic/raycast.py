"""Vectorised ray casting against yaw-oriented boxes, axis-aligned ellipsoids and the ground plane.

Rays are only tested against the primitives whose azimuth span (seen from the ray origin) contains
the ray's azimuth, which keeps a sweep at a few hundred thousand ray-primitive tests.
"""
from dataclasses import dataclass

import numpy as np

_AZIMUTH_MARGIN = 0.01  # rad added to every primitive's azimuth span


@dataclass
class Primitives:
    """A set of solids of one kind (P solids).

    kind: 'box' (size = full extents along the yaw-rotated local x, y, z) or 'ellipsoid'
      (size = semi-axes along the world x, y, z; yaw unused).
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

    @staticmethod
    def concatenate(kind: str, parts):
        """Join several Primitives of the same kind."""
        parts = [p for p in parts if len(p)]
        if not parts:
            return Primitives(kind, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0),
                              np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
        return Primitives(kind, *[np.concatenate([getattr(p, f) for p in parts])
                                  for f in ('center', 'size', 'yaw', 'label', 'instance', 'reflectance')])


@dataclass
class Hits:
    """Nearest hit per ray (R rays): distance t (inf = none), normal (R, 3) and the hit solid's
    label, instance and reflectance (undefined where t is inf)."""
    t: np.ndarray
    normal: np.ndarray
    label: np.ndarray
    instance: np.ndarray
    reflectance: np.ndarray


def _azimuth_span(origin, prims: Primitives, max_range: float):
    """Centre azimuth, half width (rad; >= pi means all around) and reachability of each solid."""
    offset = prims.center[:, :2] - origin[:2]
    distance = np.hypot(offset[:, 0], offset[:, 1])
    centre = np.arctan2(offset[:, 1], offset[:, 0])
    if prims.kind == 'box':
        half = prims.size[:, :2] / 2
        radius = np.hypot(half[:, 0], half[:, 1])
        cos, sin = np.cos(prims.yaw), np.sin(prims.yaw)
        corner_sign = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=float)
        local = corner_sign[None] * half[:, None]                      # (P, 4, 2)
        corners = np.stack([cos[:, None] * local[..., 0] - sin[:, None] * local[..., 1],
                            sin[:, None] * local[..., 0] + cos[:, None] * local[..., 1]], -1)
        corners = corners + offset[:, None]
        angles = np.arctan2(corners[..., 1], corners[..., 0]) - centre[:, None]
        angles = (angles + np.pi) % (2 * np.pi) - np.pi
        width = np.abs(angles).max(axis=1)
        # Origin inside the footprint (or nearly): the solid surrounds the ray origin.
        local_origin_x = cos * -offset[:, 0] + sin * -offset[:, 1]
        local_origin_y = -sin * -offset[:, 0] + cos * -offset[:, 1]
        inside = (np.abs(local_origin_x) <= half[:, 0] + 0.05) & (np.abs(local_origin_y) <= half[:, 1] + 0.05)
    else:
        radius = prims.size[:, :2].max(axis=1)
        inside = distance <= radius + 0.05
        width = np.arcsin(np.clip(radius / np.maximum(distance, 1e-9), 0.0, 1.0))
    width = np.where(inside, np.pi, width + _AZIMUTH_MARGIN)
    reachable = distance - radius <= max_range
    return centre, width, reachable


def _candidate_pairs(origin, ray_azimuth_sorted, prims: Primitives, max_range: float):
    """(ray position in the azimuth-sorted order, primitive index) pairs to test."""
    centre, width, reachable = _azimuth_span(origin, prims, max_range)
    starts, stops, owners = [], [], []
    for lo, hi, idx in _wrapped_intervals(centre, width, np.flatnonzero(reachable)):
        starts.append(np.searchsorted(ray_azimuth_sorted, lo, 'left'))
        stops.append(np.searchsorted(ray_azimuth_sorted, hi, 'right'))
        owners.append(idx)
    start, stop, owner = (np.concatenate(a) for a in (starts, stops, owners))
    counts = np.maximum(stop - start, 0)
    total = int(counts.sum())
    first = np.repeat(np.cumsum(counts) - counts, counts)
    ray_pos = np.repeat(start, counts) + (np.arange(total) - first)
    return ray_pos, np.repeat(owner, counts)


def _wrapped_intervals(centre, width, indices):
    """Split azimuth intervals [centre - width, centre + width] at the +-pi seam."""
    c, w = centre[indices], width[indices]
    full = w >= np.pi
    lo, hi = c - w, c + w
    part = ~full
    yield np.full(full.sum(), -np.inf), np.full(full.sum(), np.inf), indices[full]
    yield np.maximum(lo[part], -np.pi), np.minimum(hi[part], np.pi), indices[part]
    low_wrap = part & (lo < -np.pi)
    yield lo[low_wrap] + 2 * np.pi, np.full(low_wrap.sum(), np.pi), indices[low_wrap]
    high_wrap = part & (hi > np.pi)
    yield np.full(high_wrap.sum(), -np.pi), hi[high_wrap] - 2 * np.pi, indices[high_wrap]


def _intersect_boxes(origin, directions, prims: Primitives, index):
    """Entry distance (P,) (inf = miss) and outward normals (P, 3) for ray/box pairs."""
    cos, sin = np.cos(prims.yaw[index]), np.sin(prims.yaw[index])
    rel = origin[None] - prims.center[index]
    o = np.stack([cos * rel[:, 0] + sin * rel[:, 1], -sin * rel[:, 0] + cos * rel[:, 1], rel[:, 2]], 1)
    d = np.stack([cos * directions[:, 0] + sin * directions[:, 1],
                  -sin * directions[:, 0] + cos * directions[:, 1], directions[:, 2]], 1)
    half = prims.size[index] / 2
    with np.errstate(divide='ignore', invalid='ignore'):
        inv = 1.0 / d
        t1, t2 = (-half - o) * inv, (half - o) * inv
    near, far = np.fmin(t1, t2), np.fmax(t1, t2)
    axis = np.argmax(near, axis=1)
    t_near, t_far = near.max(axis=1), far.min(axis=1)
    t = np.where((t_near <= t_far) & (t_near > 0), t_near, np.inf)
    local_normal = np.zeros_like(o)
    rows = np.arange(len(o))
    local_normal[rows, axis] = -np.sign(d[rows, axis])
    normal = np.stack([cos * local_normal[:, 0] - sin * local_normal[:, 1],
                       sin * local_normal[:, 0] + cos * local_normal[:, 1], local_normal[:, 2]], 1)
    return t, normal


def _intersect_ellipsoids(origin, directions, prims: Primitives, index):
    """Entry distance (P,) (inf = miss) and outward normals (P, 3) for ray/ellipsoid pairs."""
    radii = prims.size[index]
    o = (origin[None] - prims.center[index]) / radii
    d = directions / radii
    a = (d * d).sum(1)
    b = (o * d).sum(1)
    c = (o * o).sum(1) - 1.0
    disc = b * b - a * c
    with np.errstate(invalid='ignore'):
        t = (-b - np.sqrt(disc)) / a
    t = np.where((disc >= 0) & (t > 0), t, np.inf)
    point = o + np.where(np.isfinite(t), t, 0.0)[:, None] * d
    normal = point / radii
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    return t, normal


def cast(origin: np.ndarray, directions: np.ndarray, solids, max_range: float) -> Hits:
    """Nearest solid hit for every ray.

    :param origin: (3,) ray origin (world frame).
    :param directions: (R, 3) unit directions (world frame).
    :param solids: iterable of Primitives.
    :param max_range: hits farther than this are ignored (m).
    """
    n = len(directions)
    azimuth = np.arctan2(directions[:, 1], directions[:, 0])
    order = np.argsort(azimuth, kind='stable')
    azimuth_sorted = azimuth[order]
    best_t = np.full(n, np.inf)
    hits = Hits(best_t, np.zeros((n, 3)), np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n))
    for prims in solids:
        if not len(prims):
            continue
        ray_pos, index = _candidate_pairs(origin, azimuth_sorted, prims, max_range)
        if not len(index):
            continue
        ray = order[ray_pos]
        intersect = _intersect_boxes if prims.kind == 'box' else _intersect_ellipsoids
        t, normal = intersect(origin, directions[ray], prims, index)
        t = np.where(t <= max_range, t, np.inf)
        keep = np.isfinite(t)
        ray, index, t, normal = ray[keep], index[keep], t[keep], normal[keep]
        np.minimum.at(best_t, ray, t)
        win = t == best_t[ray]
        ray, index = ray[win], index[win]
        hits.normal[ray] = normal[win]
        hits.label[ray] = prims.label[index]
        hits.instance[ray] = prims.instance[index]
        hits.reflectance[ray] = prims.reflectance[index]
    return hits


def ground_distance(origin: np.ndarray, directions: np.ndarray, max_range: float) -> np.ndarray:
    """Distance (R,) along each ray to the ground plane z = 0 (inf if not hit within max_range)."""
    with np.errstate(divide='ignore', invalid='ignore'):
        t = -origin[2] / directions[:, 2]
    return np.where((directions[:, 2] < 0) & (t <= max_range), t, np.inf)
