"""Every native kernel of polarstream once, on small inputs: each op of ``torch.ops.polarstream``
runs forward (and backward where it is differentiable) through its Python wrapper, with the edge
inputs that stress bounds (empty inputs, points outside the grid or on its bounds, NaN, ties,
strided and channels_last tensors). Cheap enough for compute-sanitizer: this is the file the GPU
check's sanitizer runs select with ``-k cuda``, where each case also runs on the CPU and the two
results must agree."""

import math

import numpy as np
import pytest
import torch

from devices import DEVICES
from pillar_reference import random_cloud
from polarstream import ops

SEED = 20240611
POLAR = ops.PolarGrid(range_bounds=(0.5, 20.5), azimuth_bounds=(-math.pi, math.pi),
                      shape=(8, 10))
CARTESIAN = ops.CartesianGrid(x_bounds=(-20.0, 20.0), y_bounds=(-16.0, 16.0), shape=(8, 10))
IOU_THRESHOLD = 0.2
SCORE_THRESHOLD = 0.2
CHANNELS_LAST = torch.channels_last
# (x, y, z) of points on and past the bounds of both grids (polar cells are 2 m x pi/4 rad,
# Cartesian ones 4 m x 4 m: every backend lands exactly on the bounds and cell edges below)
EDGE_POINTS = [
    [math.nan, 1.0, 0.0],  # non-finite: outside
    [20.5, 0.0, 0.0],      # on the upper range bound: outside the polar grid
    [0.0, 0.0, 0.0],       # the origin, r = 0: outside the polar grid, on Cartesian cell edges
    [0.5, 0.0, -5.0],      # on the lower range and z bounds and an azimuth row edge: inside
    [-5.0, -0.0, 0.0],     # theta = -pi, the lower azimuth bound: inside
    [-5.0, 0.0, 0.0],      # theta = +pi, the upper azimuth bound: outside the polar grid
    [3.0, 4.0, 3.0],       # on the upper z bound: outside
]
# float tolerances of the CPU / CUDA comparison (integer outputs must be equal)
TOLERANCE = {torch.float32: 1e-4, torch.float64: 1e-7}


# Inputs, made on the CPU from the case's generator.

def numpy_rng(gen):
    """A NumPy generator seeded from ``gen``."""
    return np.random.default_rng(int(torch.randint(2**31 - 1, (), generator=gen)))


def cloud(gen, n=300):
    """[n + 7, 5] float32 (x, y, z, 2 extra): a nuScenes-like cloud reaching past both grids'
    range and z slab, then ``EDGE_POINTS``."""
    points = torch.from_numpy(random_cloud(numpy_rng(gen), n, max_range=25.0))
    edges = torch.zeros(len(EDGE_POINTS), 5)
    edges[:, :3] = torch.tensor(EDGE_POINTS)
    return torch.cat((points, edges))


def strided(t, device):
    """``t`` on ``device`` as a non-contiguous view: the leading columns of a wider tensor."""
    wide = torch.zeros(*t.shape[:-1], t.shape[-1] + 1, dtype=t.dtype)
    wide[..., :-1] = t
    return wide.to(device)[..., :-1]


def misaligned(t, device):
    """``t`` on ``device``, contiguous but one element past the start of its storage."""
    storage = torch.zeros(t.numel() + 1, dtype=t.dtype, device=device)
    view = storage[1:].view(t.shape)
    view.copy_(t)
    return view


def sample_ids(gen, n, samples, device):
    """[n] int64 sample indices in [0, samples) on ``device``."""
    return torch.randint(0, samples, (n,), generator=gen).to(device)


def clustered_boxes(gen, clusters, per_cluster):
    """[clusters * per_cluster, 7] float32 (x, y, z, l, w, h, yaw), cluster-major: a cluster's
    boxes are small jitters of one box (IoU well above ``IOU_THRESHOLD``), clusters lie 12 m
    apart (IoU 0), so every backend suppresses the same boxes."""
    n = clusters * per_cluster
    base = torch.stack((torch.arange(clusters) * 12.0 - 20.0, torch.full((clusters,), 5.0),
                        torch.zeros(clusters), 2.0 + 2.0 * torch.rand(clusters, generator=gen),
                        1.0 + torch.rand(clusters, generator=gen), torch.full((clusters,), 1.5),
                        (torch.rand(clusters, generator=gen) * 2 - 1) * math.pi), 1)
    jitter = (torch.rand(n, 7, generator=gen) * 2 - 1) * torch.tensor(
        [0.1, 0.1, 0.0, 0.05, 0.05, 0.0, 0.05])
    return base.repeat_interleave(per_cluster, 0) + jitter


