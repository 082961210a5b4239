"""warped_rows against a float64 NumPy bilinear reference; identity, whole-row rotations, seam."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from hypothesis import assume, given, settings, strategies as st
from torch._prims_common import suggest_memory_format

from polarstream import ops
from devices import DEVICES, requires_cuda

SMALL_GRID = ops.PolarGrid(range_bounds=(0.3, 10.0), shape=(32, 24))
LAYER_GRID = ops.PAPER_POLAR_GRID.downsampled(8)  # 64 x 64, the last backbone block


def reference(prev, rows, ego, grid):
    """Absolute-coordinate bilinear sampling written independently of the kernel."""
    prev = np.asarray(prev, np.float64)
    b_n, c_n, h, w = prev.shape
    (r0, r1), (t0, t1) = grid.range_bounds, grid.azimuth_bounds
    dr, dth = (r1 - r0) / w, (t1 - t0) / h
    rr = np.mod(np.asarray(rows), h)[:, None].astype(np.float64)
    theta = t0 + grid.azimuth_offset + (rr + 0.5) * dth
    rho = r0 + (np.arange(w)[None, :] + 0.5) * dr
    out = np.zeros((b_n, c_n, len(rows), w))
    for b in range(b_n):
        dx, dy, yaw = np.asarray(ego[b], np.float64)
        x, y = rho * np.cos(theta), rho * np.sin(theta)
        xp = math.cos(yaw) * x - math.sin(yaw) * y + dx
        yp = math.sin(yaw) * x + math.cos(yaw) * y + dy
        delta = np.mod(np.arctan2(yp, xp) - theta + np.pi, 2 * np.pi) - np.pi
        u = rr + delta / dth                       # rows wrap with period h
        v = (np.hypot(xp, yp) - r0) / dr - 0.5
        i0, j0 = np.floor(u), np.floor(v)
        fu, fv = u - i0, v - j0
        for di, wu in ((0, 1 - fu), (1, fu)):
            for dj, wv in ((0, 1 - fv), (1, fv)):
                rows_ = np.mod(i0 + di, h).astype(int)
                cols = (j0 + dj).astype(int)
                inside = (cols >= 0) & (cols < w)
                vals = prev[b][:, rows_, np.clip(cols, 0, w - 1)] * inside
                out[b] += wu * wv * vals
    return out


def random_ego(batch, max_shift=1.5, max_yaw=0.2):
    ego = torch.empty(batch, 3, dtype=torch.float64)
    ego[:, :2].uniform_(-max_shift, max_shift)
    ego[:, 2].uniform_(-max_yaw, max_yaw)
    return ego


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_identity_returns_the_rows(seed, device, dtype):
    h = LAYER_GRID.shape[0]
    prev = torch.randn(2, 5, *LAYER_GRID.shape, dtype=dtype, device=device)
    rows = [h - 1, h, h + 1, 7, -1]  # taken modulo h
    out = ops.warped_rows(prev, rows, torch.zeros(2, 3, dtype=dtype, device=device), LAYER_GRID)
    assert torch.equal(out, prev[:, :, [h - 1, 0, 1, 7, h - 1]])


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("shift", [1, 3, -2, 30])  # |dyaw| < pi
def test_rotation_by_whole_rows_shifts_rows(seed, device, shift):
    grid = LAYER_GRID
    h = grid.shape[0]
    dth = grid.cell_size[1]
    prev = torch.randn(1, 4, *grid.shape, dtype=torch.float64, device=device)
    rows = torch.tensor([h - 2, h - 1, 0, 5], device=device)  # across the seam
    ego = torch.tensor([[0.0, 0.0, shift * dth]], dtype=torch.float64, device=device)
    out = ops.warped_rows(prev, rows, ego, grid)
    expected = prev[:, :, (rows + shift) % h]
    torch.testing.assert_close(out, expected, rtol=0, atol=1e-9)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("grid", [SMALL_GRID, LAYER_GRID, ops.PAPER_POLAR_GRID.sector(4, 1)],
                         ids=["small", "layer", "sector"])
def test_translation_and_rotation_match_numpy(seed, device, grid):
    prev = torch.randn(3, 4, *grid.shape, dtype=torch.float64)
    h = grid.shape[0]
    rows = torch.tensor([0, 1, h // 2, h - 1, h])
    ego = random_ego(3)
    ego[0, 2] = 0.0  # pure translation
    out = ops.warped_rows(prev.to(device), rows.to(device), ego.to(device), grid)
    np.testing.assert_allclose(out.cpu().numpy(), reference(prev, rows.numpy(), ego, grid),
                               rtol=0, atol=1e-9)


@pytest.mark.parametrize("device", DEVICES)
def test_float32_channels_last_and_zero_outside_range(seed, device):
    grid = SMALL_GRID
    prev = torch.randn(2, 6, *grid.shape, device=device).contiguous(memory_format=torch.channels_last)
    rows = torch.arange(grid.shape[0], device=device)
    ego = torch.tensor([[3.0, -2.0, 0.1], [-4.0, 0.5, -0.3]], device=device)
    out = ops.warped_rows(prev, rows, ego, grid)
    assert out.is_contiguous(memory_format=torch.channels_last)
    ref = reference(prev.cpu(), rows.cpu().numpy(), ego.cpu().double(), grid)
    np.testing.assert_allclose(out.cpu().numpy(), ref, rtol=1e-4, atol=1e-4)
    far = ops.warped_rows(prev, rows, torch.tensor([[50.0, 0, 0], [0, 80.0, 0]], device=device), grid)
    assert torch.count_nonzero(far) == 0


@pytest.mark.parametrize("device", DEVICES)
def test_edge_cases(device):
    grid = SMALL_GRID
    prev = torch.randn(2, 3, *grid.shape, device=device)
    empty_rows = ops.warped_rows(prev, [], torch.zeros(2, 3, device=device), grid)
    assert empty_rows.shape == (2, 3, 0, grid.shape[1])
    empty_batch = ops.warped_rows(prev[:0], [1, 2], torch.zeros(0, 3, device=device), grid)
    assert empty_batch.shape == (0, 3, 2, grid.shape[1])
    nan_ego = torch.tensor([[float("nan"), 0, 0], [0, 0, 0]], device=device)
    out = ops.warped_rows(prev, [3], nan_ego, grid)
    assert torch.isnan(out[0]).all() and torch.equal(out[1], prev[1, :, 3:4])


def test_gradcheck_and_opcheck(seed):
    grid = ops.PolarGrid(range_bounds=(0.3, 5.0), shape=(8, 6))
    prev = torch.randn(2, 3, 8, 6, dtype=torch.float64, requires_grad=True)
    rows = torch.tensor([7, 8, 2])
    ego = random_ego(2, 0.5, 0.3)
    assert torch.autograd.gradcheck(lambda m: ops.warped_rows(m, rows, ego, grid), (prev,))
    low, high = [0.3, grid.azimuth_bounds[0]], [5.0, grid.azimuth_bounds[1]]
    torch.library.opcheck(torch.ops.polarstream.warped_rows, (prev, rows, ego, low, high, 0.0))
    grad = torch.randn(2, 3, 3, 6, dtype=torch.float64)
    torch.library.opcheck(torch.ops.polarstream.warped_rows_backward,
                          (grad, rows, ego, low, high, 0.0, 8))


def test_compile_fullgraph(seed):
    grid = SMALL_GRID
    prev = torch.randn(1, 4, *grid.shape)
    rows, ego = torch.tensor([30, 31]), torch.tensor([[0.5, 0.2, 0.05]])
    fn = torch.compile(lambda m: ops.context_pad(m[:, :, :4], None, ops.warped_rows(m, rows, ego, grid), 2),
                       fullgraph=True)
    expected = ops.context_pad(prev[:, :, :4], None, ops.warped_rows(prev, rows, ego, grid), 2)
    torch.testing.assert_close(fn(prev), expected)


def test_bad_input_names_the_argument():
    grid = SMALL_GRID
    prev = torch.randn(1, 2, *grid.shape)
    with pytest.raises(RuntimeError, match="ego must be"):
        ops.warped_rows(prev, [0], torch.zeros(1, 2), grid)
    with pytest.raises(RuntimeError, match="rows must be int64 or int32"):
        ops.warped_rows(prev, torch.tensor([0.5]), torch.zeros(1, 3), grid)
    with pytest.raises(ValueError, match="grid.shape"):
        ops.warped_rows(prev[:, :, :5], [0], torch.zeros(1, 3), grid)
    with pytest.raises(TypeError, match="PolarGrid"):
        ops.warped_rows(prev, [0], torch.zeros(1, 3), ops.PAPER_CARTESIAN_GRID)


@requires_cuda
@pytest.mark.parametrize("dtype", [torch.float32, torch.float16, torch.bfloat16])
@pytest.mark.parametrize("channels_last", [False, True])
def test_cuda_matches_cpu(seed, dtype, channels_last):
    grid = LAYER_GRID
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    prev = torch.randn(2, 16, *grid.shape).to(dtype).contiguous(memory_format=fmt)
    rows, ego = torch.tensor([63, 64, 10]), random_ego(2)
    cpu = ops.warped_rows(prev, rows, ego, grid)
    gpu = ops.warped_rows(prev.cuda(), rows.cuda(), ego.cuda(), grid)
    tol = 1e-4 if dtype == torch.float32 else 2e-2
    torch.testing.assert_close(gpu.cpu(), cpu, rtol=tol, atol=tol)
    prev64 = prev.double().requires_grad_(True)
    grad = torch.randn_like(cpu, dtype=torch.float64)
    (g_cpu,) = torch.autograd.grad(ops.warped_rows(prev64, rows, ego, grid), prev64, grad)
    p_gpu = prev64.detach().cuda().requires_grad_(True)
    (g_gpu,) = torch.autograd.grad(ops.warped_rows(p_gpu, rows.cuda(), ego.cuda(), grid), p_gpu, grad.cuda())
    torch.testing.assert_close(g_gpu.cpu(), g_cpu, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("device", DEVICES)
def test_deterministic_mode_refuses_only_the_cuda_backward(seed, device):
    """The CUDA backward adds with atomics in no fixed order: under
    torch.use_deterministic_algorithms it raises; the CPU backward is deterministic and runs."""
    grid = ops.PolarGrid(range_bounds=(0.3, 5.0), shape=(8, 6))
    prev = torch.randn(2, 3, 8, 6, dtype=torch.float64, device=device, requires_grad=True)
    rows = torch.tensor([7, 8, 2], device=device)
    ego = random_ego(2, 0.5, 0.3).to(device)
    out = ops.warped_rows(prev, rows, ego, grid)
    previous = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True)
    try:
        if device == "cuda":
            with pytest.raises(RuntimeError, match="warped_rows_backward"):
                out.sum().backward()
        else:
            out.sum().backward()
            first = prev.grad.clone()
            prev.grad = None
            ops.warped_rows(prev, rows, ego, grid).sum().backward()
            assert torch.equal(prev.grad, first)
    finally:
        torch.use_deterministic_algorithms(previous)


# Property tests: random grids, rows, motions, dtypes and layouts against `reference`.

LAYOUTS = ["contiguous", "channels_last", "strided", "offset"]


def arrange(t, layout):
    """t with the same values in the given memory layout (views where the layout needs one)."""
    if layout == "channels_last":
        return t.contiguous(memory_format=torch.channels_last)
    if layout == "strided":
        big = t.new_zeros(*t.shape[:3], 2 * t.shape[3])
        big[..., 1::2] = t
        return big[..., 1::2]
    if layout == "offset":
        flat = t.new_zeros(t.numel() + 1)
        flat[1:] = t.reshape(-1)
        return flat[1:].view(t.shape)
    return t.contiguous()


def moved_centres(rows, ego, grid):
    """(|p'|, azimuth change, rho) of every current cell centre [B, R, W], in float64."""
    h, w = grid.shape
    (r0, r1), (t0, t1) = grid.range_bounds, grid.azimuth_bounds
    theta = t0 + grid.azimuth_offset + (np.mod(np.asarray(rows, np.int64), h)[:, None] + 0.5) * (t1 - t0) / h
    rho = r0 + (np.arange(w)[None, :] + 0.5) * (r1 - r0) / w
    ego = np.asarray(ego, np.float64)[:, :, None, None]
    dx, dy, yaw = ego[:, 0], ego[:, 1], ego[:, 2]
    xp = np.cos(yaw) * rho * np.cos(theta) - np.sin(yaw) * rho * np.sin(theta) + dx
    yp = np.sin(yaw) * rho * np.cos(theta) + np.cos(yaw) * rho * np.sin(theta) + dy
    delta = np.mod(np.arctan2(yp, xp) - theta + np.pi, 2 * np.pi) - np.pi
    return np.hypot(xp, yp), delta, np.broadcast_to(rho, xp.shape)


def polar_grids():
    """Small polar grids: full sweeps, sectors and offsets, any range bounds."""
    full = st.just((-3.1488, 3.1488))
    sector = st.tuples(st.floats(-3.2, 3.2), st.floats(0.05, 6.4)).map(lambda a: (a[0], a[0] + a[1]))
    return st.builds(lambda h, w, r0, span, az, offset: ops.PolarGrid(
        range_bounds=(r0, r0 + span), azimuth_bounds=az, shape=(h, w), azimuth_offset=offset),
        st.integers(1, 10), st.integers(1, 8), st.one_of(st.just(0.0), st.floats(0.0, 5.0)),
        st.floats(0.5, 40.0), st.one_of(full, sector), st.one_of(st.just(0.0), st.floats(-3.2, 3.2)))


ROW = st.one_of(st.integers(-40, 40), st.sampled_from([-2**63, 2**63 - 1, -2**31, 2**31 - 1]))
MOTION = st.tuples(st.floats(-4, 4), st.floats(-4, 4), st.floats(-math.pi, math.pi))


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=80, deadline=None, database=None)
@given(grid=polar_grids(), batch=st.integers(0, 3), channels=st.sampled_from([1, 2, 3, 8, 11]),
       rows=st.lists(ROW, max_size=6), rows_as=st.sampled_from(["list", "int64", "int32"]),
       dtype=st.sampled_from([torch.float32, torch.float64]), layout=st.sampled_from(LAYOUTS),
       data=st.data())
