"""warped_rows against a float64 NumPy bilinear reference; identity, whole-row rotations, seam."""

import math

import numpy as np
import pytest
import torch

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