def with_degenerate(boxes):
    """``boxes`` and copies of its first row: with a NaN centre, with zero width, and exact."""
    extra = boxes[:1].repeat(3, 1)
    extra[0, 0] = math.nan
    extra[1, 4] = 0.0
    return torch.cat((boxes, extra))


def bev(boxes):
    """The (x, y, l, w, yaw) columns of (x, y, z, l, w, h, yaw) boxes."""
    return boxes[:, [0, 1, 3, 4, 6]]


def scores_with_edges(gen, n):
    """[n] float32 scores in [0, 1) with a tie (rows 0 and 1) and a NaN (the last row)."""
    scores = torch.rand(n, generator=gen)
    scores[1] = scores[0]
    scores[-1] = math.nan
    return scores


def regression_maps(gen, device, channels_last):
    """The five decoder maps (offset, height, size, rotation, velocity) [2, C, 8, 10] float32 as
    channel slices of one map (strided views); a log size past the clamp at cell 0 of sample 1."""
    merged = torch.randn(2, 10, 8, 10, generator=gen)
    merged[:, 3:6] *= 0.5
    merged[1, 4, 0, 0] = 50.0
    merged = merged.to(device)
    if channels_last:
        merged = merged.contiguous(memory_format=CHANNELS_LAST)
    return merged.split((2, 1, 3, 2, 2), dim=1)


def backward(gen, *outputs):
    """Backpropagates random gradients (drawn from ``gen``) from ``outputs``."""
    grads = [torch.randn(o.shape, generator=gen, dtype=o.dtype).to(o.device) for o in outputs]
    torch.autograd.backward(outputs, grads)


# Checks of the outputs, on every device.

def expect(t, shape, dtype, finite=True):
    """``t``, after checking its shape, dtype and (unless ``finite`` is False) finite values."""
    assert tuple(t.shape) == tuple(shape), (tuple(t.shape), tuple(shape))
    assert t.dtype == dtype, t.dtype
    if finite and t.is_floating_point():
        assert torch.isfinite(t).all()
    return t


def expect_indices(t, bound, max_len=None):
    """``t``: int64 [L] with L <= ``max_len`` (default ``bound``), distinct values in [0, bound)."""
    assert t.dim() == 1 and t.dtype == torch.long
    assert len(t) <= (bound if max_len is None else max_len)
    assert ((t >= 0) & (t < bound)).all() and len(t.unique()) == len(t)
    return t


def expect_pillar_index(index, n):
    """The outputs of ``pillar_index`` for ``n`` points, checked."""
    m = index.num_pillars
    expect(index.coords, (m, 3), torch.int32)
    expect(index.inverse, (n,), torch.long)
    expect(index.counts, (m,), torch.int32)
    expect(index.order, (int(index.counts.sum()),), torch.long)
    expect(index.offsets, (m + 1,), torch.long)
    return tuple(index)


def expect_bounded_index(index, n, capacity):
    """The outputs of ``pillar_index_bounded`` for ``n`` points and ``capacity``, checked."""
    expect(index.coords, (capacity, 3), torch.int32)
    expect(index.inverse, (n,), torch.long)
    expect(index.counts, (capacity,), torch.int32)
    expect(index.order, (n,), torch.long)
    expect(index.offsets, (capacity + 1,), torch.long)
    expect(index.stats, (4,), torch.long)
    return tuple(index)


def expect_segments(segments, inverse, num_pillars):
    """The outputs of ``pillar_segments(inverse, num_pillars)``, checked."""
    expect(segments.order, (int((inverse >= 0).sum()),), torch.long)
    expect(segments.offsets, (num_pillars + 1,), torch.long)
    return tuple(segments)


def expect_nms_step(step, kept, new, max_boxes):
    """A ``stateful_nms`` step for ``kept`` state boxes and ``new`` candidates, checked."""
    expect_indices(step.keep, kept + new, max_boxes)
    expect_indices(step.removed, kept)
    expect_indices(step.added, new)
    return tuple(step)


# The cases: each builds its inputs from ``gen`` on the CPU, moves them to ``device``, runs the
# op(s) and returns every output (gradients included).

def case_pillar_index(device, gen):
    """Polar (two samples) and Cartesian grids on a strided cloud with edge points; no points."""
    points = strided(cloud(gen), device)
    n = len(points)
    batch = sample_ids(gen, n, 2, device)
    return (*expect_pillar_index(ops.pillar_index(points, POLAR, batch), n),
            *expect_pillar_index(ops.pillar_index(points, CARTESIAN), n),
            *expect_pillar_index(ops.pillar_index(points[:0], POLAR), 0))