def test_random_motions_match_numpy(device, grid, batch, channels, rows, rows_as, dtype, layout,
                                    data):
    """Bilinear samples of the warped cell centres equal the float64 reference."""
    ego = np.array(data.draw(st.lists(MOTION, min_size=batch, max_size=batch)), np.float64).reshape(batch, 3)
    ego = torch.from_numpy(ego).to(dtype).double().numpy()  # the motion the kernel sees
    if rows_as == "int32":
        rows = [r for r in rows if -2**31 <= r < 2**31]
    if batch and rows:
        # Samples whose azimuth change is within rounding of +-pi, or that land within rounding of
        # the origin, may jump between two rows in either precision: not compared.
        radius, delta, rho = moved_centres(rows, ego, grid)
        margin = 1e-9 if dtype == torch.float64 else 1e-4
        assume(np.all(np.abs(np.abs(delta) - np.pi) > margin))
        assume(np.all(radius > margin * 100 * (rho + np.abs(ego[:, :2]).sum(1)[:, None, None])))
    seed = data.draw(st.integers(0, 2**32 - 1))
    prev = torch.randn(batch, channels, *grid.shape, generator=torch.Generator().manual_seed(seed),
                       dtype=torch.float64)
    prev_d = arrange(prev.to(dtype).to(device), layout)
    rows_arg = rows if rows_as == "list" else torch.tensor(
        rows, dtype=torch.int64 if rows_as == "int64" else torch.int32, device=device)
    out = ops.warped_rows(prev_d, rows_arg, torch.from_numpy(ego).to(dtype).to(device), grid)
    assert out.shape == (batch, channels, len(rows), grid.shape[1]) and out.dtype == dtype
    assert out.is_contiguous(memory_format=suggest_memory_format(prev_d))
    want = reference(prev.to(dtype).double(), np.array(rows, np.int64), ego, grid)
    tol = 1e-9 if dtype == torch.float64 else 2e-3
    np.testing.assert_allclose(out.cpu().double().numpy(), want, rtol=0, atol=tol)


