"""STROBE's sweep memory: the bilinear read of the stored maps (checked sample by sample), what
each sector reads (checked against a direct computation and an independent grid_sample
reference, with ego motion and missing sectors), the previous sweep's effect, gradients."""

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from devices import DEVICES
from model_fixtures import canonical_sectors, lidar_points
from polarstream.data.sectors import sector_of, sector_width, slice_points
from polarstream.models import MemoryMode, PolarStreamModel, small_cartesian_config
from polarstream.models.backbone import SweepMemoryState, ZeroPadding
from polarstream.models.registry import memory_state
from polarstream.models.backbone.memory import block_stride
from polarstream.models.backbone.sweep_memory import SNAP, bilinear_from_slots
from polarstream.models.geometry import grid_at_stride
from polarstream.streaming import StreamingRuntime

pytestmark = pytest.mark.usefixtures("one_thread")


def strobe(num_sectors):
    return PolarStreamModel(small_cartesian_config(num_sectors, MemoryMode.SWEEP_MEMORY)).eval()


class Capture:
    """Forward hooks on the fusion convs: per call, the memory read and the fused output."""

    def __init__(self, model):
        self.blocks = model.backbone.fusion.blocks
        self.reads, self.fused = [], []
        for module in model.backbone.fusion.fuse:
            module.register_forward_pre_hook(self._read)
            module.register_forward_hook(self._fused)

    def _read(self, module, inputs):
        joint = inputs[0]
        self.reads.append(joint[:, joint.shape[1] // 2:].clone())

    def _fused(self, module, inputs, output):
        self.fused.append(output.clone())

    def take(self):
        """``{block: tensor}`` of the last sector for reads and fused outputs."""
        k = len(self.blocks)
        reads, fused = self.reads[-k:], self.fused[-k:]
        self.reads, self.fused = [], []
        return dict(zip(self.blocks, reads)), dict(zip(self.blocks, fused))


def stream_sweep(model, capture, sectors, state, ego, skip=()):
    reads, fused = {}, {}
    with torch.no_grad():
        for index, points in enumerate(sectors):
            if index in skip:
                continue
            state.begin_sector(index, ego)
            model(points, memory=state)
            reads[index], fused[index] = capture.take()
    state.end_sweep()
    return reads, fused


def test_full_sweep_identical_sweeps_read_the_direct_computation_exactly(rng):
    model = strobe(1)
    capture = Capture(model)
    points = canonical_sectors(lidar_points(rng, 6000), 1)
    with torch.no_grad():
        model(points[0])  # the direct computation: no memory
    _, direct = capture.take()
    state = memory_state(model.config)
    first_reads, first = stream_sweep(model, capture, points, state, None)
    reads, second = stream_sweep(model, capture, points, state,
                                 torch.zeros(1, 3, dtype=torch.float64))
    for block in model.backbone.fusion.blocks:
        assert torch.count_nonzero(first_reads[0][block]) == 0
        assert torch.equal(first[0][block], direct[block])
        assert torch.equal(reads[0][block], direct[block])
        assert not torch.equal(second[0][block], first[0][block])  # the memory makes a difference


def rotated(x, y, angle):
    return x * math.cos(angle) - y * math.sin(angle), x * math.sin(angle) + y * math.cos(angle)


def read_sources(grid, sector, num_sectors, ego):
    """Per cell of ``sector``'s map (numpy, [h, w]): the sweep it reads (0: this one, 1: the
    previous), the sector it reads, and the point in that sweep's frame (x, y)."""
    rows, cols = grid.shape
    dx, dy = grid.cell_size
    gx, gy = np.meshgrid(grid.x_bounds[0] + (np.arange(cols) + 0.5) * dx,
                         grid.y_bounds[0] + (np.arange(rows) + 0.5) * dy)
    px, py = rotated(gx, gy, sector * sector_width(num_sectors))
    owner = sector_of(np.arctan2(py, px), num_sectors)
    mx, my = rotated(px, py, ego[2])
    mx, my = mx + ego[0], my + ego[1]
    this_sweep = owner < sector
    source = np.where(this_sweep, owner, sector_of(np.arctan2(my, mx), num_sectors))
    return (np.where(this_sweep, 0, 1), source, np.where(this_sweep, px, mx),
            np.where(this_sweep, py, my))


def reference_read(grid, sector, num_sectors, ego, current, previous):
    """Independent reference of the read of ``sector`` ``[C, h, w]`` (float64): grid_sample
    (bilinear, zeros outside) of ``current[j]`` / ``previous[j]`` ``[C, h, w]`` (None: zeros) at
    the points of :func:`read_sources` in sector j's canonical frame."""
    rows, cols = grid.shape
    dx, dy = grid.cell_size
    sweep, source, x, y = read_sources(grid, sector, num_sectors, ego)
    out = np.zeros((previous[0].shape[0], rows, cols))
    for index, maps in enumerate((current, previous)):
        for j, source_map in enumerate(maps):
            cells = (sweep == index) & (source == j)
            if source_map is None or not cells.any():
                continue
            lx, ly = rotated(x[cells], y[cells], -j * sector_width(num_sectors))
            u = (lx - grid.x_bounds[0]) / dx / cols * 2 - 1
            v = (ly - grid.y_bounds[0]) / dy / rows * 2 - 1
            where = torch.from_numpy(np.stack([u, v], -1)).view(1, 1, -1, 2)
            sampled = F.grid_sample(source_map.double()[None], where, mode="bilinear",
                                    padding_mode="zeros", align_corners=False)
            out[:, cells] = sampled[0, :, 0].numpy()
    return out


@pytest.mark.parametrize("num_sectors", [4, 8])
@pytest.mark.parametrize("moving", [False, True])
@pytest.mark.parametrize("missing", [False, True])
def test_sectors_read_their_wedge_exactly_and_the_rest_like_the_reference(rng, num_sectors, moving,
                                                                          missing):
    model = strobe(num_sectors)
    capture = Capture(model)
    state = memory_state(model.config)
    sectors = canonical_sectors(lidar_points(rng, 8000), num_sectors)
    ego = (rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-0.1, 0.1)) if moving else (0, 0, 0)
    skip_first, skip_second = ((1,), (2, num_sectors - 1)) if missing else ((), ())
    _, first = stream_sweep(model, capture, sectors, state, None, skip_first)
    reads, second = stream_sweep(model, capture, sectors, state,
                                 torch.tensor([ego], dtype=torch.float64), skip_second)
    seen = set()
    for sector in reads:
        for block in model.backbone.fusion.blocks:
            grid = grid_at_stride(model.config.sector_grid, block_stride(block))
            expected = reference_read(grid, sector, num_sectors, ego,
                                      [second[j][block][0] if j in second else None
                                       for j in range(sector)],
                                      [first[j][block][0] if j in first else None
                                       for j in range(num_sectors)])
            sweep, owner, _, _ = read_sources(grid, sector, num_sectors, ego)
            got = reads[sector][block][0]
            np.testing.assert_allclose(got.double().numpy(), expected, rtol=1e-5, atol=1e-5)
            own = torch.from_numpy((sweep == 1) & (owner == sector))
            if not moving and sector in first:  # its own wedge: the previous sweep's map exactly
                assert own.float().mean() > 0.3
                assert torch.equal(got[:, own], first[sector][block][0][:, own])
            seen |= {(int(s), int(o) - sector) for s, o in zip(sweep.ravel(), owner.ravel())}
    # this sweep's preceding sector, the previous sweep's same and other sectors
    assert {(0, -1), (1, 0)} <= seen and any(s == 1 and k != 0 for s, k in seen)


def reference_taps(x, y, rows, cols):
    """The bilinear taps ``[(row, col, weight)]`` inside a ``rows x cols`` map of the sample at
    column x, row y (within SNAP of a cell centre: snapped to it), in the order (0, 0), (0, 1),
    (1, 0), (1, 1) (row, column offsets)."""
    x = np.round(x) if abs(x - np.round(x)) < SNAP else x
    y = np.round(y) if abs(y - np.round(y)) < SNAP else y
    c0, r0 = int(np.floor(x)), int(np.floor(y))
    ax, ay = x - c0, y - r0
    taps = ((r0, c0, (1 - ax) * (1 - ay)), (r0, c0 + 1, ax * (1 - ay)),
            (r0 + 1, c0, (1 - ax) * ay), (r0 + 1, c0 + 1, ax * ay))
    return [(r, c, w) for r, c, w in taps if 0 <= r < rows and 0 <= c < cols]


@pytest.mark.parametrize("device", DEVICES)
def test_the_read_of_several_slots_equals_the_sample_by_sample_reference(rng, device):
    batch, channels, rows, cols, samples = 2, 3, 5, 7, 400
    present = [True, False, True, True, False, True]
    maps = [torch.from_numpy(rng.normal(size=(batch, channels, rows, cols))).to(device)
            .requires_grad_() if p else None for p in present]
    slot = rng.integers(0, len(maps), (batch, samples))
    u = rng.uniform(-1.5, cols + 0.5, (batch, samples))
    v = rng.uniform(-1.5, rows + 0.5, (batch, samples))
    on_centres = rng.random((batch, samples)) < 0.3  # exactly on, or within SNAP of, a centre
    count = on_centres.sum()
    u[on_centres] = rng.integers(-1, cols + 1, count) + rng.uniform(-0.9, 0.9, count) * SNAP
    v[on_centres] = rng.integers(-1, rows + 1, count)
    like = torch.zeros(batch, channels, rows, cols, dtype=torch.float64, device=device)
    got = bilinear_from_slots(maps, torch.from_numpy(slot).to(device),
                              torch.from_numpy(u).to(device), torch.from_numpy(v).to(device), like)
    assert got.shape == (batch, channels, samples) and got.dtype == torch.float64
    g = rng.normal(size=got.shape)
    (got * torch.from_numpy(g).to(device)).sum().backward()
    values = [None if m is None else m.detach().cpu().numpy() for m in maps]
    expected = np.zeros((batch, channels, samples))
    gradients = [np.zeros((batch, channels, rows, cols)) for _ in maps]
    for b, k in np.ndindex(batch, samples):
        source = values[slot[b, k]]
        if source is None:  # a slot with no map reads zeros
            continue
        for r, c, weight in reference_taps(u[b, k], v[b, k], rows, cols):
            expected[b, :, k] = expected[b, :, k] + source[b, :, r, c] * weight
            gradients[slot[b, k]][b, :, r, c] += g[b, :, k] * weight
    assert np.array_equal(got.detach().cpu().numpy(), expected)  # bit for bit
    assert np.count_nonzero(expected) > expected.size // 5  # not a read of zeros
    for source, gradient in zip(maps, gradients):
        if source is not None:  # gradients reach every map read
            np.testing.assert_allclose(source.grad.cpu().numpy(), gradient, rtol=1e-12,
                                       atol=1e-12)


def test_the_read_rejects_maps_of_another_shape():
    like = torch.zeros(1, 2, 3, 4)
    index = torch.zeros(1, 5, dtype=torch.long)
    with pytest.raises(ValueError, match="memory map"):
        bilinear_from_slots([None, torch.zeros(1, 2, 4, 3)], index, index.double(),
                            index.double(), like)


def test_missing_sectors_read_zeros_and_a_previous_sweep_changes_the_outputs(rng):
    num_sectors = 4
    model = strobe(num_sectors)
    capture = Capture(model)
    state = memory_state(model.config)
    sectors = canonical_sectors(lidar_points(rng, 6000), num_sectors)
    zero = torch.zeros(1, 3, dtype=torch.float64)
    stream_sweep(model, capture, sectors, state, None, skip=(2,))
    reads, _ = stream_sweep(model, capture, sectors, state, zero, skip=(1,))
    for block in model.backbone.fusion.blocks:
        grid = grid_at_stride(model.config.sector_grid, block_stride(block))
        sweep, owner, _, _ = read_sources(grid, 2, num_sectors, (0, 0, 0))
        own, preceding = (sweep == 1) & (owner == 2), (sweep == 0) & (owner == 1)
        assert own.any() and preceding.any()
        read = reads[2][block][0]
        assert torch.count_nonzero(read[:, torch.from_numpy(own)]) == 0  # missing last sweep
        assert torch.count_nonzero(read[:, torch.from_numpy(preceding)]) == 0  # missing now
        assert torch.count_nonzero(reads[3][block]) > 0  # sector 3 arrived both times
    # through the runtime: the same sweep after a previous sweep vs. as a stream's first
    runtime = StreamingRuntime(model)
    cloud = lidar_points(rng, 6000)

    def sweep_result():
        for part in slice_points(cloud, num_sectors):
            runtime.process_sector(cloud[part.indices], part.sector, np.eye(4),
                                   indices=part.indices)
        return runtime.end_sweep()

    alone = sweep_result()
    assert runtime.memory.nbytes() > 0
    after = sweep_result()
    assert not torch.equal(alone.detections.scores, after.detections.scores)
    runtime.reset()
    assert runtime.memory.nbytes() == 0
    assert torch.equal(sweep_result().detections.scores, alone.detections.scores)


def test_gradients_reach_the_preceding_sectors_of_the_sweep(seed):
    model = PolarStreamModel(small_cartesian_config(2, MemoryMode.SWEEP_MEMORY)).train()
    rows, cols = model.config.sector_grid.shape
    canvases = [torch.randn(2, 16, rows, cols, requires_grad=True) for _ in range(2)]
    state = memory_state(model.config)
    for index, canvas in enumerate(canvases):
        state.begin_sector(index, torch.zeros(2, 3, dtype=torch.float64))
        features = model.backbone(canvas, ZeroPadding(), state)
    features.square().mean().backward()
    assert canvases[0].grad is not None and canvases[0].grad.abs().sum() > 0


def test_state_checks_its_use():
    state = SweepMemoryState({0: grid_at_stride(small_cartesian_config(4).sector_grid, 2)}, 4)
    like = torch.zeros(1, 16, *state.block_grids[0].shape)
    with pytest.raises(RuntimeError, match="begin_sector"):
        state.read(0, like)
    state.begin_sector(2, torch.zeros(1, 3))
    with pytest.raises(ValueError, match="increase"):
        state.begin_sector(1, None)
    with pytest.raises(ValueError, match="match"):
        state.read(0, torch.zeros(1, 16, 3, 3))
    state.begin_sector(3, torch.zeros(2, 2))
    with pytest.raises(ValueError, match="ego"):
        state.read(0, like)