def case_pillar_index_bounded(device, gen):
    """Room for every pillar, too little room (pillars dropped), none, and no points; sample
    indices past the batch size; non-finite values past x, y, z dropped."""
    points = strided(cloud(gen), device)
    n = len(points)
    batch = sample_ids(gen, n, 3, device)  # sample 2 of a batch of 2: dropped
    extras = points.clone()
    extras[::9, 3] = math.nan
    extras[1::9, 4] = -math.inf
    finite = ops.pillar_index_bounded(extras, POLAR, 1, 200, drop_non_finite=True)
    assert (finite.inverse[::9] == -1).all() and (finite.inverse[1::9] == -1).all()
    return (*expect_bounded_index(finite, n, 200),
            *expect_bounded_index(ops.pillar_index_bounded(points, POLAR, 2, 200, batch), n, 200),
            *expect_bounded_index(ops.pillar_index_bounded(points, POLAR, 2, 20, batch), n, 20),
            *expect_bounded_index(ops.pillar_index_bounded(points, CARTESIAN, 1, 0), n, 0),
            *expect_bounded_index(ops.pillar_index_bounded(points[:0], POLAR, 1, 8), 0, 8))


def case_pillar_segments(device, gen):
    """Points outside (-1) and trailing empty pillars; every point outside; no points."""
    inverse = torch.randint(-1, 12, (300,), generator=gen).to(device)
    outside = torch.full((50,), -1, device=device)
    return (*expect_segments(ops.pillar_segments(inverse, 14), inverse, 14),
            *expect_segments(ops.pillar_segments(outside, 3), outside, 3),
            *expect_segments(ops.pillar_segments(inverse[:0], 0), inverse[:0], 0))


def case_segment_reductions(device, gen):
    """Max (with and without argmax), sum and mean of misaligned 33-channel features with a NaN,
    over the segments of a pillar index and the unchecked fixed-size ones of a bounded index
    (empty pillars, -1 after the points); backpropagated."""
    points = strided(cloud(gen), device)
    n = len(points)
    index = ops.pillar_index(points, POLAR)
    bounded = ops.pillar_index_bounded(points, POLAR, 1, 100)
    values = torch.randn(n, 33, generator=gen)
    values[5, 7] = math.nan
    feats = misaligned(values, device).requires_grad_()
    m, segments = index.num_pillars, ops.PillarSegments(index.order, index.offsets)
    fixed = ops.PillarSegments(bounded.order, bounded.offsets)
    out, argmax = ops.dynamic_scatter(feats, index.inverse, m, "max", segments)
    maxima = ops.dynamic_scatter(feats.detach(), index.inverse, m, "max", segments, argmax=False)
    total = ops.dynamic_scatter(feats, index.inverse, m, "sum", segments, check=False)
    mean = ops.dynamic_scatter(feats, index.inverse, m, "mean")
    fixed_out, fixed_argmax = ops.dynamic_scatter(feats, bounded.inverse, 100, "max", fixed,
                                                  check=False)
    fixed_total = ops.dynamic_scatter(feats, bounded.inverse, 100, "sum", fixed, check=False)
    backward(gen, out, total, mean, fixed_out, fixed_total)
    for t in out, maxima, total, mean:
        expect(t, (m, 33), torch.float32, finite=False)
    expect(fixed_out, (100, 33), torch.float32, finite=False)
    expect(fixed_total, (100, 33), torch.float32, finite=False)
    return (out, expect(argmax, (m, 33), torch.long), maxima, total, mean, fixed_out,
            expect(fixed_argmax, (100, 33), torch.long), fixed_total,
            expect(feats.grad, (n, 33), torch.float32))


def case_segment_max_to_canvas(device, gen):
    """Both canvas layouts for a two-sample index (more pillars and channels than one 32 x 32
    tile), the unchecked fixed-size segments and -1 coords of a bounded index, and its rows
    grouped by pillar (offsets alone), misaligned and aligned."""
    points = strided(cloud(gen), device)
    batch = sample_ids(gen, len(points), 2, device)
    index = ops.pillar_index(points, POLAR, batch)
    bounded = ops.pillar_index_bounded(points, POLAR, 2, 120, batch)
    feats = torch.randn(len(points), 33, generator=gen).to(device)
    segments = ops.PillarSegments(index.order, index.offsets)
    fixed = ops.PillarSegments(bounded.order, bounded.offsets)
    contiguous = ops.segment_max_to_canvas(feats, segments, index.coords, 2, 8, 10)
    last = ops.segment_max_to_canvas(feats, segments, index.coords, 2, 8, 10, channels_last=True)
    unchecked = ops.segment_max_to_canvas(feats, fixed, bounded.coords, 2, 8, 10, check=False)
    # the bounded index's rows in pillar order (padding rows after them), 32 channels aligned
    rows = misaligned(feats[:, :32].index_select(0, bounded.order.clamp(min=0)), device)
    grouped = [ops.segment_max_to_canvas(r, bounded.offsets, bounded.coords, 2, 8, 10,
                                         channels_last=True, check=False)
               for r in (rows, rows.contiguous().clone())]
    assert last.is_contiguous(memory_format=CHANNELS_LAST)
    return (tuple(expect(t, (2, 33, 8, 10), torch.float32) for t in (contiguous, last, unchecked))
            + tuple(expect(t, (2, 32, 8, 10), torch.float32) for t in grouped))


