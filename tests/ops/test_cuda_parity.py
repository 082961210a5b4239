"""CPU and CUDA kernels give the same results on the same inputs (skipped without a GPU)."""

import pytest
import torch

from polarstream import ops
from pillar_reference import random_cloud
from devices import requires_cuda

pytestmark = requires_cuda

GRIDS = [ops.PAPER_POLAR_GRID, ops.PAPER_CARTESIAN_GRID, ops.PAPER_POLAR_GRID.sector(16, 9)]


@pytest.mark.parametrize("grid", GRIDS, ids=["polar", "cartesian", "sector"])
@pytest.mark.parametrize("n", [1, 1000, 400_000])
def test_pipeline_parity(rng, grid, n):
    points = torch.from_numpy(random_cloud(rng, n))
    batch = torch.from_numpy(rng.integers(0, 3, n))
    cpu = ops.pillar_index(points, grid, batch)
    gpu = ops.pillar_index(points.cuda(), grid, batch.cuda())
    for a, b in zip(cpu, gpu):
        assert torch.equal(a, b.cpu())
    feats = torch.randn(n, 64)
    seg_cpu = ops.PillarSegments(cpu.order, cpu.offsets)
    seg_gpu = ops.PillarSegments(gpu.order, gpu.offsets)
    out_cpu, arg_cpu = ops.dynamic_scatter(feats, cpu.inverse, cpu.num_pillars, segments=seg_cpu)
    out_gpu, arg_gpu = ops.dynamic_scatter(feats.cuda(), gpu.inverse, gpu.num_pillars,
                                           segments=seg_gpu)
    assert torch.equal(out_cpu, out_gpu.cpu()) and torch.equal(arg_cpu, arg_gpu.cpu())
    # Sums accumulate in the same order and type on both backends.
    sum_cpu = ops.dynamic_scatter(feats, cpu.inverse, cpu.num_pillars, "sum", segments=seg_cpu)
    sum_gpu = ops.dynamic_scatter(feats.cuda(), gpu.inverse, gpu.num_pillars, "sum",
                                  segments=seg_gpu)
    assert torch.equal(sum_cpu, sum_gpu.cpu())
    dec_cpu = ops.pillar_decorations(points, cpu, grid)
    dec_gpu = ops.pillar_decorations(points.cuda(), gpu, grid)
    torch.testing.assert_close(dec_cpu, dec_gpu.cpu(), rtol=1e-6, atol=1e-6)
    for channels_last in (False, True):
        canvas_cpu = ops.scatter_to_canvas(out_cpu, cpu.coords, 3, *grid.shape,
                                           channels_last=channels_last)
        canvas_gpu = ops.scatter_to_canvas(out_gpu, gpu.coords, 3, *grid.shape,
                                           channels_last=channels_last)
        assert torch.equal(canvas_cpu, canvas_gpu.cpu())


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, torch.float64])
def test_reduction_parity_in_every_dtype(rng, dtype):
    inverse = torch.from_numpy(rng.integers(-1, 500, 20000))
    feats = torch.randn(20000, 40).to(dtype)
    for reduce in ("max", "sum", "mean"):
        cpu = ops.dynamic_scatter(feats, inverse, 500, reduce)
        gpu = ops.dynamic_scatter(feats.cuda(), inverse.cuda(), 500, reduce)
        cpu, gpu = (cpu, gpu) if reduce == "max" else ((cpu,), (gpu,))
        for a, b in zip(cpu, gpu):
            assert torch.equal(a, b.cpu()), reduce


@pytest.mark.parametrize("dtype", [torch.float32, torch.float16, torch.bfloat16, torch.float64])
@pytest.mark.parametrize("channels", [1, 33, 64, 128, 130, 256, 300])
@pytest.mark.parametrize("misaligned", [False, True], ids=["aligned", "misaligned"])
def test_reduction_parity_at_every_vector_width(rng, dtype, channels, misaligned):
    """The warp reduction loads 1, 2 or 4 channels at once by the channels, the dtype and the
    rows' alignment: every choice agrees with the CPU bit for bit, NaN included."""
    n = 3000
    inverse = torch.from_numpy(rng.integers(-1, 200, n))
    values = torch.randn(n * channels + 1, dtype=torch.float64)
    values[torch.from_numpy(rng.integers(0, values.numel(), 20))] = float("nan")
    cpu_feats = values[:n * channels].reshape(n, channels).to(dtype)
    storage = torch.empty(n * channels + 1, dtype=dtype, device="cuda")
    gpu_feats = storage[int(misaligned):int(misaligned) + n * channels].view(n, channels)
    gpu_feats.copy_(cpu_feats)
    assert gpu_feats.is_contiguous()
    for reduce in ("max", "sum"):
        cpu = ops.dynamic_scatter(cpu_feats, inverse, 200, reduce)
        gpu = ops.dynamic_scatter(gpu_feats, inverse.cuda(), 200, reduce)
        cpu, gpu = (cpu, gpu) if reduce == "max" else ((cpu,), (gpu,))
        for a, b in zip(cpu, gpu):
            torch.testing.assert_close(b.cpu(), a, rtol=0, atol=0, equal_nan=True, msg=reduce)


def test_backward_parity(rng):
    points = torch.from_numpy(random_cloud(rng, 5000)).double()
    grid = ops.PAPER_POLAR_GRID
    grads = []
    for device in ("cpu", "cuda"):
        p = points.to(device, copy=True).requires_grad_()
        index = ops.pillar_index(p.detach(), grid)
        feats = ops.pillar_decorations(p, index, grid)
        pooled, _ = ops.dynamic_scatter(feats, index.inverse, index.num_pillars)
        mean = ops.dynamic_scatter(feats, index.inverse, index.num_pillars, "mean")
        canvas = ops.scatter_to_canvas(pooled * mean, index.coords, 1, *grid.shape)
        (canvas * torch.linspace(0, 1, canvas.numel(), device=device, dtype=canvas.dtype)
         .view_as(canvas)).sum().backward()
        grads.append(p.grad.cpu())
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-9, atol=1e-9)


def test_device_mix_is_rejected():
    points = torch.zeros(4, 3, device="cuda")
    with pytest.raises(RuntimeError, match="same device"):
        ops.pillar_index(points, ops.PAPER_POLAR_GRID, torch.zeros(4, dtype=torch.long))
    with pytest.raises(RuntimeError, match="same device"):
        ops.scatter_to_canvas(torch.zeros(2, 3, device="cuda"), torch.zeros(2, 3, dtype=torch.int32),
                              1, 4, 4)
