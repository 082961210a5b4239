"""Cartesian-pillar baselines: sector rectangles (contain the wedge, minimal), shapes for every
sector count, presets, config checks and checkpoint round trips."""

import math

import numpy as np
import pytest
import torch

from model_fixtures import assert_sector_output_shapes, canonical_sector, lidar_points
from polarstream.data.sectors import THETA_MIN, sector_width, slice_points
from polarstream.models import (ContextMode, MemoryMode, ModelConfig, PolarStreamModel,
                                cartesian_config, han_config, paper_config,
                                small_cartesian_config, strobe_config)
from polarstream.models.cartesian_sectors import canonical_wedge, wedge_cells
from polarstream.models.checkpoint import load_model, save_checkpoint
from polarstream.ops import CartesianGrid

pytestmark = pytest.mark.usefixtures("one_thread")
COUNTS = [1, 2, 4, 8, 16, 32]
PRESETS = [cartesian_config, han_config, strobe_config]
GRIDS = [CartesianGrid(), CartesianGrid(shape=(64, 64)),
         CartesianGrid(x_bounds=(-40.0, 60.0), y_bounds=(-30.0, 50.0), shape=(200, 250))]


def in_wedge(xy, grid, num_sectors):
    """Reference membership of (x, y) [N, 2] in sector 0's canonical wedge of ``grid``: inside
    the grid rectangle with azimuth in [THETA_MIN, THETA_MIN + D) read as real angles."""
    low, high = THETA_MIN, THETA_MIN + sector_width(num_sectors)
    theta = np.arctan2(xy[:, 1], xy[:, 0])
    in_band = ((theta >= low) & (theta < high)) | ((theta - 2 * np.pi >= low)
                                                   & (theta - 2 * np.pi < high))
    inside = ((xy[:, 0] >= grid.x_bounds[0]) & (xy[:, 0] < grid.x_bounds[1])
              & (xy[:, 1] >= grid.y_bounds[0]) & (xy[:, 1] < grid.y_bounds[1]))
    return in_band & inside


def cells_of(xy, grid):
    dx, dy = grid.cell_size
    return (np.floor((xy[:, 0] - grid.x_bounds[0]) / dx).astype(int),
            np.floor((xy[:, 1] - grid.y_bounds[0]) / dy).astype(int))


def wedge_boundary_samples(grid, num_sectors):
    """Dense samples of the wedge's boundary: the origin, its two rays (0.1 mm steps) and the
    grid rectangle's border (1 mm steps, corners included) inside the band."""
    low, high = THETA_MIN, THETA_MIN + sector_width(num_sectors)
    parts = [np.zeros((1, 2))]
    for angle in (low, high):
        t = np.arange(0, 150, 1e-4)
        ray = np.column_stack([t * math.cos(angle), t * math.sin(angle)])
        inside = ((ray[:, 0] >= grid.x_bounds[0]) & (ray[:, 0] <= grid.x_bounds[1])
                  & (ray[:, 1] >= grid.y_bounds[0]) & (ray[:, 1] <= grid.y_bounds[1]))
        parts.append(ray[inside])
    (x0, x1), (y0, y1) = grid.x_bounds, grid.y_bounds
    xs, ys = np.linspace(x0, x1, int((x1 - x0) * 1000) + 1), np.linspace(y0, y1, int((y1 - y0) * 1000) + 1)
    for border in (np.column_stack([xs, np.full_like(xs, y0)]), np.column_stack([xs, np.full_like(xs, y1)]),
                   np.column_stack([np.full_like(ys, x0), ys]), np.column_stack([np.full_like(ys, x1), ys])):
        theta = np.arctan2(border[:, 1], border[:, 0])
        theta = theta + 2 * np.pi * np.ceil((low - theta) / (2 * np.pi))
        parts.append(border[theta <= high])
    return np.concatenate(parts)


@pytest.mark.parametrize("grid", GRIDS, ids=["paper", "coarse", "off-centre"])
@pytest.mark.parametrize("num_sectors", COUNTS[1:])
def test_sector_rectangle_contains_the_wedge_and_is_minimal(rng, grid, num_sectors):
    (c0, c1), (r0, r1) = wedge_cells(grid, num_sectors)
    dx, dy = grid.cell_size
    x0, y0 = grid.x_bounds[0], grid.y_bounds[0]
    # contains: random points of the wedge (and points on its first boundary ray) all fall in
    # the rectangle's cells
    xy = np.column_stack([rng.uniform(*grid.x_bounds, 400_000), rng.uniform(*grid.y_bounds, 400_000)])
    t = rng.uniform(0, 200, 20_000)
    xy = np.concatenate([xy, np.column_stack([t * math.cos(THETA_MIN), t * math.sin(THETA_MIN)])])
    xy = xy[in_wedge(xy, grid, num_sectors)]
    col, row = cells_of(xy, grid)
    assert col.min() >= c0 and col.max() < c1 and row.min() >= r0 and row.max() < r1
    # minimal: the cells spanned by the wedge's extremes (from its sampled boundary, where a
    # convex region attains them), closed on both ends
    boundary = wedge_boundary_samples(grid, num_sectors)
    low = np.floor((boundary.min(0) - (x0, y0)) / (dx, dy) + 1e-9).astype(int)
    high = np.ceil((boundary.max(0) - (x0, y0)) / (dx, dy) - 1e-9).astype(int)
    assert (c0, c1, r0, r1) == (low[0], high[0], low[1], high[1])