def case_segment_max_concat(device, gen):
    """The rows of a bounded index in pillar order (padding rows of no pillar after them, a NaN
    among them) in a misaligned tensor, and 8 channels (one vector a row) aligned; unchecked."""
    points = cloud(gen).to(device)
    bounded = ops.pillar_index_bounded(points, POLAR, 1, 40)
    feats = torch.randn(len(points), 33, generator=gen)
    feats[5, 3] = math.nan
    rows = misaligned(feats, device)
    narrow = feats[:, :8].contiguous().to(device)
    return (expect(ops.segment_max_concat(rows, bounded.offsets), (len(points), 66),
                   torch.float32, finite=False),
            expect(ops.segment_max_concat(narrow, bounded.offsets, check=False),
                   (len(points), 16), torch.float32, finite=False))


def case_sector_points(device, gen):
    """A strided cloud with edge points (NaN, on the bounds) as the static step's buffer: a count
    inside it and one past it, a sector past the table (clamped), float64 too."""
    points = strided(cloud(gen), device)
    n = len(points)
    angles = [2 * math.pi * s / 4 for s in range(4)]
    rotations = torch.tensor([[math.cos(-a), math.sin(-a)] for a in angles],
                             dtype=torch.float64).to(device)
    outputs = []
    for count, sector, dtype in ((n - 3, 2, torch.float32), (n + 5, 9, torch.float64)):
        staged = ops.sector_points(points.to(dtype), torch.tensor(count).to(device),
                                   torch.tensor(sector).to(device), rotations)
        outputs += [expect(staged.canonical, (n, 5), dtype, finite=False),
                    expect(staged.xy, (n, 2), dtype, finite=False)]
    return tuple(outputs)


def case_pillar_decorations(device, gen):
    """Polar and Cartesian decorations of a strided cloud with edge points (NaN, r = 0), and of
    a bounded index that dropped pillars (unchecked) for its rows in pillar order (the -1 of
    its padding clamped); backpropagated (through segment_sum)."""
    points = strided(cloud(gen), device).requires_grad_()
    n = len(points)
    detached = points.detach()
    polar = ops.pillar_decorations(points, ops.pillar_index(detached, POLAR), POLAR)
    cartesian = ops.pillar_decorations(points, ops.pillar_index(detached, CARTESIAN), CARTESIAN)
    index = ops.pillar_index_bounded(detached, POLAR, 1, 20)
    bounded = ops.pillar_decorations(points, index, POLAR, check=False, rows=index.order)
    backward(gen, polar, cartesian, bounded)
    return (*(expect(t, (n, 16), torch.float32, finite=False) for t in (polar, cartesian, bounded)),
            expect(points.grad, (n, 5), torch.float32, finite=False))


def case_scatter_to_canvas(device, gen):
    """int32 and int64 coords, both layouts, the -1 rows of a bounded index, and (unchecked)
    coords outside the canvas; backpropagated."""
    points = strided(cloud(gen), device)
    batch = sample_ids(gen, len(points), 2, device)
    index = ops.pillar_index(points, POLAR, batch)
    bounded = ops.pillar_index_bounded(points, POLAR, 2, 200, batch)
    m = index.num_pillars
    feats = torch.randn(m, 5, generator=gen).to(device).requires_grad_()
    padded_feats = torch.randn(200, 5, generator=gen).to(device).requires_grad_()
    outside = index.coords.long()
    outside[0, 1], outside[-1, 2] = 8, -1  # a row past the canvas and a column before it
    canvases = (ops.scatter_to_canvas(feats, index.coords, 2, 8, 10),
                ops.scatter_to_canvas(feats, index.coords.long(), 2, 8, 10, channels_last=True),
                ops.scatter_to_canvas(padded_feats, bounded.coords, 2, 8, 10),
                ops.scatter_to_canvas(feats, outside, 2, 8, 10, check=False))
    backward(gen, *canvases)
    return (*(expect(c, (2, 5, 8, 10), torch.float32) for c in canvases),
            expect(feats.grad, (m, 5), torch.float32),
            expect(padded_feats.grad, (200, 5), torch.float32))


