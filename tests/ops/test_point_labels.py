"""point_labels against an independent NumPy labelling and against the torch-op sequence it
replaced (equal on every device), on polar and Cartesian grids, with dropped pillars, points
outside the grid and on cell edges, non-finite coordinates, ties and NaN logits, batches, and
bad arguments."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from devices import DEVICES, requires_cuda
from pillar_reference import random_cloud
from polarstream import ops
from polarstream.models.heads.segmentation import point_cells, point_logits
from polarstream.ops import CartesianGrid, PolarGrid

SMALL_POLAR = PolarGrid(range_bounds=(0.5, 40.5), azimuth_bounds=(-math.pi, math.pi),
                        shape=(24, 20))
SMALL_CARTESIAN = CartesianGrid(x_bounds=(-30.0, 30.0), y_bounds=(-20.0, 20.0), shape=(16, 24))
GRIDS = {"polar": SMALL_POLAR, "cartesian": SMALL_CARTESIAN,
         "offset_sector": PolarGrid(range_bounds=(0.3, 50.0), azimuth_bounds=(-0.4, 0.4),
                                    shape=(8, 30), azimuth_offset=0.25)}


def torch_sequence(points, index, logits, grid, batch=None):
    """The labels as the torch operations give them: the training side's ``point_cells`` and
    ``point_logits`` (the code the op replaced at inference), then the argmax."""
    return point_logits(logits, point_cells(points, index, grid), batch).argmax(1) + 1


def numpy_labels(points, index, logits, grid, batch=None):
    """An independent labelling, point by point, in float64 NumPy."""
    pts = points.double().cpu().numpy()
    inverse = index.inverse.cpu().numpy()
    coords = index.coords.cpu().numpy()
    lg = logits.double().cpu().numpy()
    rows, cols = grid.shape
    out = []
    for i, (x, y) in enumerate(pts[:, :2]):
        q = inverse[i]
        if q >= 0:
            row, col = coords[q, 1], coords[q, 2]
        else:
            x, y = (v if math.isfinite(v) else 0.0 for v in (x, y))
            if grid.polar:
                dr, dtheta = grid.cell_size
                u = (math.atan2(y, x) - grid.azimuth_offset - grid.azimuth_bounds[0]) / dtheta
                v = (math.hypot(x, y) - grid.range_bounds[0]) / dr
            else:
                dx, dy = grid.cell_size
                u, v = (y - grid.y_bounds[0]) / dy, (x - grid.x_bounds[0]) / dx
            row = min(max(math.floor(u), 0), rows - 1) if math.isfinite(u) else rows - 1
            col = min(max(math.floor(v), 0), cols - 1) if math.isfinite(v) else cols - 1
        values = lg[0 if batch is None else int(batch[i]), :, row, col]
        nan = np.flatnonzero(np.isnan(values))
        out.append((nan[0] if len(nan) else int(np.argmax(values))) + 1)
    return np.array(out, dtype=np.int64)


def cloud(rng, n, grid, device, dtype=torch.float32, special=True):
    """Points inside and around ``grid`` (beyond its range, below and above its z slab), a few
    with non-finite x, y or features."""
    points = torch.from_numpy(random_cloud(rng, n, max_range=60.0))
    if not grid.polar:
        points[:, 0] = torch.from_numpy(rng.uniform(-35, 35, n).astype(np.float32))
        points[:, 1] = torch.from_numpy(rng.uniform(-25, 25, n).astype(np.float32))
    if special and n >= 8:
        rows = rng.choice(n, 8, replace=False)
        values = [float("nan"), float("inf"), -float("inf"), 1e30]
        for k, row in enumerate(rows):
            points[row, k % 2] = values[k % 4]
    return points.to(device=device, dtype=dtype)


def random_logits(gen, batch, classes, grid, device, dtype=torch.float32, ties=False,
                  nan=False, channels_last=False):
    rows, cols = grid.shape
    logits = (torch.randint(0, 3, (batch, classes, rows, cols), generator=gen).double() if ties
              else torch.randn(batch, classes, rows, cols, generator=gen, dtype=torch.float64))
    if nan:
        logits[torch.rand(logits.shape, generator=gen) < 0.05] = float("nan")
    logits = logits.to(device=device, dtype=dtype)
    return logits.contiguous(memory_format=torch.channels_last) if channels_last else logits


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("grid_name", list(GRIDS))
@pytest.mark.parametrize("bounded", [False, True])
@pytest.mark.parametrize("logit_kind", ["plain", "ties", "nan", "channels_last_bf16"])
def test_labels_match_numpy_and_the_torch_sequence(rng, seed, device, grid_name, bounded,
                                                   logit_kind):
    grid = GRIDS[grid_name]
    gen = torch.Generator().manual_seed(seed)
    points = cloud(rng, 700, grid, device)
    # a capacity below the occupied pillars drops some: their points take computed cells
    index = (ops.pillar_index_bounded(points, grid, 1, 60) if bounded
             else ops.pillar_index(points, grid))
    dtype = torch.bfloat16 if logit_kind == "channels_last_bf16" else torch.float32
    logits = random_logits(gen, 1, 5, grid, device, dtype, ties=logit_kind == "ties",
                           nan=logit_kind == "nan",
                           channels_last=logit_kind == "channels_last_bf16")
    got = ops.point_labels(points, index, logits, grid)
    assert got.dtype == torch.int64 and got.device.type == device
    torch.testing.assert_close(got, torch_sequence(points, index, logits, grid), rtol=0, atol=0)
    np.testing.assert_array_equal(got.cpu().numpy(), numpy_labels(points, index, logits, grid))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("point_dtype", [torch.float64, torch.float16, torch.bfloat16])
def test_batches_and_point_dtypes(rng, seed, device, point_dtype):
    grid = SMALL_POLAR
    gen = torch.Generator().manual_seed(seed)
    points = cloud(rng, 500, grid, device, point_dtype)
    batch = torch.from_numpy(rng.integers(0, 3, 500)).to(device)
    index = ops.pillar_index(points, grid, batch)
    logits = random_logits(gen, 3, 4, grid, device, torch.float64)
    got = ops.point_labels(points, index, logits, grid, batch.int())
    torch.testing.assert_close(got, torch_sequence(points, index, logits, grid, batch),
                               rtol=0, atol=0)
    np.testing.assert_array_equal(got.cpu().numpy(),
                                  numpy_labels(points, index, logits, grid, batch))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("grid_name", list(GRIDS))
def test_points_on_cell_edges_fall_where_the_torch_sequence_puts_them(seed, device, grid_name):
    """No pillar: every cell is computed, for points on the edges between cells (and at the
    grid's bounds), where a division rounded differently would move them."""
    grid = GRIDS[grid_name]
    gen = torch.Generator().manual_seed(seed)
    rows, cols = grid.shape
    r = torch.arange(cols + 1, dtype=torch.float64)
    a = torch.arange(rows + 1, dtype=torch.float64)
    if grid.polar:
        dr, dtheta = grid.cell_size
        ranges = grid.range_bounds[0] + r * dr
        angles = grid.azimuth_bounds[0] + grid.azimuth_offset + a * dtheta
        rr, aa = torch.meshgrid(ranges, angles, indexing="ij")
        xy = torch.stack((rr * torch.cos(aa), rr * torch.sin(aa)), -1).reshape(-1, 2)
    else:
        dx, dy = grid.cell_size
        xs, ys = grid.x_bounds[0] + r * dx, grid.y_bounds[0] + a * dy
        xx, yy = torch.meshgrid(xs, ys, indexing="ij")
        xy = torch.stack((xx, yy), -1).reshape(-1, 2)
    points = torch.cat((xy, torch.zeros(len(xy), 3, dtype=torch.float64)), 1)
    for dtype in (torch.float64, torch.float32):
        p = points.to(device=device, dtype=dtype)
        idx = SimpleNamespace(inverse=torch.full((len(p),), -1, dtype=torch.long, device=device),
                              coords=torch.empty(0, 3, dtype=torch.int32, device=device))
        logits = random_logits(gen, 1, rows * cols, grid, device)
        # logit k is highest at cell k: the label names the cell
        cell_ids = torch.arange(rows * cols, device=device).reshape(rows, cols)
        one_hot = torch.nn.functional.one_hot(cell_ids, rows * cols).permute(2, 0, 1)[None]
        logits = logits + 100 * one_hot
        got = ops.point_labels(p, idx, logits, grid)
        torch.testing.assert_close(got, torch_sequence(p, idx, logits, grid), rtol=0, atol=0)


@pytest.mark.parametrize("device", DEVICES)
def test_empty_and_all_outside(rng, device):
    grid = SMALL_POLAR
    logits = random_logits(torch.Generator().manual_seed(0), 1, 3, grid, device)
    none = torch.empty(0, 5, device=device)
    assert ops.point_labels(none, ops.pillar_index(none, grid), logits, grid).shape == (0,)
    far = torch.from_numpy(random_cloud(rng, 50, max_range=5.0)).to(device)
    far[:, :2] += 100.0  # beyond the last range ring: no pillar at all
    index = ops.pillar_index(far, grid)
    assert index.coords.shape[0] == 0
    got = ops.point_labels(far, index, logits, grid)
    torch.testing.assert_close(got, torch_sequence(far, index, logits, grid), rtol=0, atol=0)


@pytest.mark.parametrize("device", DEVICES)
def test_out_of_range_indices_are_clamped(rng, device):
    grid = SMALL_POLAR
    points = cloud(rng, 100, grid, device, special=False)
    index = ops.pillar_index(points, grid)
    logits = random_logits(torch.Generator().manual_seed(1), 2, 3, grid, device)
    bad = index._replace(inverse=index.inverse.clone())
    bad.inverse[:5] = index.coords.shape[0] + 7  # not a pillar: the computed cell
    coords = index.coords.clone()
    coords[:3, 1] = 10**6  # a corrupt row: clamped to the last one
    bad = bad._replace(coords=coords)
    got = ops.point_labels(points, bad, logits, grid, torch.full((100,), 9, device=device))
    expected_inverse = torch.where(bad.inverse < coords.shape[0], bad.inverse, -1)
    clamped = bad._replace(inverse=expected_inverse,
                           coords=coords.clamp(max=torch.tensor([0, 23, 19], device=device,
                                                                dtype=coords.dtype)))
    want = torch_sequence(points, clamped, logits, grid, torch.ones(100, dtype=torch.long,
                                                                     device=device))
    torch.testing.assert_close(got, want, rtol=0, atol=0)


@pytest.mark.parametrize("device", DEVICES)
def test_bad_arguments_raise_clear_errors(rng, device):
    grid = SMALL_POLAR
    points = cloud(rng, 20, grid, device, special=False)
    index = ops.pillar_index(points, grid)
    logits = random_logits(torch.Generator().manual_seed(0), 1, 3, grid, device)
    polar, low, high, shape, offset = grid.schema_args()

    def call(p=points, inverse=index.inverse, coords=index.coords, lg=logits, batch=None,
             shape=shape, offset=offset):
        return torch.ops.polarstream.point_labels(p, inverse, coords, lg, batch, polar, low, high,
                                                  shape, offset)

    cases = [
        (dict(lg=logits[:, :, :5]), r"but the grid has 24 x 20 cells"),
        (dict(lg=logits[:, :0]), r"K >= 1 classes"),
        (dict(lg=logits[0]), "logits"),
        (dict(inverse=index.inverse[:5]), "inverse must have one entry per point"),
        (dict(coords=index.coords[:, :2]), r"coords must be \[M, 3\]"),
        (dict(p=points[:, :1]), "at least 2 columns"),
        (dict(p=points.long()), "points"),
        (dict(batch=torch.zeros(3, dtype=torch.long, device=device)), "one entry per point"),
        (dict(shape=[24]), "shape"),
    ]
    for change, message in cases:
        with pytest.raises((ValueError, RuntimeError), match=message):
            call(**change)


@pytest.mark.parametrize("device", DEVICES)
def test_opcheck(rng, device):
    grid = SMALL_CARTESIAN
    points = cloud(rng, 200, grid, device)
    batch = torch.from_numpy(rng.integers(0, 2, 200)).to(device)
    index = ops.pillar_index(points, grid, batch)
    logits = random_logits(torch.Generator().manual_seed(2), 2, 4, grid, device)
    for b in (None, batch):
        torch.library.opcheck(torch.ops.polarstream.point_labels.default,
                              (points, index.inverse, index.coords, logits, b,
                               *grid.schema_args()))


@requires_cuda
@settings(max_examples=30, deadline=None)
@given(n=st.integers(0, 400), grid_name=st.sampled_from(list(GRIDS)), classes=st.integers(1, 6),
       capacity=st.integers(0, 80), seed=st.integers(0, 2**31 - 1))
def test_cuda_matches_cpu(n, grid_name, classes, capacity, seed):
    grid = GRIDS[grid_name]
    rng = np.random.default_rng(seed)
    points = cloud(rng, n, grid, "cpu")
    index = ops.pillar_index_bounded(points, grid, 1, capacity)
    logits = random_logits(torch.Generator().manual_seed(seed), 1, classes, grid, "cpu",
                           ties=bool(seed % 2))
    cpu = ops.point_labels(points, index, logits, grid)
    moved = type(index)(*(t.cuda() if isinstance(t, torch.Tensor) else t for t in index))
    cuda = ops.point_labels(points.cuda(), moved, logits.cuda(), grid)
    torch.testing.assert_close(cuda.cpu(), cpu, rtol=0, atol=0)


@settings(max_examples=30, deadline=None)
@given(n=st.integers(0, 300), grid_name=st.sampled_from(list(GRIDS)), classes=st.integers(1, 6),
       capacity=st.integers(0, 80), seed=st.integers(0, 2**31 - 1))
def test_any_cloud_matches_numpy(n, grid_name, classes, capacity, seed):
    """Random clouds, capacities (dropping pillars) and class counts on every device against
    the independent NumPy labelling."""
    grid = GRIDS[grid_name]
    rng = np.random.default_rng(seed)
    for device in DEVICES:
        points = cloud(rng, n, grid, device)
        index = ops.pillar_index_bounded(points, grid, 1, capacity)
        logits = random_logits(torch.Generator().manual_seed(seed), 1, classes, grid, device,
                               ties=bool(seed % 2))
        got = ops.point_labels(points, index, logits, grid)
        np.testing.assert_array_equal(got.cpu().numpy(), numpy_labels(points, index, logits, grid))
