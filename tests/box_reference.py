"""Independent NumPy references for the box ops (they never call polarstream's kernels).

The overlap uses a different algorithm from the kernels: the intersection polygon of two convex
quadrilaterals is the convex hull of the corners of each inside the other plus all edge-edge
crossings; its vertices are sorted by angle around their mean and the area is the shoelace sum.
Everything is float64 and vectorised over box pairs. The rounding reference at the end is the
exception: see overlap_as_kernels.
"""

import math

import numpy as np


def bev(boxes) -> np.ndarray:
    """(x, y, l, w, yaw) float64 rows of [N, 5] or [N, 7] boxes (tensor or array)."""
    b = np.asarray(boxes.cpu() if hasattr(boxes, "cpu") else boxes, dtype=np.float64)
    return b[:, [0, 1, 3, 4, 6]] if b.shape[1] == 7 else b


def corners(boxes) -> np.ndarray:
    """[N, 4, 2] counter-clockwise corners of (x, y, l, w, yaw) boxes."""
    b = bev(boxes)
    c, s = np.cos(b[:, 4]), np.sin(b[:, 4])
    u = np.array([1, -1, -1, 1])[None] * b[:, 2:3] / 2  # along the heading
    v = np.array([1, 1, -1, -1])[None] * b[:, 3:4] / 2  # across it
    x = b[:, 0:1] + c[:, None] * u - s[:, None] * v
    y = b[:, 1:2] + s[:, None] * u + c[:, None] * v
    return np.stack([x, y], axis=-1)


def _inside(points, quads, tol):
    """[P, K] whether points [P, K, 2] lie in the convex CCW quads [P, 4, 2] (with tolerance)."""
    edge = np.roll(quads, -1, axis=1) - quads                        # [P, 4, 2]
    rel = points[:, :, None, :] - quads[:, None, :, :]               # [P, K, 4, 2]
    cross = edge[:, None, :, 0] * rel[..., 1] - edge[:, None, :, 1] * rel[..., 0]
    scale = np.linalg.norm(edge, axis=-1)[:, None, :]
    return np.all(cross >= -tol * np.maximum(scale, 1e-300), axis=-1)