def case_context_pad(device, gen):
    """Both sources (strided views), one source into a channels_last input without side
    columns, and an input of no rows; backpropagated."""
    x = torch.randn(2, 3, 4, 5, generator=gen).to(device).requires_grad_()
    x_last = torch.randn(2, 3, 4, 5, generator=gen).to(device).contiguous(
        memory_format=CHANNELS_LAST).requires_grad_()
    sources = torch.randn(2, 3, 4, 5, generator=gen).to(device).requires_grad_()
    trailing, leading = sources[:, :, :2], sources[:, :, 2:]
    both = ops.context_pad(x, trailing, leading, 2, 1)
    one = ops.context_pad(x_last, None, leading[:, :, :1], 1, 0)
    no_rows = ops.context_pad(x[:, :, :0], trailing[:, :, :1], None, 1, 1)
    assert one.is_contiguous(memory_format=CHANNELS_LAST)
    backward(gen, both, one, no_rows)
    return (expect(both, (2, 3, 8, 7), torch.float32), expect(one, (2, 3, 6, 5), torch.float32),
            expect(no_rows, (2, 3, 2, 7), torch.float32), x.grad, x_last.grad, sources.grad)


def case_fill_context_halo(device, gen):
    """The edges around a written interior from both sources (strided views); a channels_last
    buffer written whole from a ReLU input, one source and no side columns; a contiguous one
    from a channels_last ReLU input plus a per-channel bias."""
    x = torch.randn(2, 3, 4, 5, generator=gen).to(device)
    sources = torch.randn(2, 3, 2, 5, generator=gen).to(device)
    relu_input = torch.randn(2, 3, 4, 5, generator=gen).to(device).contiguous(
        memory_format=CHANNELS_LAST)
    relu_bias = torch.randn(3, generator=gen).to(device)
    padded = ops.padded_buffer(x.shape, x)
    ops.padded_interior(padded).copy_(x)
    ops.fill_context_halo_(padded, sources[:, :, :1], sources[:, :, 1:], 1, 1)
    fused = ops.padded_buffer(x.shape, relu_input, 2, 0)
    ops.fill_context_halo_(fused, None, sources, 2, 0, relu_input=relu_input)
    biased = ops.padded_buffer(x.shape, x)
    ops.fill_context_halo_(biased, sources[:, :, 1:], None, 1, 1, relu_input=relu_input,
                           relu_bias=relu_bias)
    return (expect(padded, (2, 3, 6, 7), torch.float32),
            expect(fused, (2, 3, 8, 5), torch.float32),
            expect(biased, (2, 3, 6, 7), torch.float32))


def case_warped_rows(device, gen):
    """Rows past H and negative (they wrap), a sample moved so far that its taps leave the
    range, a channels_last map, a NaN ego motion and no rows; backpropagated (through
    warped_rows_backward)."""
    ego = torch.tensor([[0.4, -0.3, 0.1], [30.0, 2.0, 2.5]], dtype=torch.float64)
    nan_ego = ego.clone()
    nan_ego[0, 2] = math.nan
    ego, nan_ego = ego.to(device), nan_ego.to(device)
    rows = torch.tensor([0, 7, 8, -1, 13], device=device)
    prev = torch.randn(2, 3, 8, 10, generator=gen).to(device).requires_grad_()
    prev_last = torch.randn(2, 3, 8, 10, generator=gen).to(device).contiguous(
        memory_format=CHANNELS_LAST).requires_grad_()
    out = ops.warped_rows(prev, rows, ego, POLAR)
    out_last = ops.warped_rows(prev_last, rows[:2], ego, POLAR)
    with_nan = ops.warped_rows(prev.detach(), rows, nan_ego, POLAR)
    no_rows = ops.warped_rows(prev.detach(), rows[:0], ego, POLAR)
    backward(gen, out, out_last)
    return (expect(out, (2, 3, 5, 10), torch.float32),
            expect(out_last, (2, 3, 2, 10), torch.float32),
            expect(with_nan, (2, 3, 5, 10), torch.float32, finite=False),
            expect(no_rows, (2, 3, 0, 10), torch.float32),
            expect(prev.grad, (2, 3, 8, 10), torch.float32),
            expect(prev_last.grad, (2, 3, 8, 10), torch.float32))


