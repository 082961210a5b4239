"""The synthetic lidar's culled ray caster against a brute-force reference (every ray x every solid)."""
import numpy as np
import pytest

from polarstream.data.synthetic.raycast import Primitives, cast, ground_distance
from polarstream.data.synthetic.raygrid import RayGrid
from polarstream.data.synthetic.sensor import LidarSpec, ray_directions, sensor_to_ego
from polarstream.data.synthetic.street import RoadFrame

MAX_RANGE = 70.0


def _rotation_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _random_solids(rng, kind, count, origin):
    """Solids around origin, some far, some across the +-pi seam, one hanging over the origin."""
    if count == 0:
        return Primitives.concatenate(kind, [])
    offset = rng.uniform(-45, 45, (count, 2))
    offset[0] = (-12.0, 0.0)                  # centre exactly on the azimuth seam
    offset[1] = rng.uniform(-0.3, 0.3, 2)     # footprint around the origin, above the sensor
    extent = rng.uniform(0.1, 6.0, (count, 3)) if kind == 'box' else rng.uniform(0.1, 3.0, (count, 3))
    extent[1, :2] = 6.0
    height = extent[:, 2] / 2 if kind == 'box' else extent[:, 2]
    z = height + rng.uniform(0.0, 3.0, count)
    z[1] = origin[2] + height[1] + 0.2
    center = np.column_stack([origin[:2] + offset, z])
    first = 1 if kind == 'box' else 1001
    instance = np.arange(first, first + count)
    return Primitives(kind, center, extent, rng.uniform(-np.pi, np.pi, count), instance % 32, instance,
                      rng.uniform(0.1, 0.9, count))


def _brute_force(origin, directions, solids):
    """Nearest hit (t, instance, |cos incidence|) per ray over all rays x all solids (float64)."""
    n = len(directions)
    best, instance, cos = np.full(n, np.inf), np.zeros(n, np.int64), np.zeros(n)
    for prims in solids:
        for k in range(len(prims)):
            rotation = _rotation_z(prims.yaw[k])
            o = rotation.T @ (origin - prims.center[k])
            d = directions @ rotation                     # rows: local directions
            if prims.kind == 'box':
                half = prims.size[k] / 2
                with np.errstate(divide='ignore', invalid='ignore'):
                    t1, t2 = (-half - o) / d, (half - o) / d
                near, far = np.minimum(t1, t2), np.maximum(t1, t2)
                t_in, t_out = near.max(axis=1), far.min(axis=1)
                t = np.where((t_in <= t_out) & (t_in > 0), t_in, np.inf)
                c = np.abs(d[np.arange(n), near.argmax(axis=1)])
            else:
                radii = prims.size[k]
                a = ((d / radii) ** 2).sum(1)
                b = ((o / radii) * (d / radii)).sum(1)
                disc = b * b - a * (((o / radii) ** 2).sum() - 1.0)
                with np.errstate(invalid='ignore'):
                    t = (-b - np.sqrt(disc)) / a
                t = np.where((disc >= 0) & (t > 0), t, np.inf)
                normal = (o + np.nan_to_num(t, posinf=0.0)[:, None] * d) / radii ** 2
                c = np.abs((normal * d).sum(1)) / np.maximum(np.linalg.norm(normal, axis=1), 1e-12)
            closer = t < np.minimum(best, MAX_RANGE + 1e-9)
            best[closer], instance[closer], cos[closer] = t[closer], prims.instance[k], c[closer]
    return best, instance, cos


