"""Independent NumPy references for the dynamic scatter ops (float64, no polarstream kernels)."""

import numpy as np

from polarstream.ops import Grid


def grid_uv(points, grid):
    """(u, v) grid coordinates of points [N, >=3] in float64: (r, theta) or (x, y)."""
    x = points[:, 0].astype(np.float64)
    y = points[:, 1].astype(np.float64)
    if grid.polar:
        return np.sqrt(x * x + y * y), np.arctan2(y, x) - grid.azimuth_offset
    return x, y


def reference_pillar_index(points, grid: Grid, batch=None):
    """coords [M, 3], inverse [N], counts [M] for points [N, >=3] (NumPy arrays)."""
    polar, low, high, shape, _ = grid.schema_args()
    rows, cols = shape
    u, v = grid_uv(points, grid)
    z = points[:, 2].astype(np.float64)
    with np.errstate(invalid="ignore"):
        inside = ((u >= low[0]) & (u < high[0]) & (v >= low[1]) & (v < high[1])
                  & (z >= low[2]) & (z < high[2]))
    cell_u = (high[0] - low[0]) / cols
    cell_v = (high[1] - low[1]) / rows
    col = np.zeros(len(points), np.int64)
    row = np.zeros(len(points), np.int64)
    col[inside] = np.minimum(np.floor((u[inside] - low[0]) / cell_u), cols - 1)
    row[inside] = np.minimum(np.floor((v[inside] - low[1]) / cell_v), rows - 1)
    b = np.zeros(len(points), np.int64) if batch is None else np.asarray(batch, np.int64)
    keys = (b * rows + row) * cols + col
    unique, inv_valid, counts = np.unique(keys[inside], return_inverse=True, return_counts=True)
    inverse = np.full(len(points), -1, np.int64)
    inverse[inside] = inv_valid
    coords = np.stack([unique // (rows * cols), (unique // cols) % rows, unique % cols], axis=1)
    return coords.astype(np.int32), inverse, counts.astype(np.int32)


def reference_segment_max(feats, inverse, num_pillars):
    """(out, argmax) [M, C]: max with NaN propagation, lowest index attaining it; empty -> (0, -1)."""
    feats = np.asarray(feats, np.float64)
    n, c = feats.shape
    out = np.zeros((num_pillars, c))
    argmax = np.full((num_pillars, c), -1, np.int64)
    valid = inverse >= 0
    idx = np.nonzero(valid)[0]
    if len(idx) == 0:
        return out, argmax
    pillars = inverse[idx]
    order = np.lexsort((idx, pillars))
    idx, pillars = idx[order], pillars[order]
    starts = np.flatnonzero(np.r_[True, pillars[1:] != pillars[:-1]])
    present = pillars[starts]
    maxima = np.maximum.reduceat(feats[idx], starts, axis=0)  # NaN propagates
    out[present] = maxima
    per_point_max = out[pillars]
    hit = (feats[idx] == per_point_max) | (np.isnan(feats[idx]) & np.isnan(per_point_max))
    candidate = np.where(hit, idx[:, None], np.iinfo(np.int64).max)
    argmax[present] = np.minimum.reduceat(candidate, starts, axis=0)
    return out, argmax


def reference_segment_sum(feats, inverse, num_pillars):
    """[M, C] float64 sums of the rows of each pillar."""
    feats = np.asarray(feats, np.float64)
    out = np.zeros((num_pillars, feats.shape[1]))
    valid = inverse >= 0
    np.add.at(out, inverse[valid], feats[valid])
    return out


def reference_decorations(points, inverse, coords, grid: Grid):
    """[N, 14 + E] float64 decorations (the layout documented in polarstream.ops.pillar_decorations)."""
    points = np.asarray(points, np.float64)
    n = len(points)
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    r = np.sqrt(x * x + y * y)
    theta = np.arctan2(y, x) - (grid.azimuth_offset if grid.polar else 0.0)
    m = len(coords)
    valid = inverse >= 0
    stats = np.stack([x, y, z, r, theta], axis=1)
    sums = np.zeros((m, 5))
    np.add.at(sums, inverse[valid], stats[valid])
    counts = np.bincount(inverse[valid], minlength=m).astype(np.float64)
    means = sums / np.maximum(counts, 1)[:, None]
    _, low, high, shape, _ = grid.schema_args()
    rows, cols = shape
    cu = low[0] + (coords[:, 2] + 0.5) * (high[0] - low[0]) / cols
    cv = low[1] + (coords[:, 1] + 0.5) * (high[1] - low[1]) / rows
    if grid.polar:
        cr, ct = cu, cv
        cx, cy = cu * np.cos(cv + grid.azimuth_offset), cu * np.sin(cv + grid.azimuth_offset)
    else:
        cx, cy = cu, cv
        cr, ct = np.sqrt(cu * cu + cv * cv), np.arctan2(cv, cu)
    q = np.where(valid, inverse, 0)
    mean = means[q]
    rel = np.stack([x - mean[:, 0], y - mean[:, 1], z - mean[:, 2], x - cx[q], y - cy[q],
                    r - mean[:, 3], theta - mean[:, 4], r - cr[q], theta - ct[q]], axis=1)
    rel[~valid] = 0.0
    raw = np.stack([r, theta, z, x, y], axis=1)
    return np.concatenate([raw, points[:, 3:], rel], axis=1).reshape(n, -1)


def random_cloud(rng, n, num_extra=2, max_range=60.0):
    """nuScenes-like cloud [N, 3 + E] float32: ranges up to max_range, z around the grid slab."""
    r = max_range * np.sqrt(rng.random(n))
    theta = rng.uniform(-np.pi, np.pi, n)
    z = rng.uniform(-6.0, 4.0, n)
    extra = rng.random((n, num_extra))
    return np.column_stack([r * np.cos(theta), r * np.sin(theta), z, extra]).astype(np.float32)