def case_sector_context_rows(device, gen):
    """Two layers (channels_last, and a strided view of more channels than a CUDA thread's 8),
    the last sector (its leading rows wrap) with the seam row, and the first without."""
    grids = [POLAR, POLAR.downsampled(2)]
    maps = [torch.randn(2, 3, 8, 10, generator=gen).to(device).contiguous(
                memory_format=CHANNELS_LAST),
            torch.randn(2, 18, 4, 7, generator=gen).to(device)[:, ::2, :, 1:6]]
    ego = torch.tensor([[0.4, -0.3, 0.1], [-1.0, 0.5, -0.2]], dtype=torch.float64).to(device)
    last = ops.sector_context_rows(maps, torch.tensor(1, device=device), ego, grids, 2, seam=True)
    first = ops.sector_context_rows(maps, torch.tensor(0, device=device), ego, grids, 2)
    return (*(expect(t, (2, m.shape[1], 2, m.shape[3]), torch.float32)
              for t, m in zip(last, maps)),
            *(expect(t, (2, m.shape[1], 1, m.shape[3]), torch.float32)
              for t, m in zip(first, maps)))


def case_store_sector_rows(device, gen):
    """Two layers (a strided input, a channels_last map) at the last sector, then the trailing
    rows alone at the first."""
    inputs = [torch.randn(2, 3, 4, 10, generator=gen).to(device),
              torch.randn(2, 18, 2, 7, generator=gen).to(device)[:, ::2, :, 1:6]]
    trailing = [torch.zeros(2, 3, 1, 10, device=device), torch.zeros(2, 9, 1, 5, device=device)]
    maps = [torch.zeros(2, 3, 8, 10, device=device).contiguous(memory_format=CHANNELS_LAST),
            torch.zeros(2, 9, 4, 5, device=device)]
    alone = [torch.zeros_like(t) for t in trailing]
    ops.store_sector_rows_(trailing, maps, inputs, torch.tensor(1, device=device))
    ops.store_sector_rows_(alone, [], inputs, torch.tensor(0, device=device))
    return tuple(trailing + maps + alone)


def case_range_stratified_norm(device, gen):
    """Batch statistics (one band of zero variance) of a channels_last float32 input updating
    running statistics; per-sample group statistics, and the running statistics applied, each
    with a fused ReLU (in float64, where no value rounds across the kink); every output
    backpropagated (the backward reduce and apply kernels)."""
    values = torch.randn(2, 4, 3, 8, generator=gen) * 2 + 5
    values[:, 0, :, :4] = 1.5
    x = values.to(device).contiguous(memory_format=CHANNELS_LAST).requires_grad_()
    x64 = values.double().to(device).requires_grad_()
    weight = (torch.rand(2, 4, generator=gen) + 0.5).to(device).requires_grad_()
    bias = torch.randn(2, 4, generator=gen).to(device).requires_grad_()
    running_mean = torch.zeros(2, 4, device=device)
    running_var = torch.ones(2, 4, device=device)
    train = ops.range_stratified_norm(x, weight, bias, running_mean, running_var, 2, True)
    group = ops.range_stratified_norm(x64, None, None, None, None, 2, True, mode="group",
                                      num_groups=2, relu=True)
    applied = ops.range_stratified_norm(x64, weight, bias, running_mean, running_var, 2, False,
                                        relu=True)
    backward(gen, train, group, applied)
    assert train.is_contiguous(memory_format=CHANNELS_LAST)
    return (expect(train, x.shape, torch.float32), expect(group, x.shape, torch.float64),
            expect(applied, x.shape, torch.float64), expect(running_mean, (2, 4), torch.float32),
            expect(running_var, (2, 4), torch.float32), expect(x.grad, x.shape, torch.float32),
            expect(x64.grad, x.shape, torch.float64), expect(weight.grad, (2, 4), torch.float32),
            expect(bias.grad, (2, 4), torch.float32))


def case_box_iou_bev(device, gen):
    """All pairs of strided (x, y, l, w, yaw) boxes with degenerate rows, aligned IoF of
    (x, y, z, l, w, h, yaw) boxes, and no boxes on one side."""
    boxes = with_degenerate(clustered_boxes(gen, 3, 3))
    n = len(boxes)
    flat = strided(bev(boxes), device)
    boxes = boxes.to(device)
    return (expect(ops.box_iou_bev(flat, flat), (n, n), torch.float32),
            expect(ops.box_iou_bev(boxes, boxes.roll(1, 0), aligned=True, mode="iof"), (n,),
                   torch.float32),
            expect(ops.box_iou_bev(flat, flat[:0]), (n, 0), torch.float32))


def case_nms_bev(device, gen):
    """Clustered boxes with degenerate rows, a tied and a NaN score: class-agnostic, class-aware
    (int32 labels, strided (x, y, l, w, yaw) boxes), and no boxes."""
    boxes = with_degenerate(clustered_boxes(gen, 4, 3))
    n = len(boxes)
    scores = scores_with_edges(gen, n).to(device)
    labels = torch.randint(0, 2, (n,), generator=gen, dtype=torch.int32).to(device)
    flat = strided(bev(boxes), device)
    boxes = boxes.to(device)
    return (expect_indices(ops.nms_bev(boxes, scores, IOU_THRESHOLD), n),
            expect_indices(ops.nms_bev(flat, scores, IOU_THRESHOLD, labels), n),
            expect_indices(ops.nms_bev(boxes[:0], scores[:0], IOU_THRESHOLD), 0))