@pytest.mark.parametrize('counts', [(40, 0), (0, 30), (40, 15)], ids=['boxes', 'ellipsoids', 'both'])
def test_cast_in_the_heading_frame_matches_brute_force(rng, counts):
    spec = LidarSpec(azimuth_steps=int(rng.integers(180, 400)))
    rays, _ = ray_directions(spec)
    mount = sensor_to_ego()[:3, :3]
    heading = float(rng.uniform(-np.pi, np.pi))
    origin = np.array([*rng.uniform(-200, 200, 2), 1.84])
    world_rays = rays @ (_rotation_z(heading) @ mount).T
    boxes = _random_solids(rng, 'box', counts[0], origin)
    ellipsoids = _random_solids(rng, 'ellipsoid', counts[1], origin)

    grid = RayGrid(mount @ rays.T, spec.beams)   # rays in the frame following position and heading
    solids = [p.in_frame(origin[:2], heading) for p in (boxes, ellipsoids)]
    hits = cast(np.array([0.0, 0.0, origin[2]]), grid, solids, MAX_RANGE)
    t_ref, instance_ref, cos_ref = _brute_force(origin, world_rays, [boxes, ellipsoids])

    found, found_ref = np.isfinite(hits.t), np.isfinite(t_ref)
    assert found_ref.sum() > 0.05 * len(rays)
    assert np.isfinite(t_ref[instance_ref % 1000 == 2]).any()   # the solid over the origin is seen
    assert (found != found_ref).sum() <= 2        # at most a grazing ray or two (float32 slabs)
    both = found & found_ref
    assert np.abs(hits.t[both] - t_ref[both]).max() < 1e-3
    same = hits.instance[both] == instance_ref[both]
    assert same.mean() > 0.999                    # a different solid only at exact touching edges
    assert np.allclose(hits.cos_incidence[both][same], cos_ref[both][same], atol=1e-3)
    label_of = dict(zip(np.concatenate([boxes.instance, ellipsoids.instance]).tolist(),
                        np.concatenate([boxes.label, ellipsoids.label]).tolist()))
    assert np.array_equal(hits.label[found], [label_of[i] for i in hits.instance[found].tolist()])
    assert np.all(hits.t[~found] == np.inf) and np.all(hits.instance[~found] == 0)


def test_ray_grid_pairs_are_exactly_the_rays_in_range(rng):
    spec = LidarSpec(azimuth_steps=int(rng.integers(64, 300)))
    rays, _ = ray_directions(spec)
    directions = (_rotation_z(rng.uniform(-np.pi, np.pi)) @ sensor_to_ego()[:3, :3]) @ rays.T
    grid = RayGrid(directions, spec.beams)
    count = 25
    az_lo = rng.uniform(-np.pi, np.pi, count)
    az_hi = np.minimum(az_lo + rng.uniform(0, 1.5, count), np.pi)
    az_lo[0], az_hi[0] = -np.pi, np.pi                      # everything around
    el_lo = rng.uniform(-0.7, 0.3, count)
    el_hi = el_lo + rng.uniform(0, 0.5, count)
    owner = np.arange(count, dtype=np.int32)
    ray, who = grid.pairs(owner, az_lo, az_hi, el_lo, el_hi)

    azimuth = np.arctan2(directions[1], directions[0])
    elevation = np.arcsin(directions[2]).reshape(-1, spec.beams)
    beam_lo, beam_hi = elevation.min(axis=0), elevation.max(axis=0)
    beam = np.arange(directions.shape[1]) % spec.beams
    for k in range(count):
        expected = np.flatnonzero((azimuth >= az_lo[k]) & (azimuth <= az_hi[k])
                                  & (beam_hi[beam] >= el_lo[k]) & (beam_lo[beam] <= el_hi[k]))
        assert np.array_equal(np.sort(ray[who == k]), expected), k


def test_ground_distance_reaches_z0_within_range(rng):
    directions = rng.normal(size=(500, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    origin = np.array([1.0, -2.0, rng.uniform(0.5, 3.0)])
    t = ground_distance(origin, directions[:, 2], MAX_RANGE)
    hit = np.isfinite(t)
    assert np.allclose(origin[2] + t[hit] * directions[hit, 2], 0.0)
    assert np.all(t[hit] <= MAX_RANGE)
    assert np.all((directions[~hit, 2] >= 0) | (-origin[2] / directions[~hit, 2] > MAX_RANGE))


@pytest.mark.parametrize('curvature', [0.0, 1 / 300, -1 / 250])
def test_road_frame_round_trip_and_lateral(rng, curvature):
    frame = RoadFrame(tuple(rng.uniform(-50, 50, 2)), float(rng.uniform(-np.pi, np.pi)), curvature)
    s, d = rng.uniform(-100, 100, 500), rng.uniform(-30, 30, 500)
    x, y, _ = frame.to_world(s, d)
    s_back, d_back = frame.to_road(x, y)
    assert np.allclose(s_back, s) and np.allclose(d_back, d)
    assert np.allclose(frame.lateral(x, y), d)
