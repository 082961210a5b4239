"""The inference pillar net on the bounded pillar index: the canvas of the training form in eval
mode when nothing overflows, the first pillars' canvas when the capacity cuts, drops reported by
the stream, and no host synchronisation on CUDA."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from model_fixtures import lidar_points, random_eval_model
from devices import DEVICES, requires_cuda
from polarstream import ops
from polarstream.data.sectors import slice_points
from polarstream.models import small_config
from polarstream.models.inference import inference_model
from polarstream.models.pillars.pillar_canvas import drop_non_finite_points, pillar_capacity
from polarstream.streaming import StreamingRuntime

pytestmark = pytest.mark.usefixtures("one_thread")


def nets(config, dtype=torch.float64):
    """(eval-mode pillar net, its inference form) of a random model."""
    model = random_eval_model(config, dtype)
    return model.pillar_net, inference_model(model, dtype).pillar_net


def hostile_points(rng, n):
    """Lidar points with a few outside the grid, a few non-finite values and duplicates."""
    points = lidar_points(rng, n, max_range=70.0)
    if n:
        points[rng.random(n) < 0.05, rng.integers(0, 5)] = np.nan
        points[rng.random(n) < 0.02, 3] = np.inf
        points[rng.integers(0, n, n // 10)] = points[0]
    return torch.from_numpy(points).double()


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("n", [0, 1, 3000])
def test_canvas_equals_the_dynamic_pillar_net(rng, device, n):
    config = small_config(4)
    grid = config.sector_grid
    train_form, fast = (net.to(device) for net in nets(config))
    points = hostile_points(rng, n).to(device)
    with torch.no_grad():
        want, got = train_form(points, grid), fast(points, grid)
    assert got.index.capacity == pillar_capacity(n, grid, 1)
    assert torch.equal(got.index.inverse, want.index.inverse)
    kept = int(got.index.stats[0])
    assert kept == want.index.num_pillars and int(got.index.stats[2]) == 0
    torch.testing.assert_close(got.canvas, want.canvas, rtol=1e-12, atol=1e-12)


def test_batched_canvas_equals_the_dynamic_pillar_net(rng):
    config = small_config(1)
    train_form, fast = nets(config)
    points = hostile_points(rng, 4000)
    batch = torch.from_numpy(rng.integers(0, 3, 4000))
    with torch.no_grad():
        want = train_form(points, config.sector_grid, 3, batch)
        got = fast(points, config.sector_grid, 3, batch)
    torch.testing.assert_close(got.canvas, want.canvas, rtol=1e-12, atol=1e-12)


def test_capacity_keeps_the_first_pillars(rng):
    config = small_config(2)
    grid = config.sector_grid
    capacity = int(rng.integers(1, 200))
    config = replace(config, pillars=replace(config.pillars, max_pillars=capacity))
    train_form, fast = nets(config)
    points = hostile_points(rng, 3000)
    with torch.no_grad():
        got = fast(points, grid)
        full = train_form(points, grid)
        # the dynamic net on only the points of the first `capacity` pillars
        kept = (full.index.inverse >= 0) & (full.index.inverse < capacity)
        want = train_form(points[kept], grid)
    occupied = full.index.num_pillars
    stats = got.index.stats.tolist()
    dropped_points = int(((full.index.inverse >= capacity)).sum())
    assert stats == [min(capacity, occupied), int(kept.sum()), max(occupied - capacity, 0),
                     dropped_points]
    torch.testing.assert_close(got.canvas, want.canvas, rtol=1e-12, atol=1e-12)


def test_max_pillars_must_be_positive():
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="max_pillars"):
            replace(small_config().pillars, max_pillars=bad)


def stream_sweep(model, cloud, num_sectors, max_points=None):
    runtime = StreamingRuntime(model, max_points=max_points)
    for part in slice_points(cloud, num_sectors):
        runtime.process_sector(cloud[part.indices], part.sector, np.eye(4), indices=part.indices)
    return runtime.end_sweep()


def test_stream_reports_the_pillars_dropped_for_capacity(rng):
    config = small_config(4)
    cloud = lidar_points(rng, 4000)
    model = random_eval_model(config, torch.float32)
    assert stream_sweep(inference_model(model, torch.float32), cloud, 4).dropped == (0, 0)
    tight = replace(config, pillars=replace(config.pillars, max_pillars=50))
    tight_model = random_eval_model(tight, torch.float32)
    result = stream_sweep(inference_model(tight_model, torch.float32), cloud, 4)
    pillars, points = result.dropped
    assert pillars > 0 and points >= pillars
    assert len(result.labels) == len(cloud)  # dropped points still get a label
    # the static mode's deferred results: labels and drop counts read from their host copies
    static = stream_sweep(inference_model(tight_model, torch.float32), cloud, 4, len(cloud))
    assert static.dropped == result.dropped
    assert (static.labels == result.labels).float().mean() > 0.999


class CanvasOf(torch.nn.Module):
    def __init__(self, net, grid):
        super().__init__()
        self.net, self.grid = net, grid

    def forward(self, points):
        return self.net(points, self.grid).canvas


def test_exports_with_a_symbolic_point_count(rng):
    """The default capacity min(N, cells) stays symbolic: one export serves every point count,
    below and above the sector's cell count."""
    config = small_config(4)
    _, fast = nets(config, torch.float32)
    module = CanvasOf(fast, config.sector_grid).eval()
    cells = config.sector_grid.shape[0] * config.sector_grid.shape[1]
    example = torch.from_numpy(lidar_points(rng, cells // 2))
    exported = torch.export.export(module, (example,),
                                   dynamic_shapes={"points": {0: torch.export.Dim("n", min=2)}})
    for n in (cells // 3, 3 * cells):
        points = torch.from_numpy(lidar_points(rng, n))
        with torch.no_grad():
            assert torch.equal(exported.module()(points), module(points))


@requires_cuda
def test_inference_pillar_net_never_synchronises(rng):
    config = small_config(4)
    _, fast = nets(config, torch.float32)
    fast = fast.cuda()
    points = torch.from_numpy(lidar_points(rng, 30000)).cuda()
    with torch.no_grad():
        fast(points, config.sector_grid)
        torch.cuda.synchronize()
        torch.cuda.set_sync_debug_mode("error")
        try:
            fast(points, config.sector_grid)
        finally:
            torch.cuda.set_sync_debug_mode("default")


@requires_cuda
def test_inference_pillar_net_cpu_cuda_parity(rng):
    config = small_config(4)
    _, fast = nets(config, torch.float64)
    points = hostile_points(rng, 5000)
    with torch.no_grad():
        cpu = fast(points, config.sector_grid)
        gpu = fast.cuda()(points.cuda(), config.sector_grid)
    for name, a, b in zip(cpu.index._fields, cpu.index, gpu.index):
        assert torch.equal(a, b.cpu()), name
    torch.testing.assert_close(gpu.canvas.cpu(), cpu.canvas, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, torch.float32, torch.float64])
def test_points_with_a_non_finite_value_become_nan_rows(rng, device, dtype):
    values = rng.normal(0, 1e3, (400, 5))
    info = torch.finfo(dtype)
    specials = [np.nan, np.inf, -np.inf, info.max, -info.max, info.tiny, -0.0, 0.0]
    cells = rng.integers(0, values.size, 60)
    values.flat[cells] = rng.choice(specials, len(cells))
    points = torch.from_numpy(values).to(device=device, dtype=dtype)
    finite = torch.isfinite(points).all(1, keepdim=True)
    want = torch.where(finite, points, torch.full_like(points, float("nan")))
    got = drop_non_finite_points(points)
    assert got.dtype == dtype and torch.equal(got.isnan(), want.isnan())
    assert torch.equal(got.nan_to_num(), want.nan_to_num())
    assert got[~finite.squeeze(1)].isnan().all() and not got[finite.squeeze(1)].isnan().any()