def case_stateful_nms(device, gen):
    """A state of one box in each of three clusters against the other boxes (a tie across the
    two, a NaN): union mode with labels, fixed mode with a cap, and an empty state."""
    boxes = clustered_boxes(gen, 4, 3).to(device)
    scores = scores_with_edges(gen, 12).to(device)
    labels = torch.randint(0, 2, (12,), generator=gen).to(device)
    state = torch.tensor([0, 3, 6], device=device)
    new = torch.tensor([1, 2, 4, 5, 7, 8, 9, 10, 11], device=device)
    kept = (boxes[state], scores[state], labels[state])
    cand = (boxes[new], scores[new], labels[new])
    union = ops.stateful_nms(*kept, *cand, IOU_THRESHOLD)
    fixed = ops.stateful_nms(bev(kept[0]), kept[1], None, bev(cand[0]), cand[1], None,
                             IOU_THRESHOLD, "fixed", max_boxes=4)
    fresh = ops.stateful_nms(boxes[:0], scores[:0], None, boxes, scores, None, IOU_THRESHOLD,
                             max_boxes=5)
    return (*expect_nms_step(union, 3, 9, 12), *expect_nms_step(fixed, 3, 9, 4),
            *expect_nms_step(fresh, 0, 12, 5))


def case_bounded_nms(device, gen):
    """A sweep of four sectors (each cluster has a box in each of the first three, the last has
    none) through a state of capacity 4 whose cap is reached: union mode per class, fixed mode
    across classes; candidates under the threshold and a NaN score."""
    boxes = clustered_boxes(gen, 5, 3)
    extra = torch.randn(15, 2, generator=gen)
    scores = torch.rand(15, generator=gen)
    scores[0] = math.nan
    labels = torch.randint(0, 2, (15,), generator=gen)
    sectors = [[t[s::3].to(device) for t in (boxes, extra, scores, labels)] for s in range(3)]
    sectors.append([t[:0].to(device) for t in (boxes, extra, scores, labels)])
    outputs = []
    for mode, per_class in ("union", True), ("fixed", False):
        nms = ops.BoundedStatefulNMS(4, 7, 2, torch.float32, torch.device(device),
                                     SCORE_THRESHOLD, IOU_THRESHOLD, per_class, mode,
                                     max_boxes_per_sector=2, num_sectors=4)
        for sector in sectors:
            update = nms.update(*sector)
            k = len(sector[0])
            expect(update.added, (k,), torch.long)
            expect(update.added_ids, (k,), torch.long)
            expect(update.removed_ids, (4,), torch.long)
            expect(update.counts, (3,), torch.long)
            outputs += update
        outputs += nms.state
    return tuple(outputs)


def case_heatmap_top_k(device, gen):
    """A strided float32 map of distinct scores, a NaN in sample 0 and a tie at the top of
    sample 1: k = 0, a few, and every entry (index sorted: the order of ties is the backend's
    on the CPU)."""
    count = 2 * 3 * 8 * 10
    ramp = (torch.arange(count, dtype=torch.float32) - count / 2) * (10.0 / count)
    logits = ramp[torch.randperm(count, generator=gen)].view(2, 3, 8, 10)
    logits[0, 1, 2, 3] = math.nan
    logits[1, 0, 0, 0] = logits[1, 2, 7, 9] = 20.0
    heatmap = strided(logits.transpose(1, 3), device).transpose(1, 3)
    outputs = []
    for k in (0, 12, 240):
        top = ops.heatmap_top_k(heatmap, k)
        outputs += [expect(top.scores, (2, k), torch.float32, finite=False),
                    expect(top.index, (2, k), torch.long).sort(dim=1).values]
    return tuple(outputs)


def case_decode_boxes(device, gen):
    """Strided maps of sample 1 (a log size past the clamp), rotation invariant and turned by a
    frame on channels_last maps, unchecked cells outside the map (clamped), and no cells."""
    centres = (torch.rand(80, 2, generator=gen, dtype=torch.float64) * 100 - 50).to(device)
    flat = torch.cat((torch.randperm(240, generator=gen)[:15], torch.tensor([80]))).to(device)
    outside = torch.tensor([-5, 239, 240, 10**6], device=device)
    angle = 0.7
    frame = torch.tensor([math.cos(angle), math.sin(angle), angle], dtype=torch.float64,
                         device=device)
    maps = regression_maps(gen, device, channels_last=False)
    maps_last = regression_maps(gen, device, channels_last=True)
    decoded = (ops.decode_boxes(flat, *maps, centres, num_classes=3, sample=1),
               ops.decode_boxes(flat, *maps_last, centres, num_classes=3, sample=1,
                                rotation_invariant=True, frame=frame),
               ops.decode_boxes(outside, *maps, centres, num_classes=3, check=False),
               ops.decode_boxes(flat[:0], *maps, centres, num_classes=3))
    outputs = []
    for result in decoded:
        k = len(result.labels)
        outputs += [expect(result.boxes, (k, 7), torch.float32),
                    expect(result.velocities, (k, 2), torch.float32),
                    expect(result.labels, (k,), torch.long)]
    return tuple(outputs)


