"""pillar_index against the NumPy reference, edge cases and bad input."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from polarstream import ops
from pillar_reference import random_cloud, reference_pillar_index
from devices import DEVICES

GRIDS = {
    "polar": ops.PAPER_POLAR_GRID,
    "cartesian": ops.PAPER_CARTESIAN_GRID,
    "polar_sector_5_of_8": ops.PAPER_POLAR_GRID.sector(8, 5),
    "polar_coarse": ops.PolarGrid(range_bounds=(0.0, 20.0), shape=(7, 5)),
}


def check_index(points, grid, batch=None, device="cpu"):
    """Runs the op and compares every output with the reference; returns the index."""
    pts = torch.as_tensor(points).to(device)
    b = None if batch is None else torch.as_tensor(batch).to(device)
    index = ops.pillar_index(pts, grid, b)
    coords, inverse, counts = reference_pillar_index(np.asarray(points, np.float64), grid, batch)
    np.testing.assert_array_equal(index.coords.cpu().numpy(), coords)
    np.testing.assert_array_equal(index.inverse.cpu().numpy(), inverse)
    np.testing.assert_array_equal(index.counts.cpu().numpy(), counts)
    order, offsets = index.order.cpu().numpy(), index.offsets.cpu().numpy()
    np.testing.assert_array_equal(np.diff(offsets), counts)
    # order lists each pillar's points, ascending: exactly a stable sort of the kept points.
    kept = np.flatnonzero(inverse >= 0)
    np.testing.assert_array_equal(order, kept[np.argsort(inverse[kept], kind="stable")])
    assert index.coords.dtype == torch.int32 and index.inverse.dtype == torch.int64
    return index


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("grid_name", sorted(GRIDS))
def test_random_cloud_matches_reference(rng, grid_name, device):
    check_index(random_cloud(rng, 5000), GRIDS[grid_name], device=device)


@pytest.mark.parametrize("device", DEVICES)
def test_batch_and_float64(rng, device):
    points = random_cloud(rng, 3000).astype(np.float64)
    batch = rng.integers(0, 4, len(points))
    index = check_index(points, ops.PAPER_POLAR_GRID, batch, device)
    assert set(index.coords[:, 0].tolist()) <= {0, 1, 2, 3}


@pytest.mark.parametrize("device", DEVICES)
def test_empty_single_and_all_dropped(device):
    grid = ops.PAPER_POLAR_GRID
    empty = check_index(np.zeros((0, 5), np.float32), grid, device=device)
    assert empty.num_pillars == 0 and empty.offsets.tolist() == [0]
    single = check_index(np.array([[10.0, 1.0, 0.0, 0.5, 0.0]], np.float32), grid, device=device)
    assert single.num_pillars == 1 and single.counts.tolist() == [1]
    far = np.array([[100.0, 0.0, 0.0], [0.1, 0.0, 0.0], [5.0, 0.0, 9.0]], np.float32)
    dropped = check_index(far, grid, device=device)
    assert dropped.num_pillars == 0 and dropped.inverse.tolist() == [-1, -1, -1]


@pytest.mark.parametrize("device", DEVICES)
def test_duplicates_share_a_pillar(rng, device):
    points = np.repeat(random_cloud(rng, 7, max_range=40.0), 300, axis=0)
    rng.shuffle(points)
    check_index(points, ops.PAPER_POLAR_GRID, device=device)


@pytest.mark.parametrize("device", DEVICES)
def test_grid_boundaries_and_seam(device):
    grid = ops.PAPER_POLAR_GRID
    (r0, r1), (z0, z1) = grid.range_bounds, grid.z_bounds
    step = grid.cell_size[0]
    xs = [r0, r0 + step, r0 + 37 * step, r1, np.nextafter(np.float32(r1), np.float32(0))]
    points = [[x, 0.0, 0.0] for x in xs]
    points += [[10.0, 0.0, z0], [10.0, 0.0, z1]]  # z lower bound inside, upper bound outside
    points += [[-10.0, 0.0, 0.0], [-10.0, -0.0, 0.0], [-10.0, 1e-6, 0.0], [-10.0, -1e-6, 0.0]]
    index = check_index(np.array(points, np.float32), grid, device=device)
    inverse = index.inverse.tolist()
    assert inverse[0] >= 0 and inverse[3] == -1 and inverse[4] >= 0
    assert inverse[5] >= 0 and inverse[6] == -1
    rows = index.coords[:, 1].tolist()
    seam_rows = {rows[i] for i in inverse[7:]}
    assert seam_rows == {0, grid.shape[0] - 1}  # theta = +pi is the last row, -pi the first
    cart = ops.PAPER_CARTESIAN_GRID
    edge = np.array([[-51.2, -51.2, 0], [51.2, 0, 0], [0, 51.2, 0], [51.19, 51.19, 0]], np.float64)
    assert check_index(edge, cart, device=device).inverse.tolist() == [0, -1, -1, 1]


@pytest.mark.parametrize("device", DEVICES)
def test_non_finite_points_are_dropped(rng, device):
    points = random_cloud(rng, 200, max_range=40.0)
    bad = rng.choice(len(points), 40, replace=False)
    points[bad[:10], 0] = np.nan
    points[bad[10:20], 1] = np.inf
    points[bad[20:30], 2] = -np.inf
    points[bad[30:], 1] = np.nan
    index = check_index(points, ops.PAPER_POLAR_GRID, device=device)
    assert (index.inverse[torch.as_tensor(bad)] == -1).all()


@pytest.mark.parametrize("device", DEVICES)
def test_non_contiguous_and_low_precision(rng, device):
    wide = random_cloud(rng, 4000, num_extra=5)
    strided = torch.from_numpy(wide).t().contiguous().t()[:, :5]
    assert not strided.is_contiguous()
    check_index(strided, ops.PAPER_POLAR_GRID, device=device)
    half = torch.from_numpy(wide[:, :3]).to(torch.bfloat16)
    check_index(half.float().numpy(), ops.PAPER_POLAR_GRID, device=device)
    got = ops.pillar_index(half.to(device), ops.PAPER_POLAR_GRID)
    want = ops.pillar_index(half.float().to(device), ops.PAPER_POLAR_GRID)
    assert torch.equal(got.inverse, want.inverse)


@pytest.mark.parametrize("device", DEVICES)
def test_grid_much_larger_than_cloud(rng, device):
    # 2^26 cells for 3000 points takes the comparison-sort path on the CPU.
    grid = ops.PolarGrid(shape=(8192, 8192))
    check_index(random_cloud(rng, 3000), grid, device=device)


def test_400k_points(rng):
    check_index(random_cloud(rng, 400_000), ops.PAPER_POLAR_GRID)


def test_sector_offset_equals_rotated_points(rng):
    grid, num_sectors, sector = ops.PAPER_POLAR_GRID, 8, 3
    points = random_cloud(rng, 40000)
    offset = grid.sector(num_sectors, sector).azimuth_offset
    c, s = math.cos(-offset), math.sin(-offset)
    rotated = points.copy()
    rotated[:, 0] = c * points[:, 0] - s * points[:, 1]
    rotated[:, 1] = s * points[:, 0] + c * points[:, 1]
    a = ops.pillar_index(torch.from_numpy(points), grid.sector(num_sectors, sector))
    b = ops.pillar_index(torch.from_numpy(rotated), grid.sector(num_sectors, 0))
    # The grid's azimuth bounds reach 0.0072 rad past -pi; in the rotated frame atan2 wraps such
    # points to +pi (outside), while the offset form keeps them: leave that band out.
    theta = np.arctan2(points[:, 1].astype(np.float64), points[:, 0]) - offset
    comparable = torch.from_numpy(theta > -math.pi + 1e-5)
    inside_a, inside_b = a.inverse >= 0, b.inverse >= 0
    # Rotation in float32 moves points by ~1e-7 rad: only points that near a cell edge may differ.
    same_cell = ((a.coords[a.inverse.clamp(min=0)] == b.coords[b.inverse.clamp(min=0)]).all(1)
                 | ~inside_a)
    agree = (inside_a == inside_b) & same_cell
    assert (~agree & comparable).sum() <= 4 and inside_a[comparable].sum() > 1000
    # the band itself (clear of -pi): inside with the offset, outside after the rotation
    band = torch.from_numpy(theta < -math.pi - 1e-5) & inside_a
    assert not inside_b[band].any()


def test_bad_input_raises_clear_errors():
    grid = ops.PAPER_POLAR_GRID
    points = torch.zeros(4, 3)
    with pytest.raises(RuntimeError, match="points must have 2 dimensions"):
        ops.pillar_index(torch.zeros(4), grid)
    with pytest.raises(RuntimeError, match="at least 3 columns"):
        ops.pillar_index(torch.zeros(4, 2), grid)
    with pytest.raises(RuntimeError, match="points must be a floating point"):
        ops.pillar_index(torch.zeros(4, 3, dtype=torch.int32), grid)
    with pytest.raises(RuntimeError, match="batch indices must be non-negative"):
        ops.pillar_index(points, grid, torch.tensor([0, 1, -1, 0]))
    with pytest.raises(RuntimeError, match="batch must have one entry per point"):
        ops.pillar_index(points, grid, torch.tensor([0, 1]))
    with pytest.raises(RuntimeError, match="batch must be int64 or int32"):
        ops.pillar_index(points, grid, torch.zeros(4))
    with pytest.raises(RuntimeError, match="shape must be positive"):
        ops.pillar_index(points, ops.PolarGrid(shape=(0, 4)))
    with pytest.raises(RuntimeError, match="low < high"):
        ops.pillar_index(points, ops.PolarGrid(range_bounds=(5.0, 1.0)))
    with pytest.raises(ValueError, match="divide"):
        grid.sector(3)


def test_grid_whose_cell_count_overflows_int64_raises():
    # rows * cols wraps to 0 in int64: the cell table was sized by the wrapped count (a segfault).
    cell = 102.4 / 2**32
    points = torch.tensor([[-51.2, -51.2 + 1.5 * cell, 0.0]], dtype=torch.float64)
    for shape in [(2**32, 2**32), (2**62, 8), (3, 2**62)]:
        grid = ops.CartesianGrid(shape=shape)
        with pytest.raises(RuntimeError, match="grid too large: rows \\* cols"):
            ops.pillar_index(points, grid)
        index = ops.pillar_index(points, ops.CartesianGrid())
        with pytest.raises(RuntimeError, match="grid too large: rows \\* cols"):
            ops.pillar_decorations(points, index, grid)


def test_coordinates_that_do_not_fit_int32_raise():
    # They came back truncated: batch 2^32 as batch 0, sharing the coords of batch 0's pillar.
    points = torch.zeros(2, 3)
    with pytest.raises(RuntimeError, match=r"batch indices must be at most 2\^31 - 1"):
        ops.pillar_index(points, ops.CartesianGrid(shape=(4, 4)), torch.tensor([0, 2**32]))
    with pytest.raises(RuntimeError, match=r"at most 2\^31 - 1 per side"):
        ops.pillar_index(points, ops.CartesianGrid(shape=(2**33, 1)))
    # The largest values that fit come back exact.
    index = ops.pillar_index(points[:1], ops.CartesianGrid(shape=(4, 4)), torch.tensor([2**31 - 1]))
    assert index.coords.tolist() == [[2**31 - 1, 2, 2]]
    tall = ops.CartesianGrid(shape=(2**31 - 1, 1))
    top = torch.tensor([[0.0, 51.2 - 0.5 * 102.4 / (2**31 - 1), 0.0]], dtype=torch.float64)
    assert ops.pillar_index(top, tall).coords.tolist() == [[0, 2**31 - 2, 0]]


INT32_MAX = 2**31 - 1
SIDES = st.one_of(st.integers(1, 40), st.integers(INT32_MAX - 2, INT32_MAX + 2),
                  st.integers(2**40, 2**63 - 1))
TOP_BATCH = st.one_of(st.integers(0, 3), st.integers(INT32_MAX - 2, INT32_MAX + 2),
                      st.integers(2**40, 2**62))
SPECIAL = [0.0, -51.2, 51.2, 50.476, 0.3, 3.0, -5.0, 1e30, -1e30, math.inf, -math.inf, math.nan]


def coordinate(lo, hi):
    return st.one_of(st.floats(lo, hi), st.sampled_from(SPECIAL))


def expected_error(rows, cols, top_batch):
    """The documented limit the arguments break, as a message pattern, or None."""
    if rows * cols >= 2**63:
        return r"rows \* cols"
    if max(rows, cols) > INT32_MAX:
        return "per side"
    if top_batch > INT32_MAX:
        return "batch indices"
    if (top_batch + 1) * rows * cols > 2**40:
        return r"exceeds 2\^40"
    return None


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=80, deadline=None, database=None)
@given(polar=st.booleans(), rows=SIDES, cols=SIDES, top_batch=TOP_BATCH,
       dtype=st.sampled_from([torch.float32, torch.float64]), data=st.data())
def test_hostile_sizes_raise_clearly_or_match_reference(device, polar, rows, cols, top_batch, dtype,
                                                         data):
    grid = ops.PolarGrid(shape=(rows, cols)) if polar else ops.CartesianGrid(shape=(rows, cols))
    n = data.draw(st.integers(1, 12))
    xyz = st.tuples(coordinate(-60, 60), coordinate(-60, 60), coordinate(-6, 4))
    points = np.array(data.draw(st.lists(xyz, min_size=n, max_size=n)), dtype=np.float64)
    points = torch.from_numpy(points).to(dtype).numpy()
    batch = np.array(data.draw(st.lists(st.integers(0, top_batch), min_size=n - 1, max_size=n - 1))
                     + [top_batch], dtype=np.int64)
    error = expected_error(rows, cols, top_batch)
    if error is not None:
        with pytest.raises(RuntimeError, match=error):
            ops.pillar_index(torch.from_numpy(points).to(device), grid,
                             torch.from_numpy(batch).to(device))
        return
    check_index(points, grid, batch, device)
