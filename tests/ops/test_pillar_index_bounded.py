"""pillar_index_bounded against the NumPy reference of the pillar index, cut at the capacity:
overflow, batch ranges, edge cases, bad input, opcheck and CUDA parity."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from polarstream import ops
from pillar_reference import random_cloud, reference_pillar_index
from devices import DEVICES, requires_cuda

GRID = ops.PAPER_POLAR_GRID
COARSE = ops.PolarGrid(range_bounds=(0.0, 20.0), shape=(7, 5))


def expected_bounded(points, grid, batch_size, capacity, batch=None):
    """The reference pillar index (NumPy) with the pillars beyond ``capacity`` dropped and the
    points of a batch index outside [0, batch_size) dropped first: (coords [P, 3], inverse [N],
    counts [P], order [N], offsets [P + 1], stats [4])."""
    points = np.asarray(points, np.float64)
    n = len(points)
    b = np.zeros(n, np.int64) if batch is None else np.asarray(batch, np.int64)
    in_batch = (b >= 0) & (b < batch_size)
    coords, inverse_in, counts = reference_pillar_index(points[in_batch], grid, b[in_batch])
    inverse = np.full(n, -1, np.int64)
    inverse[in_batch] = inverse_in
    kept = min(len(coords), capacity)
    inside = int((inverse >= 0).sum())
    inverse[inverse >= kept] = -1
    out_coords = np.full((capacity, 3), -1, np.int32)
    out_coords[:kept] = coords[:kept]
    out_counts = np.zeros(capacity, np.int32)
    out_counts[:kept] = counts[:kept]
    valid = np.flatnonzero(inverse >= 0)
    order = np.full(n, -1, np.int64)
    order[:len(valid)] = valid[np.argsort(inverse[valid], kind="stable")]
    offsets = np.full(capacity + 1, len(valid), np.int64)
    offsets[:kept + 1] = np.r_[0, np.cumsum(counts[:kept])]
    stats = np.array([kept, len(valid), len(coords) - kept, inside - len(valid)], np.int64)
    return out_coords, inverse, out_counts, order, offsets, stats


def check_bounded(points, grid, batch_size, capacity, batch=None, device="cpu"):
    pts = torch.as_tensor(points).to(device)
    b = None if batch is None else torch.as_tensor(batch).to(device)
    got = ops.pillar_index_bounded(pts, grid, batch_size, capacity, b)
    want = expected_bounded(points, grid, batch_size, capacity, batch)
    for name, g, w in zip(got._fields, got, want):
        np.testing.assert_array_equal(g.cpu().numpy(), w, err_msg=name)
    assert got.coords.dtype == torch.int32 and got.counts.dtype == torch.int32
    assert all(t.device == pts.device for t in got)
    return got


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("capacity", [0, 1, 700, 100_000])
def test_random_cloud_is_the_pillar_index_cut_at_the_capacity(rng, device, capacity):
    got = check_bounded(random_cloud(rng, 5000), GRID, 1, capacity, device=device)
    if capacity == 700:  # the case does overflow
        assert got.stats[2] > 0 and got.stats[3] > 0


@pytest.mark.parametrize("device", DEVICES)
def test_without_overflow_the_kept_part_equals_pillar_index(rng, device):
    points = torch.from_numpy(random_cloud(rng, 3000)).to(device)
    batch = torch.from_numpy(rng.integers(0, 3, len(points))).to(device)
    full = ops.pillar_index(points, GRID, batch)
    bounded = ops.pillar_index_bounded(points, GRID, 3, full.num_pillars + 10, batch)
    m, valid = full.num_pillars, full.order.shape[0]
    assert bounded.stats.tolist() == [m, valid, 0, 0]
    assert torch.equal(bounded.coords[:m], full.coords)
    assert torch.equal(bounded.inverse, full.inverse)
    assert torch.equal(bounded.counts[:m], full.counts)
    assert torch.equal(bounded.order[:valid], full.order)
    assert torch.equal(bounded.offsets[:m + 1], full.offsets)


@pytest.mark.parametrize("device", DEVICES)
def test_batch_indices_outside_the_batch_drop_their_points(rng, device):
    points = random_cloud(rng, 2000, max_range=19.0)
    batch = rng.integers(-2, 5, len(points))
    got = check_bounded(points, COARSE, 3, 60, batch, device)
    assert (got.inverse[torch.from_numpy((batch < 0) | (batch >= 3)).to(device)] == -1).all()


@pytest.mark.parametrize("device", DEVICES)
def test_empty_all_dropped_and_non_finite(rng, device):
    empty = check_bounded(np.zeros((0, 3), np.float32), GRID, 1, 4, device=device)
    assert empty.offsets.tolist() == [0] * 5 and empty.stats.tolist() == [0, 0, 0, 0]
    far = np.array([[100.0, 0.0, 0.0], [0.1, 0.0, 0.0], [5.0, 0.0, 9.0]], np.float32)
    assert check_bounded(far, GRID, 1, 4, device=device).inverse.tolist() == [-1, -1, -1]
    points = random_cloud(rng, 300, max_range=40.0)
    points[::7, 0] = np.nan
    points[1::7, 2] = np.inf
    check_bounded(points, GRID, 1, 50, device=device)


@pytest.mark.parametrize("device", DEVICES)
def test_non_contiguous_low_precision_and_float64(rng, device):
    wide = random_cloud(rng, 3000, num_extra=5)
    strided = torch.from_numpy(wide).t().contiguous().t()[:, :5]
    assert not strided.is_contiguous()
    check_bounded(strided, GRID, 1, 900, device=device)
    check_bounded(wide.astype(np.float64), GRID, 1, 900, device=device)
    half = torch.from_numpy(wide[:, :3]).to(torch.bfloat16)
    got = ops.pillar_index_bounded(half.to(device), GRID, 1, 900)
    want = ops.pillar_index_bounded(half.float().to(device), GRID, 1, 900)
    assert all(torch.equal(a, b) for a, b in zip(got, want))


@settings(max_examples=60, deadline=None, database=None)
@given(n=st.integers(0, 300), capacity=st.integers(0, 40), batch_size=st.integers(1, 3),
       seed=st.integers(0, 2**32 - 1), rows=st.integers(1, 9), cols=st.integers(1, 9))
def test_property_matches_the_reference(n, capacity, batch_size, seed, rows, cols):
    rng = np.random.default_rng(seed)
    grid = ops.PolarGrid(range_bounds=(0.0, 20.0), shape=(rows, cols))
    points = random_cloud(rng, n, max_range=24.0)
    points[rng.random(n) < 0.05, rng.integers(0, 3)] = rng.choice([np.nan, np.inf, -np.inf])
    batch = rng.integers(-1, batch_size + 1, n)
    check_bounded(points, grid, batch_size, capacity, batch)


def with_non_finite_extras(rng, n, num_extra, dtype):
    """A cloud [n, 3 + num_extra] in ``dtype`` with NaN, +inf and -inf scattered over every
    column (a few rows with several), and the reference input: every row that holds one made
    NaN (what dropping a non-finite point means)."""
    points = random_cloud(rng, n, max_range=60.0, num_extra=num_extra)
    for value in (np.nan, np.inf, -np.inf):
        hits = rng.random(points.shape) < 0.02
        points[hits] = value
    cast = torch.from_numpy(points).to(dtype)
    finite = torch.isfinite(cast).all(1, keepdim=True)
    return cast, cast.where(finite, float("nan"))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32, torch.float16, torch.bfloat16])
@pytest.mark.parametrize("num_extra", [0, 2, 5])
def test_drop_non_finite_drops_every_row_with_a_non_finite_value(rng, device, dtype, num_extra):
    points, dropped = with_non_finite_extras(rng, 4000, num_extra, dtype)
    strided = torch.cat((points, points), 1).to(device)[:, :points.shape[1]]
    for capacity in (0, 300, 5000):
        got = ops.pillar_index_bounded(strided, GRID, 1, capacity, drop_non_finite=True)
        want = ops.pillar_index_bounded(dropped.to(device), GRID, 1, capacity)
        assert all(torch.equal(a, b) for a, b in zip(got, want))
        # without the flag only x, y and z count
        plain = ops.pillar_index_bounded(strided, GRID, 1, capacity)
        xyz = ops.pillar_index_bounded(points[:, :3].to(device), GRID, 1, capacity)
        assert all(torch.equal(a, b) for a, b in zip(plain, xyz))
    if num_extra:  # rows whose only non-finite values lie past x, y, z are dropped too
        extras_bad = ~torch.isfinite(points[:, 3:]).all(1) & torch.isfinite(points[:, :3]).all(1)
        assert extras_bad.any() and (got.inverse.cpu()[extras_bad] == -1).all()


@settings(max_examples=40, deadline=None, database=None)
@given(n=st.integers(0, 300), capacity=st.integers(0, 40), num_extra=st.integers(0, 4),
       seed=st.integers(0, 2**32 - 1), rows=st.integers(1, 9), cols=st.integers(1, 9))
def test_property_drop_non_finite_equals_dropping_the_rows_first(n, capacity, num_extra, seed,
                                                                 rows, cols):
    rng = np.random.default_rng(seed)
    grid = ops.PolarGrid(range_bounds=(0.0, 20.0), shape=(rows, cols))
    points, dropped = with_non_finite_extras(rng, n, num_extra, torch.float32)
    batch = torch.from_numpy(rng.integers(-1, 3, n))
    got = ops.pillar_index_bounded(points, grid, 2, capacity, batch, drop_non_finite=True)
    want = expected_bounded(dropped.numpy(), grid, 2, capacity, batch.numpy())
    for name, g, w in zip(got._fields, got, want):
        np.testing.assert_array_equal(g.numpy(), w, err_msg=name)


def test_bad_input_raises_clear_errors():
    points = torch.zeros(4, 3)
    with pytest.raises(RuntimeError, match=r"max_pillars must be in \[0, 2\^31 - 1\]"):
        ops.pillar_index_bounded(points, GRID, 1, -1)
    with pytest.raises(RuntimeError, match="batch_size must be >= 1"):
        ops.pillar_index_bounded(points, GRID, 0, 8)
    with pytest.raises(RuntimeError, match=r"dense pillar table .* exceeds 2\^31 - 1 cells"):
        ops.pillar_index_bounded(points, ops.PolarGrid(shape=(2**16, 2**16)), 1, 8)
    with pytest.raises(RuntimeError, match="batch must have one entry per point"):
        ops.pillar_index_bounded(points, GRID, 1, 8, torch.tensor([0, 1]))
    with pytest.raises(RuntimeError, match="at least 3 columns"):
        ops.pillar_index_bounded(torch.zeros(4, 2), GRID, 1, 8)


@pytest.mark.parametrize("device", DEVICES)
def test_opcheck(rng, device):
    points = torch.from_numpy(random_cloud(rng, 500)).to(device)
    polar, low, high, shape, offset = GRID.schema_args()
    batch = torch.zeros(500, dtype=torch.long, device=device)
    for args in [(points, None, polar, low, high, shape, offset, 1, 300),
                 (points, batch, polar, low, high, shape, offset, 2, 10_000),
                 (points, None, polar, low, high, shape, offset, 1, 300, True)]:
        torch.library.opcheck(torch.ops.polarstream.pillar_index_bounded.default, args)


@requires_cuda
def test_cuda_never_synchronises(rng):
    points = torch.from_numpy(random_cloud(rng, 20000)).cuda()
    batch = torch.zeros(len(points), dtype=torch.long, device="cuda")
    ops.pillar_index_bounded(points, GRID, 1, 4000, batch)  # warm-up: workspace allocation
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        ops.pillar_index_bounded(points, GRID, 1, 4000, batch)
    finally:
        torch.cuda.set_sync_debug_mode("default")


@requires_cuda
def test_cuda_graph_replay_matches_eager(rng):
    points = torch.from_numpy(random_cloud(rng, 20000)).cuda()
    static = points.clone()
    ops.pillar_index_bounded(static, GRID, 1, 3000)
    torch.cuda.synchronize()
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        captured = ops.pillar_index_bounded(static, GRID, 1, 3000)
    for n in (20000, 20000):
        static.copy_(torch.from_numpy(random_cloud(rng, n)).cuda())
        graph.replay()
        eager = ops.pillar_index_bounded(static, GRID, 1, 3000)
        assert all(torch.equal(a, b) for a, b in zip(captured, eager))