def case_point_labels(device, gen):
    """Two samples of a strided cloud with edge points on a bounded index that dropped
    pillars, tied logits and a NaN; the Cartesian grid on channels_last logits; no points."""
    points = strided(cloud(gen), device)
    n = len(points)
    batch = sample_ids(gen, n, 2, device)
    logits = torch.randint(-2, 2, (2, 4, 8, 10), generator=gen).float()
    logits[0, 2, 3, 4] = math.nan
    logits = logits.to(device)
    bounded = ops.pillar_index_bounded(points, POLAR, 2, 20, batch)
    cartesian = ops.pillar_index(points, CARTESIAN)
    empty = ops.pillar_index(points[:0], POLAR)
    labels = (expect(ops.point_labels(points, bounded, logits, POLAR, batch), (n,), torch.long),
              expect(ops.point_labels(points, cartesian,
                                      logits.contiguous(memory_format=CHANNELS_LAST), CARTESIAN),
                     (n,), torch.long),
              expect(ops.point_labels(points[:0], empty, logits, POLAR), (0,), torch.long))
    assert all(((t >= 1) & (t <= 4)).all() for t in labels)
    return labels


CASES = {
    "pillar_index": case_pillar_index,
    "pillar_index_bounded": case_pillar_index_bounded,
    "pillar_segments": case_pillar_segments,
    "segment_max": case_segment_reductions,
    "segment_max_values": case_segment_reductions,
    "segment_sum": case_segment_reductions,
    "segment_max_to_canvas": case_segment_max_to_canvas,
    "segment_max_concat": case_segment_max_concat,
    "sector_points": case_sector_points,
    "pillar_decorations": case_pillar_decorations,
    "scatter_to_canvas": case_scatter_to_canvas,
    "context_pad": case_context_pad,
    "fill_context_halo_": case_fill_context_halo,
    "warped_rows": case_warped_rows,
    "warped_rows_backward": case_warped_rows,
    "sector_context_rows": case_sector_context_rows,
    "store_sector_rows_": case_store_sector_rows,
    "range_stratified_norm_train": case_range_stratified_norm,
    "range_stratified_norm_apply": case_range_stratified_norm,
    "range_stratified_norm_backward_reduce": case_range_stratified_norm,
    "range_stratified_norm_backward_apply": case_range_stratified_norm,
    "box_iou_bev": case_box_iou_bev,
    "nms_bev": case_nms_bev,
    "stateful_nms": case_stateful_nms,
    "stateful_nms_bounded": case_bounded_nms,
    "gather_nms_state": case_bounded_nms,
    "heatmap_top_k": case_heatmap_top_k,
    "decode_boxes": case_decode_boxes,
    "point_labels": case_point_labels,
}


def registered_ops():
    """The names of the ops the extension registered, without namespace or overload."""
    return {name.split("::")[1].split(".")[0] for name in torch._C._dispatch_get_all_op_names()
            if name.startswith("polarstream::")}


def run_case(op, device):
    """The outputs of ``op``'s case on ``device``, from the fixed seed."""
    outputs = CASES[op](device, torch.Generator().manual_seed(SEED))
    assert outputs and all(t.device.type == device for t in outputs)
    return outputs


def assert_same(got, want):
    """CUDA outputs equal the CPU ones: exactly for integers, within ``TOLERANCE`` for floats,
    NaN where NaN."""
    assert len(got) == len(want)
    for i, (g, w) in enumerate(zip(got, want)):
        tol = TOLERANCE.get(w.dtype, 0.0)
        torch.testing.assert_close(g.cpu(), w, rtol=tol, atol=tol, equal_nan=True,
                                   msg=lambda message, i=i: f"output {i}: {message}")


def test_every_op_has_a_case():
    assert set(CASES) == registered_ops()


@pytest.mark.parametrize("op", sorted(CASES))
@pytest.mark.parametrize("device", DEVICES)
def test_kernel(device, op):
    outputs = run_case(op, device)
    if device == "cuda":
        assert_same(outputs, run_case(op, "cpu"))