SPECIAL = [math.nan, math.inf, -math.inf, -0.0]


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=60, deadline=None, database=None)
@given(grid=polar_grids(), batch=st.integers(1, 3), rows=st.lists(ROW, min_size=1, max_size=5),
       dtype=st.sampled_from([torch.float32, torch.float64, torch.float16, torch.bfloat16]),
       layout=st.sampled_from(LAYOUTS), zero=st.sampled_from([0.0, -0.0]), data=st.data())
def test_identity_motion_passes_special_values(device, grid, batch, rows, dtype, layout, zero, data):
    """Zero motion samples each cell exactly at its centre: the value itself, NaN where a tap of
    weight zero holds a non-finite value (0 * inf), and NaN everywhere for a non-finite motion."""
    h, w = grid.shape
    seed = data.draw(st.integers(0, 2**32 - 1))
    gen = torch.Generator().manual_seed(seed)
    prev = torch.randn(batch, 2, h, w, generator=gen).to(dtype)
    special = torch.tensor(SPECIAL, dtype=dtype)[torch.randint(0, 4, prev.shape, generator=gen)]
    prev = torch.where(torch.rand(prev.shape, generator=gen) < 0.2, special, prev)
    ego = torch.full((batch, 3), zero, dtype=dtype if dtype == torch.float64 else torch.float32)
    bad = data.draw(st.lists(st.booleans(), min_size=batch, max_size=batch))
    for b, is_bad in enumerate(bad):
        if is_bad:
            ego[b, data.draw(st.integers(0, 2))] = data.draw(st.sampled_from([math.nan, math.inf, -math.inf]))
    out = ops.warped_rows(arrange(prev.to(device), layout), rows, ego.to(device), grid)
    r = torch.tensor(rows).remainder(h)
    at = prev[:, :, r]                                   # the taps of weight 1 and 0
    below = prev[:, :, (r + 1) % h]
    right = F.pad(at, (0, 1))[..., 1:]                   # column W reads zero
    right_below = F.pad(below, (0, 1))[..., 1:]
    zero_weight_ok = torch.isfinite(below) & torch.isfinite(right) & torch.isfinite(right_below)
    want = torch.where(zero_weight_ok, at, torch.full_like(at, math.nan))
    want[torch.tensor(bad)] = math.nan
    torch.testing.assert_close(out.cpu(), want, rtol=0, atol=0, equal_nan=True)