def polygon_intersection_area(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Areas [P] of the intersections of CCW convex quads qa [P, 4, 2] and qb [P, 4, 2]."""
    p = qa.shape[0]
    if p == 0:
        return np.zeros(0)
    extent = np.maximum(np.abs(qa).max(axis=(1, 2)), np.abs(qb).max(axis=(1, 2)))
    tol = 1e-12 * np.maximum(extent, 1.0)[:, None, None]
    in_a = _inside(qb, qa, tol)  # corners of b inside a
    in_b = _inside(qa, qb, tol)
    # Edge-edge crossings: a's edge i (p + t r) with b's edge j (q + u s).
    pa, ra = qa, np.roll(qa, -1, axis=1) - qa
    pb, rb = qb, np.roll(qb, -1, axis=1) - qb
    pa_, ra_ = pa[:, :, None, :], ra[:, :, None, :]
    pb_, rb_ = pb[:, None, :, :], rb[:, None, :, :]
    denom = ra_[..., 0] * rb_[..., 1] - ra_[..., 1] * rb_[..., 0]
    d = pb_ - pa_
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (d[..., 0] * rb_[..., 1] - d[..., 1] * rb_[..., 0]) / denom
        u = (d[..., 0] * ra_[..., 1] - d[..., 1] * ra_[..., 0]) / denom
    scale = np.linalg.norm(ra_, axis=-1) * np.linalg.norm(rb_, axis=-1)
    cross_ok = (np.abs(denom) > 1e-14 * scale) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    crossings = (pa_ + t[..., None] * ra_).reshape(p, 16, 2)
    points = np.concatenate([qa, qb, np.nan_to_num(crossings)], axis=1)  # [P, 24, 2]
    valid = np.concatenate([in_b, in_a, cross_ok.reshape(p, 16)], axis=1)
    count = valid.sum(axis=1)
    weights = valid / np.maximum(count, 1)[:, None]
    centre = (points * weights[..., None]).sum(axis=1, keepdims=True)
    angle = np.arctan2(points[..., 1] - centre[..., 1], points[..., 0] - centre[..., 0])
    angle = np.where(valid, angle, np.inf)
    order = np.argsort(angle, axis=1, kind="stable")
    ordered = np.take_along_axis(points, order[..., None], axis=1)
    # Pad with the last valid vertex: repeated vertices add nothing to the shoelace sum.
    last = np.take_along_axis(ordered, np.maximum(count - 1, 0)[:, None, None].repeat(2, -1), axis=1)
    pad = np.arange(points.shape[1])[None, :] >= count[:, None]
    ordered = np.where(pad[..., None], last, ordered)
    nxt = np.roll(ordered, -1, axis=1)
    area = 0.5 * (ordered[..., 0] * nxt[..., 1] - nxt[..., 0] * ordered[..., 1]).sum(axis=1)
    return np.where(count >= 3, np.abs(area), 0.0)


def _valid(b: np.ndarray) -> np.ndarray:
    return np.all(np.isfinite(b), axis=1) & (b[:, 2] > 0) & (b[:, 3] > 0)


def overlap_pairs(a, b, iof: bool = False) -> np.ndarray:
    """IoU (or IoF) of the aligned box pairs a[i], b[i] (N x 5|7 each)."""
    a, b = bev(a), bev(b)
    out = np.zeros(a.shape[0])
    ok = _valid(a) & _valid(b)
    if ok.any():
        # Translate each pair to a's centre, as precision demands for huge coordinates.
        origin = np.zeros_like(a[ok])
        origin[:, :2] = a[ok, :2]
        inter = polygon_intersection_area(corners(a[ok] - origin), corners(b[ok] - origin))
        area_a, area_b = a[ok, 2] * a[ok, 3], b[ok, 2] * b[ok, 3]
        inter = np.minimum(inter, np.minimum(area_a, area_b))
        denom = area_a if iof else area_a + area_b - inter
        out[ok] = np.where(denom > 0, inter / np.where(denom > 0, denom, 1), 0)
    return np.clip(out, 0, 1)


def iou_matrix(a, b, iof: bool = False) -> np.ndarray:
    """[N, M] IoU (or IoF) of every pair; pairs whose circumscribed circles are apart are 0."""
    a, b = bev(a), bev(b)
    out = np.zeros((a.shape[0], b.shape[0]))
    if out.size == 0:
        return out
    reach = np.hypot(a[:, 2], a[:, 3])[:, None] / 2 + np.hypot(b[:, 2], b[:, 3])[None] / 2
    dist = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
    near = ~(dist > reach)  # keeps NaN pairs, which overlap_pairs maps to 0
    i, j = np.nonzero(near)
    out[i, j] = overlap_pairs(a[i], b[j], iof)
    return out


def rank_order(scores) -> np.ndarray:
    """Visiting order: descending score, ties by index, NaN last."""
    s = np.asarray(scores, dtype=np.float64)
    key = np.where(np.isnan(s), -np.inf, s)
    nan_last = np.isnan(s).astype(np.int64)
    return np.lexsort((np.arange(len(s)), -key, nan_last))


def greedy_nms(iou: np.ndarray, scores, threshold: float, labels=None,
               protected: int = 0) -> list:
    """Greedy NMS over a precomputed IoU matrix; the first ``protected`` boxes in rank order are
    never suppressed. Returns kept indices in rank order."""
    order = rank_order(scores)
    alive = np.ones(len(order), dtype=bool)
    keep = []
    for r, i in enumerate(order):
        if not alive[i]:
            continue
        keep.append(int(i))
        later = order[r + 1:]
        hit = iou[i, later] > threshold
        if labels is not None:
            hit &= np.asarray(labels)[later] == np.asarray(labels)[i]
        hit[: max(0, protected - r - 1)] = False
        alive[later[hit]] = False
    return keep


def random_boxes(rng, n: int, spread: float = 4.0, seven: bool = False) -> np.ndarray:
    """n boxes of every size (1 cm .. 20 m sides) and aspect, centres within +-spread, any yaw."""
    x, y = rng.uniform(-spread, spread, (2, n))
    length, width = np.exp(rng.uniform(np.log(0.01), np.log(20.0), (2, n)))
    yaw = rng.uniform(-2 * np.pi, 2 * np.pi, n)
    if not seven:
        return np.stack([x, y, length, width, yaw], axis=1)
    z, h = rng.uniform(-2, 2, n), rng.uniform(0.5, 3, n)
    return np.stack([x, y, z, length, width, h, yaw], axis=1)


def unambiguous(iou: np.ndarray, threshold: float, margin: float = 1e-5) -> bool:
    """No overlapping pair within `margin` of the threshold, where fp32 and float64 may decide
    differently (disjoint pairs are exactly 0 in both)."""
    return not np.any(np.abs(iou[iou > 0] - threshold) < margin)


# Rounding reference. Unlike the references above it follows csrc/box_geometry.h operation by
# operation in Python floats (IEEE float64, every product and sum rounded on its own), so that a
# float64 kernel compiled without floating-point contraction (no fused multiply-add) returns
# exactly its values; near an NMS threshold that exactness decides which boxes survive.

def _cos(v: float) -> float:
    return math.cos(v) if math.isfinite(v) else math.nan


def _sin(v: float) -> float:
    return math.sin(v) if math.isfinite(v) else math.nan


def _clip_half_plane(xs, ys, axis, sign, bound, capacity=16):
    """The part of polygon (xs, ys) where sign * coord[axis] <= bound (clip_half_plane)."""
    ox, oy = [], []
    if not xs:
        return ox, oy
    px, py = xs[-1], ys[-1]
    pd = sign * (px if axis == 0 else py) - bound
    for cx, cy in zip(xs, ys):
        cd = sign * (cx if axis == 0 else cy) - bound
        c_in, p_in = cd <= 0.0, pd <= 0.0
        if c_in != p_in and len(ox) < capacity:
            t = pd / (pd - cd)
            if axis == 0:
                ox.append(sign * bound)
                oy.append(py + t * (cy - py))
            else:
                ox.append(px + t * (cx - px))
                oy.append(sign * bound)
        if c_in and len(ox) < capacity:
            ox.append(cx)
            oy.append(cy)
        px, py, pd = cx, cy, cd
    return ox, oy


def _intersection_as_kernels(a, b) -> float:
    """intersection_area of two valid (x, y, half length, half width, yaw) boxes."""
    ax, ay, ahl, ahw, ayaw = a
    bx, by, bhl, bhw, byaw = b
    dx, dy = ax - bx, ay - by
    reach = math.sqrt(ahl * ahl + ahw * ahw) + math.sqrt(bhl * bhl + bhw * bhw)
    if dx * dx + dy * dy > reach * reach:
        return 0.0
    cb, sb = _cos(byaw), _sin(byaw)
    cx, cy = cb * dx + sb * dy, cb * dy - sb * dx
    c, s = _cos(ayaw - byaw), _sin(ayaw - byaw)
    ux, uy, vx, vy = c * ahl, s * ahl, -s * ahw, c * ahw
    xs = [cx + ux - vx, cx + ux + vx, cx - ux + vx, cx - ux - vx]
    ys = [cy + uy - vy, cy + uy + vy, cy - uy + vy, cy - uy - vy]
    for axis, sign, bound in ((0, 1.0, bhl), (0, -1.0, bhl), (1, 1.0, bhw), (1, -1.0, bhw)):
        xs, ys = _clip_half_plane(xs, ys, axis, sign, bound)
    twice = 0.0
    for k in range(len(xs)):
        j = (k + 1) % len(xs)
        twice += xs[k] * ys[j] - xs[j] * ys[k]
    return 0.5 * twice if twice > 0.0 else 0.0


def _ldexp(v: float, e: int) -> float:
    """C's ldexp: +-inf where the result overflows (math.ldexp raises there)."""
    try:
        return math.ldexp(v, e)
    except OverflowError:
        return math.copysign(math.inf, v)


def _rescale_as_kernels(a, b):
    """geometry::rescale: a pair with a half side outside [2^-256, 2^256], moved to b's centre and
    with every length divided by 2^k, k the mean exponent of its smallest and largest half side."""
    sides = (a[2], a[3], b[2], b[3])
    lo, hi = min(sides), max(sides)
    if lo >= 2.0**-256 and hi <= 2.0**256:
        return a, b
    k = int((math.frexp(lo)[1] + math.frexp(hi)[1]) / 2)  # C++ integer division truncates
    a = (_ldexp(a[0] - b[0], -k), _ldexp(a[1] - b[1], -k), _ldexp(a[2], -k), _ldexp(a[3], -k), a[4])
    b = (0.0, 0.0, _ldexp(b[2], -k), _ldexp(b[3], -k), b[4])
    return a, b


def overlap_as_kernels(box_a, box_b, iof: bool = False) -> float:
    """geometry::overlap of two (x, y, l, w, yaw) rows, rounded as the float64 kernels round."""
    a = (box_a[0], box_a[1], 0.5 * box_a[2], 0.5 * box_a[3], box_a[4])
    b = (box_b[0], box_b[1], 0.5 * box_b[2], 0.5 * box_b[3], box_b[4])
    for x, y, hl, hw, yaw in (a, b):
        if not (all(v - v == 0.0 for v in (x, y, yaw, hl, hw)) and hl > 0.0 and hw > 0.0):
            return 0.0
    a, b = _rescale_as_kernels(a, b)
    area_a, area_b = 4.0 * a[2] * a[3], 4.0 * b[2] * b[3]
    inter = min(_intersection_as_kernels(a, b), area_a if area_a < area_b else area_b)
    denom = area_a if iof else area_a + area_b - inter
    if not denom > 0.0 or not denom - denom == 0.0:
        return 0.0
    r = inter / denom
    return (r if r < 1.0 else 1.0) if r >= 0.0 else 0.0


def iou_matrix_as_kernels(a, b, iof: bool = False) -> np.ndarray:
    """[N, M] overlap_as_kernels(a[i], b[j]) of [N, 5|7] and [M, 5|7] boxes."""
    a, b = bev(a).tolist(), bev(b).tolist()
    return np.array([[overlap_as_kernels(p, q, iof) for q in b] for p in a]).reshape(len(a), len(b))
