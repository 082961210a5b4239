"""Hypothesis strategies for the box ops' property tests: random boxes (duplicates, nudged copies,
zero or negative sizes, NaN / inf fields), scores with ties and special values, labels and
thresholds at the overlaps that decide greedy NMS."""

import math

import numpy as np
from hypothesis import strategies as st

import box_reference as ref


def mostly(base, specials, weight=4):
    """Usually a value of `base`, about one time in `weight` one of `specials`."""
    return st.sampled_from([False] * (weight - 1) + [True]).flatmap(
        lambda special: st.sampled_from(specials) if special else base)


COORD = mostly(st.floats(-3, 3), [0.0, math.nan, math.inf, -math.inf, 1e30], 10)
SIZE = mostly(st.floats(0.2, 6), [0.0, -1.0, math.nan, math.inf], 8)
# Extreme sides and aspect ratios, for the rounding reference only (the float64 NumPy reference's
# tolerances are absolute, which needles of width 1e-30 defeat).
ANY_SIZE = mostly(st.floats(0.2, 6), [0.0, -1.0, 1e-30, 1e30, 1e-300, 1e300, math.nan, math.inf], 8)
YAW = mostly(st.floats(-7, 7), [0.0, math.pi / 2, math.pi, -math.pi, math.nan, math.inf], 10)
SCORE = st.one_of(st.sampled_from([0.25, 0.5, 1.0, 0.0, -0.0, math.nan, math.inf, -math.inf]),
                  st.floats(-1, 1))


@st.composite
def box_rows(draw, max_size=16, size=SIZE):
    """[n, 5] rows; later rows may repeat or nudge earlier ones."""
    rows = []
    for _ in range(draw(st.one_of(st.integers(0, 3), st.integers(4, max_size)))):
        kind = draw(st.sampled_from(["fresh", "fresh", "duplicate", "nudged", "nudged"])) if rows else "fresh"
        if kind == "fresh":
            rows.append(list(draw(st.tuples(COORD, COORD, size, size, YAW))))
            continue
        row = list(draw(st.sampled_from(rows)))
        if kind == "nudged":
            field = draw(st.integers(0, 4))
            if field in (2, 3):  # a side scales: a nudge never makes a needle of a zero side
                row[field] *= draw(st.floats(0.7, 1.3))
            else:
                row[field] += draw(st.floats(-0.3, 0.3))
        rows.append(row)
    return np.array(rows, np.float64).reshape(-1, 5)


def seven_dof(rows):
    """The same boxes as (x, y, z, l, w, h, yaw)."""
    z = np.linspace(-1, 1, len(rows))[:, None]
    return np.concatenate([rows[:, :2], z, rows[:, 2:4], z + 2, rows[:, 4:]], 1)


@st.composite
def nms_case(draw, max_size=16, size=SIZE):
    """(rows [n, 5], scores [n], labels [n] or None) of one NMS case."""
    rows = draw(box_rows(max_size, size))
    n = len(rows)
    scores = np.array(draw(st.lists(SCORE, min_size=n, max_size=n)), np.float64)
    labels = draw(st.one_of(st.none(), st.lists(st.integers(0, 2), min_size=n, max_size=n)))
    return rows, scores, None if labels is None else np.array(labels, np.int64)


THRESHOLD = st.one_of(st.floats(1e-4, 0.3), st.floats(1e-4, 1.0))


def pick_threshold(draw, iou, scores, labels):
    """A threshold in (0, 1], often exactly at the overlap of a higher- with a lower-ranked box
    (of one label) or one ulp either side of it."""
    rank = np.empty(len(scores), np.int64)
    rank[ref.rank_order(scores)] = np.arange(len(scores))
    candidate = (rank[:, None] < rank[None, :]) & (iou > 0) & (iou < 1)
    if labels is not None:
        candidate &= labels[:, None] == labels[None, :]
    values = np.unique(iou[candidate])
    if len(values) and draw(st.integers(0, 2)):
        value = draw(st.sampled_from(values.tolist()))
        return float(draw(st.sampled_from([np.nextafter(value, 0.0), value, np.nextafter(value, 1.0)])))
    return draw(THRESHOLD)