WARP_DEFECTS = {  # defect: (exception, message pattern)
    "ego_batch": (RuntimeError, "ego must be"), "ego_columns": (RuntimeError, "ego must be"),
    "ego_dims": (RuntimeError, "ego must have 2 dimensions"),
    "ego_integer": (RuntimeError, "ego must be a floating point"),
    "rows_float": (RuntimeError, "rows must be int64 or int32"),
    "rows_dims": (RuntimeError, "rows must have 1 dimensions"),
    "map_dims": (ValueError, "prev_map must be"), "map_shape": (ValueError, "grid.shape"),
    "map_integer": (RuntimeError, "prev_map must be a floating point"),
    "not_polar": (TypeError, "PolarGrid"),
    "bounds_order": (RuntimeError, "high > low"), "bounds_nan": (RuntimeError, "high > low"),
    "bounds_inf": (RuntimeError, "bounds must be finite"),
    "offset": (RuntimeError, "azimuth_offset must be finite"),
    "tiny_azimuth_cells": (RuntimeError, "azimuth cell size .* is too small"),
    "tiny_range_cells": (RuntimeError, "range cell size .* must be positive"),
}


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=80, deadline=None, database=None)
@given(defect=st.sampled_from(sorted(WARP_DEFECTS)), shape=st.tuples(st.integers(1, 3), st.integers(1, 3),
       st.integers(1, 6), st.integers(1, 6)), backward=st.booleans(), data=st.data())