@pytest.mark.parametrize("make", [cartesian_config, small_cartesian_config], ids=["paper", "small"])
@pytest.mark.parametrize("num_sectors", COUNTS)
def test_sector_grid_widens_the_rectangle_to_the_backbone_stride(make, num_sectors):
    config = make(num_sectors)
    grid, sector = config.grid, config.sector_grid
    assert sector.cell_size == pytest.approx(grid.cell_size)
    assert all(size % 8 == 0 for size in sector.shape)
    if num_sectors == 1:
        assert sector == grid
        return
    (c0, c1), (r0, r1) = wedge_cells(grid, num_sectors)
    dx, dy = grid.cell_size
    for (first, end), bounds, origin, step, size in (
            ((c0, c1), sector.x_bounds, grid.x_bounds[0], dx, sector.shape[1]),
            ((r0, r1), sector.y_bounds, grid.y_bounds[0], dy, sector.shape[0])):
        assert size == math.ceil((end - first) / 8) * 8
        extra = size - (end - first)
        assert bounds[0] == pytest.approx(origin + (first - extra // 2) * step)
        assert bounds[1] == pytest.approx(origin + (end + extra - extra // 2) * step)


def test_paper_rectangles():
    shapes = {n: cartesian_config(n).sector_grid.shape for n in COUNTS}
    assert shapes == {1: (512, 512), 2: (264, 512), 4: (264, 256), 8: (256, 256),
                      16: (112, 256), 32: (56, 256)}
    wedge = canonical_wedge(CartesianGrid(), 4)
    assert {(round(x, 4), round(y, 4)) for x, y in wedge} == {
        (0.0, 0.0), (-51.2, round(51.2 * math.tan(3.1488 - math.pi), 4)),
        (round(-51.2 / math.tan(-1.5744), 4), -51.2), (-51.2, -51.2)}


@pytest.mark.parametrize("num_sectors", COUNTS)
def test_every_sector_within_the_inscribed_range_lands_in_the_rectangle(rng, num_sectors):
    config = small_cartesian_config(num_sectors)
    grid = config.sector_grid
    points = lidar_points(rng, 20000, max_range=51.19)
    for part in slice_points(points, num_sectors):
        col, row = cells_of(part.features[:, [3, 4]].astype(np.float64), grid)
        assert (col >= 0).all() and (col < grid.shape[1]).all()
        assert (row >= 0).all() and (row < grid.shape[0]).all()


@pytest.mark.parametrize("memory", list(MemoryMode))
@pytest.mark.parametrize("num_sectors", COUNTS)
def test_sector_output_shapes(rng, memory, num_sectors):
    config = small_cartesian_config(num_sectors, memory)
    model = PolarStreamModel(config).eval()
    sector = int(rng.integers(num_sectors))
    points = canonical_sector(lidar_points(rng, 3000), num_sectors, sector)
    with torch.no_grad():
        out = model(points)
    assert_sector_output_shapes(out, config)
    assert (out.pillars.index.inverse >= 0).float().mean() > 0.9


def test_paper_presets():
    for preset, memory in zip(PRESETS, MemoryMode):
        for n in COUNTS:
            config = preset(n)
            assert (config.memory, config.num_sectors, config.context) == (memory, n,
                                                                            ContextMode.NONE)
            assert not config.grid.polar and config.grid.shape == (512, 512)
            assert config.grid.cell_size == pytest.approx((0.2, 0.2))
            detection = config.detection
            assert not (detection.feature_undistortion or detection.stratified_offset
                        or detection.stratified_shared_norm or detection.rotation_invariant)
            assert config.loss.box_weight == 0.25
            assert config.uses_previous_sweep == (memory == MemoryMode.SWEEP_MEMORY)
    head = PolarStreamModel(cartesian_config(32)).detection_head
    assert head.undistortion is None
    assert [type(m) for m in head.shared] == [torch.nn.Conv2d, torch.nn.BatchNorm2d,
                                              torch.nn.ReLU]


def test_config_checks():
    with pytest.raises(ValueError, match="context"):
        cartesian_config(4).with_streaming(4, ContextMode.TRAILING)
    with pytest.raises(ValueError, match="Cartesian"):
        ModelConfig(memory=MemoryMode.SWEEP_MEMORY)  # the polar paper grid
    with pytest.raises(ValueError, match="blocks"):
        ModelConfig.from_dict({**strobe_config(2).to_dict(), "sweep_memory": {"blocks": [3]}})
    with pytest.raises(ValueError, match="origin"):
        ModelConfig(grid=CartesianGrid(x_bounds=(1.0, 103.4)), num_sectors=2,
                    context=ContextMode.NONE)
    # the sector count of a trained Cartesian model can change, as for polar models
    assert cartesian_config(1).with_streaming(8, ContextMode.NONE) == cartesian_config(8)


@pytest.mark.parametrize("preset", PRESETS)
def test_paper_config_round_trip(preset):
    for n in COUNTS:
        config = preset(n)
        assert ModelConfig.from_dict(config.to_dict()) == config
    # configs written before the baselines existed load as memory-free networks
    old = paper_config(4).to_dict()
    for key in ("memory", "sector_lstm", "sweep_memory"):
        old.pop(key)
    old["detection"].pop("stratified_shared_norm")
    assert ModelConfig.from_dict(old) == paper_config(4)


@pytest.mark.parametrize("memory", list(MemoryMode))
def test_checkpoint_round_trip(rng, tmp_path, memory):
    config = small_cartesian_config(4, memory)
    model = PolarStreamModel(config)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    path = str(tmp_path / "model.pt")
    save_checkpoint(path, model)
    loaded = load_model(path, paper_config())
    assert loaded.config == config
    points = canonical_sector(lidar_points(rng, 2000), 4, 1)
    with torch.no_grad():
        a, b = model.eval()(points), loaded.eval()(points)
    for x, y in zip(a.detection, b.detection):
        assert torch.equal(x, y)
    assert torch.equal(a.segmentation, b.segmentation)
