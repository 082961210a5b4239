"""pillar_decorations and scatter_to_canvas against NumPy references, gradients, bad input."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from polarstream import ops
from pillar_reference import random_cloud, reference_decorations
from devices import DEVICES

GRIDS = [ops.PAPER_POLAR_GRID, ops.PAPER_CARTESIAN_GRID, ops.PAPER_POLAR_GRID.sector(4, 3)]


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("grid", GRIDS, ids=["polar", "cartesian", "sector"])
@pytest.mark.parametrize("num_extra", [0, 2])
def test_decorations_match_reference(rng, device, grid, num_extra):
    points = torch.from_numpy(random_cloud(rng, 6000, num_extra)).double().to(device)
    index = ops.pillar_index(points, grid)
    got = ops.pillar_decorations(points, index, grid)
    want = reference_decorations(points.cpu().numpy(), index.inverse.cpu().numpy(),
                                 index.coords.cpu().numpy(), grid)
    assert got.shape == (6000, 14 + num_extra)
    np.testing.assert_allclose(got.cpu().numpy(), want, rtol=1e-9, atol=1e-9)
    assert (index.inverse == -1).any() and (got[index.inverse == -1, 5 + num_extra:] == 0).all()


def test_paper_layout_has_16_channels(rng):
    points = torch.from_numpy(random_cloud(rng, 100, num_extra=2))
    index = ops.pillar_index(points, ops.PAPER_POLAR_GRID)
    feats = ops.pillar_decorations(points, index, ops.PAPER_POLAR_GRID)
    assert feats.shape[1] == 16 == len(ops.RAW_CHANNELS) + 2 + len(ops.RELATIVE_CHANNELS)
    assert feats.dtype == torch.float32


@pytest.mark.parametrize("grid", GRIDS[:2], ids=["polar", "cartesian"])
def test_decorations_gradcheck(rng, grid):
    # A few tight clusters so that pillars hold several points.
    centres = rng.uniform(-30, 30, (5, 3)) * [1, 1, 0.05]
    points = np.concatenate([c + rng.normal(0, 0.02, (6, 3)) for c in centres])
    points = np.column_stack([points, rng.random((len(points), 2))])
    points = torch.from_numpy(points).requires_grad_()
    index = ops.pillar_index(points.detach(), grid)
    assert index.counts.max() > 1
    assert torch.autograd.gradcheck(lambda p: ops.pillar_decorations(p, index, grid), (points,))


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=25, deadline=None, database=None)
@given(n=st.integers(0, 400), num_rows=st.integers(0, 500), bounded=st.booleans(),
       dtype=st.sampled_from([torch.float64, torch.float32, torch.float16, torch.bfloat16]),
       seed=st.integers(0, 2**32 - 1))
def test_rows_equal_the_gathered_rows(device, n, num_rows, bounded, dtype, seed):
    """``rows`` (any point indices, repeats and any order) gives the full output's rows, bit for
    bit, for the exact and the bounded index (whose rows in pillar order the pillar net passes)."""
    rng = np.random.default_rng(seed)
    grid = ops.PAPER_POLAR_GRID.sector(4, 1)
    points = torch.from_numpy(random_cloud(rng, n, 2)).to(device=device, dtype=dtype)
    index = (ops.pillar_index_bounded(points, grid, 1, max(n // 2, 1)) if bounded
             else ops.pillar_index(points, grid))
    rows = torch.from_numpy(rng.integers(0, max(n, 1), num_rows if n else 0)).to(device)
    want = ops.pillar_decorations(points, index, grid).index_select(0, rows)
    got = ops.pillar_decorations(points, index, grid, rows=rows)
    assert got.shape == want.shape and got.dtype == dtype
    torch.testing.assert_close(got, want, rtol=0, atol=0, equal_nan=True)
    if bounded:  # the pillar net's rows: the kept points in pillar order, then padding rows
        order = index.order.clamp(min=0)
        torch.testing.assert_close(
            ops.pillar_decorations(points, index, grid, check=False, rows=order),
            ops.pillar_decorations(points, index, grid).index_select(0, order), rtol=0, atol=0,
            equal_nan=True)


def test_rows_gradient_and_bad_rows(rng):
    centres = rng.uniform(-30, 30, (4, 3)) * [1, 1, 0.05]
    points = np.concatenate([c + rng.normal(0, 0.02, (5, 3)) for c in centres])
    points = torch.from_numpy(np.column_stack([points, rng.random((len(points), 2))]))
    grid = ops.PAPER_POLAR_GRID
    index = ops.pillar_index(points, grid)
    rows = torch.from_numpy(rng.integers(0, len(points), 30))  # repeats: their gradients add
    leaf = points.clone().requires_grad_()
    assert torch.autograd.gradcheck(
        lambda p: ops.pillar_decorations(p, index, grid, rows=rows), (leaf,))
    weights = torch.from_numpy(rng.standard_normal((30, 16)))
    grads = []
    for fused in (True, False):
        x = points.clone().requires_grad_()
        out = (ops.pillar_decorations(x, index, grid, rows=rows) if fused
               else ops.pillar_decorations(x, index, grid).index_select(0, rows))
        out.mul(weights).sum().backward()
        grads.append(x.grad)
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-12, atol=1e-12)
    for bad, message in ((rows.int(), "rows must be Long"), (rows[None], "rows must have 1"),
                         (torch.tensor([0, len(points)]), r"rows must be point indices in \[0, 20\)"),
                         (torch.tensor([-1]), "got -1")):
        with pytest.raises(RuntimeError, match=message):
            ops.pillar_decorations(points, index, grid, rows=bad)
    # unchecked, an entry outside is clamped (never read out of bounds)
    clamped = ops.pillar_decorations(points, index, grid, check=False,
                                     rows=torch.tensor([-5, 3, 99]))
    full = ops.pillar_decorations(points, index, grid)
    torch.testing.assert_close(clamped, full[[0, 3, len(points) - 1]], rtol=0, atol=0)
    torch.library.opcheck(torch.ops.polarstream.pillar_decorations.default,
                          (leaf, index.inverse, index.coords, index.order, index.offsets,
                           *grid.schema_args(), True, rows))


def test_decorations_bad_input():
    points = torch.zeros(3, 5)
    index = ops.pillar_index(points, ops.PAPER_POLAR_GRID)
    with pytest.raises(RuntimeError, match="inverse must have one entry per point"):
        ops.pillar_decorations(points[:2], index, ops.PAPER_POLAR_GRID)
    bad = index._replace(inverse=torch.tensor([0, 0, 0]))
    with pytest.raises(RuntimeError, match="inverse must be -1 or in"):
        ops.pillar_decorations(points, bad, ops.PAPER_POLAR_GRID)


@pytest.mark.parametrize("device", DEVICES)
def test_empty_pillar_mean_is_zero(device):
    # Point 1 refers to pillar 1, which lists no point: its mean was NaN on the CPU, 0 on CUDA.
    grid = ops.PAPER_CARTESIAN_GRID
    points = torch.tensor([[1.0, 2.0, 0.5], [3.0, -4.0, -1.0]], dtype=torch.float64, device=device)
    index = ops.PillarIndex(coords=torch.tensor([[0, 1, 1], [0, 2, 2]], dtype=torch.int32),
                            inverse=torch.tensor([0, 1]), counts=torch.tensor([1, 0]),
                            order=torch.tensor([0]), offsets=torch.tensor([0, 1, 1]))
    index = ops.PillarIndex(*(t.to(device) for t in index))
    out = ops.pillar_decorations(points, index, grid)
    x, y, z = points[1].tolist()
    relative = out[1, 5:].tolist()
    assert [relative[k] for k in (0, 1, 2)] == [x, y, z]
    # CUDA's double hypot and atan2 are within 2 ulp, not correctly rounded as the CPU's are
    polar = [math.hypot(x, y), math.atan2(y, x)]
    assert [relative[5], relative[6]] == (polar if device == "cpu"
                                          else pytest.approx(polar, rel=1e-15, abs=0))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("channels_last", [False, True])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float16, torch.bfloat16, torch.float64])
def test_canvas_matches_reference(rng, device, channels_last, dtype):
    batch = rng.integers(0, 3, 8000)
    points = torch.from_numpy(random_cloud(rng, 8000))
    index = ops.pillar_index(points, ops.PAPER_POLAR_GRID, torch.from_numpy(batch))
    feats = torch.randn(index.num_pillars, 40, dtype=dtype)
    canvas = ops.scatter_to_canvas(feats.to(device), index.coords.to(device), 3, 512, 512,
                                   channels_last)
    want = np.zeros((3, 40, 512, 512))
    c = index.coords.long().numpy()
    want[c[:, 0], :, c[:, 1], c[:, 2]] = feats.double().numpy()
    np.testing.assert_array_equal(canvas.cpu().double().numpy(), want)
    assert canvas.is_contiguous(memory_format=torch.channels_last if channels_last
                                else torch.contiguous_format)


def test_canvas_gradcheck(rng):
    coords = torch.tensor([[0, 1, 2], [1, 0, 0], [0, 3, 1]], dtype=torch.int32)
    feats = torch.randn(3, 4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda f: ops.scatter_to_canvas(f, coords, 2, 4, 3), (feats,))


@pytest.mark.parametrize("device", DEVICES)
def test_canvas_bounds_are_checked_before_coords_are_narrowed(device):
    # int64 coords were cast to int32 first: 2^32 wrapped to 0 and landed in cell 0 silently.
    feats = torch.ones(1, 2, device=device)
    for bad in ([2**32, 0, 0], [0, 2**32 + 1, 0], [0, 0, -2**32 + 3], [0, 0, 2**63 - 1]):
        coords = torch.tensor([bad], device=device)
        with pytest.raises(RuntimeError, match=r"coords\[0\] = \(.*\) is outside the canvas"):
            ops.scatter_to_canvas(feats, coords, 1, 4, 4)


# Shifts that narrowing int64 coordinates to int32 would undo or fold back into the canvas.
SHIFTS = [2**31, -2**31, 2**32, -2**32, 3 * 2**32, 2**62, -2**62]


def maybe_outside(value, side):
    """Usually the in-canvas coordinate itself, else one outside [0, side)."""
    outside = [-1, side, -2**63, 2**63 - 1] + [value + shift for shift in SHIFTS]
    return st.integers(0, 9).flatmap(lambda k: st.just(value) if k < 7 else st.sampled_from(outside))


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=60, deadline=None, database=None)
@given(size=st.tuples(st.integers(1, 3), st.integers(1, 5), st.integers(1, 5)), data=st.data(),
       int32=st.booleans(), channels_last=st.booleans(), check=st.booleans())
def test_canvas_raises_iff_a_used_coordinate_is_outside(device, size, data, int32, channels_last,
                                                        check):
    """Checked: a row of batch -1 is skipped, any other row outside raises. Unchecked: every row
    outside is skipped."""
    cell = st.tuples(*[st.integers(0, side - 1) for side in size])
    cells = data.draw(st.lists(cell, max_size=4, unique=True))
    rows = [tuple(data.draw(maybe_outside(v, side)) for v, side in zip(c, size)) for c in cells]
    if int32:
        rows = [r for r in rows if all(-2**31 <= v < 2**31 for v in r)]
    coords = torch.tensor(rows, dtype=torch.int32 if int32 else torch.int64).reshape(-1, 3)
    feats = torch.randn(len(rows), 3, dtype=torch.float64)
    args = (feats.to(device), coords.to(device), *size, channels_last, check)
    inside = [all(0 <= v < side for v, side in zip(r, size)) for r in rows]
    if check and any(not ok and r[0] != -1 for r, ok in zip(rows, inside)):
        with pytest.raises(RuntimeError, match="is outside the canvas"):
            ops.scatter_to_canvas(*args)
        return
    want = np.zeros((size[0], 3, size[1], size[2]))
    for (b, row, col), f, ok in zip(rows, feats.numpy(), inside):
        if ok:
            want[b, :, row, col] = f
    np.testing.assert_array_equal(ops.scatter_to_canvas(*args).cpu().numpy(), want)


@pytest.mark.parametrize("device", DEVICES)
def test_canvas_bad_input(device):
    feats = torch.zeros(2, 3, device=device)
    coords = torch.tensor([[0, 0, 0], [0, 4, 0]], dtype=torch.int32, device=device)
    with pytest.raises(RuntimeError, match="outside the canvas"):
        ops.scatter_to_canvas(feats, coords, 1, 4, 4)
    with pytest.raises(RuntimeError, match=r"coords must have one row per pillar "
                       r"\(pillar_feats gives 1\), got 2 rows"):
        ops.scatter_to_canvas(feats[:1], coords, 1, 8, 8)
    with pytest.raises(RuntimeError, match=r"coords must be \[M, 3\]"):
        ops.scatter_to_canvas(feats, coords[:, :2], 1, 8, 8)
    empty = ops.scatter_to_canvas(feats[:0], coords[:0], 2, 3, 3)
    assert empty.shape == (2, 3, 3, 3) and empty.abs().sum() == 0