def test_hostile_arguments_raise_a_clear_error(device, defect, shape, backward, data):
    """A malformed argument of the op or of its backward raises naming it, never a crash."""
    b, c, h, w = shape
    grid = ops.PolarGrid(range_bounds=(0.3, 10.0), shape=(h, w))
    prev = torch.randn(b, c, h, w, device=device)
    rows = torch.tensor([0, h], device=device)
    ego = torch.zeros(b, 3, device=device)
    if defect == "ego_batch":
        ego = torch.zeros(data.draw(st.integers(0, 4).filter(lambda v: v != b)), 3, device=device)
    elif defect == "ego_columns":
        ego = torch.zeros(b, data.draw(st.sampled_from([0, 2, 4])), device=device)
    elif defect == "ego_dims":
        ego = torch.zeros(3 * b, device=device)
    elif defect == "ego_integer":
        ego = ego.long()
    elif defect == "rows_float":
        rows = rows.to(data.draw(st.sampled_from([torch.float32, torch.float64, torch.int16, torch.bool])))
    elif defect == "rows_dims":
        rows = rows.view(1, 2)
    elif defect == "map_dims":
        prev = prev[0]
    elif defect == "map_shape":
        prev = torch.randn(b, c, h + data.draw(st.sampled_from([-1, 1])), w, device=device)
    elif defect == "map_integer":
        prev = prev.long()
    elif defect == "not_polar":
        grid = ops.CartesianGrid(shape=(h, w))
    elif defect == "offset":
        grid = replace(grid, azimuth_offset=data.draw(st.sampled_from([math.nan, math.inf, -math.inf])))
    elif defect == "tiny_azimuth_cells":
        grid = replace(grid, azimuth_bounds=(0.0, data.draw(st.floats(1e-300, 1e-19))))
    elif defect == "tiny_range_cells":
        grid = replace(grid, range_bounds=(0.0, data.draw(st.floats(5e-324, 1e-46))))
    else:  # the bounds
        axis, side = data.draw(st.sampled_from(["range_bounds", "azimuth_bounds"])), data.draw(st.integers(0, 1))
        bounds = list(getattr(grid, axis))
        if defect == "bounds_order":
            bounds[side] = bounds[1 - side]
        else:
            bounds[side] = math.nan if defect == "bounds_nan" else (-math.inf, math.inf)[side]
        grid = replace(grid, **{axis: tuple(bounds)})
    error, pattern = WARP_DEFECTS[defect]
    if backward and error is RuntimeError and not defect.startswith("map"):
        # The backward op alone, with a gradient that fits rows and the map.
        low, high = [grid.range_bounds[0], grid.azimuth_bounds[0]], [grid.range_bounds[1], grid.azimuth_bounds[1]]
        grad = torch.randn(b, c, rows.shape[-1], w, device=device)
        with pytest.raises(error, match=pattern):
            torch.ops.polarstream.warped_rows_backward(grad, rows, ego, low, high,
                                                       grid.azimuth_offset, h)
        return
    with pytest.raises(error, match=pattern):
        ops.warped_rows(prev, rows, ego, grid)
