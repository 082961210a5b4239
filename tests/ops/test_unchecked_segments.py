"""The segment ops on the fixed-size form of the bounded index: segments that end before
``order`` does, unused canvas rows, and ``check=False`` (no value check, no synchronisation, every
read in bounds whatever the values)."""

import numpy as np
import pytest
import torch

from polarstream import ops
from pillar_reference import random_cloud
from devices import DEVICES, requires_cuda

GRID = ops.PAPER_POLAR_GRID


def random_segments(rng, n, m, tail):
    """``(order [K + tail], offsets [m + 1])``: K distinct points of ``[0, n)`` in m segments,
    then ``tail`` entries after the last segment (-1, as the bounded index writes them, or huge
    values: they must never be read)."""
    k = int(rng.integers(0, n + 1))
    order = rng.permutation(n)[:k]
    cuts = np.sort(rng.integers(0, k + 1, m - 1)) if m > 1 else np.array([], np.int64)
    offsets = np.r_[0, cuts, k].astype(np.int64)
    junk = rng.choice([-1, n, 2**40], tail)
    return torch.from_numpy(np.r_[order, junk].astype(np.int64)), torch.from_numpy(offsets)


def trimmed(order, offsets):
    return order[:int(offsets[-1])]


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("check", [True, False])
def test_segments_ending_before_order_equal_the_trimmed_order(rng, device, check):
    n, m, c = 500, 60, 19
    feats = torch.from_numpy(rng.standard_normal((n, c))).float().to(device)
    order, offsets = random_segments(rng, n, m, tail=int(rng.integers(1, 50)))
    order, offsets = order.to(device), offsets.to(device)
    short = trimmed(order, offsets)
    got_max = torch.ops.polarstream.segment_max(feats, order, offsets, check)
    want_max = torch.ops.polarstream.segment_max(feats, short, offsets)
    for g, w in zip(got_max, want_max):
        assert torch.equal(g, w)
    got_sum = torch.ops.polarstream.segment_sum(feats, order, offsets, check)
    assert torch.equal(got_sum, torch.ops.polarstream.segment_sum(feats, short, offsets))


@pytest.mark.parametrize("device", DEVICES)
def test_check_false_equals_check_true_on_well_formed_segments(rng, device):
    n, m = 800, 120
    feats = torch.from_numpy(rng.standard_normal((n, 8))).to(device)
    inverse = torch.from_numpy(rng.integers(-1, m, n)).to(device)
    segments = ops.pillar_segments(inverse, m)
    for reduce in ("max", "sum", "mean"):
        a = ops.dynamic_scatter(feats, inverse, m, reduce, segments)
        b = ops.dynamic_scatter(feats, inverse, m, reduce, segments, check=False)
        for x, y in zip(a if reduce == "max" else (a,), b if reduce == "max" else (b,)):
            assert torch.equal(x, y)


def malformed_segments(rng, n, m):
    """Offsets and order with every kind of bad value: negative and decreasing offsets, offsets
    past the end, order entries outside [0, n)."""
    order = torch.from_numpy(rng.integers(-2 * n, 2 * n, 3 * m)).long()
    order[rng.random(3 * m) < 0.1] = 2**62
    offsets = torch.from_numpy(rng.integers(-m, 4 * m, m + 1)).long()
    return order, offsets


@pytest.mark.parametrize("device", DEVICES)
def test_check_false_never_reads_out_of_bounds(rng, device):
    n, m = 40, 30
    feats = torch.from_numpy(rng.standard_normal((n, 5))).float().to(device)
    points = torch.from_numpy(random_cloud(rng, n)).to(device)
    for _ in range(20):
        order, offsets = (t.to(device) for t in malformed_segments(rng, n, m))
        out, argmax = torch.ops.polarstream.segment_max(feats, order, offsets, False)
        assert out.shape == (m, 5) and torch.isfinite(out).all()
        assert ((argmax >= -1) & (argmax < n)).all()
        total = torch.ops.polarstream.segment_sum(feats, order, offsets, False)
        assert total.shape == (m, 5) and torch.isfinite(total).all()
        inverse = torch.from_numpy(rng.integers(-5 * m, 5 * m, n)).to(device)
        coords = torch.from_numpy(rng.integers(-9, 9, (m, 3))).int().to(device)
        polar, low, high, shape, offset = GRID.schema_args()
        dec = torch.ops.polarstream.pillar_decorations(points, inverse, coords, order, offsets,
                                                       polar, low, high, shape, offset, False)
        assert dec.shape == (n, 16) and torch.isfinite(dec).all()
    # no point at all: every segment is empty, whatever the offsets say
    empty = torch.zeros((0, 5), device=device)
    out, argmax = torch.ops.polarstream.segment_max(empty, order.to(device), offsets.to(device),
                                                    False)
    assert (out == 0).all() and (argmax == -1).all()


@pytest.mark.parametrize("device", DEVICES)
def test_check_true_still_rejects_malformed_segments(device):
    feats = torch.zeros(4, 2, device=device)
    long = dict(dtype=torch.long, device=device)
    cases = {
        "end at most at order.size": (torch.arange(3, **long), torch.tensor([0, 2, 4], **long)),
        "start at 0": (torch.arange(3, **long), torch.tensor([1, 2, 3], **long)),
        "non-decreasing": (torch.arange(3, **long), torch.tensor([0, 3, 2], **long)),
        "point indices": (torch.tensor([0, -1, 2], **long), torch.tensor([0, 1, 3], **long)),
    }
    for message, (order, offsets) in cases.items():
        for op in (torch.ops.polarstream.segment_max, torch.ops.polarstream.segment_sum):
            with pytest.raises(RuntimeError, match=message):
                op(feats, order, offsets)
    # an entry after the last segment is never read, so it may be anything
    order = torch.tensor([0, 1, -1, 2**50], **long)
    torch.ops.polarstream.segment_sum(feats, order, torch.tensor([0, 1, 2], **long))


@pytest.mark.parametrize("device", DEVICES)
def test_canvas_skips_unused_rows_and_unchecked_rows_outside(rng, device):
    feats = torch.from_numpy(rng.standard_normal((6, 3))).float().to(device)
    coords = torch.tensor([[0, 1, 2], [-1, -1, -1], [1, 0, 0], [-1, -1, -1], [0, 3, 3],
                           [1, 2, 1]], dtype=torch.int32, device=device)
    canvas = ops.scatter_to_canvas(feats, coords, 2, 4, 4)
    want = torch.zeros(2, 3, 4, 4, device=device)
    for row in (0, 2, 4, 5):
        b, r, c = coords[row].tolist()
        want[b, :, r, c] = feats[row]
    assert torch.equal(canvas, want)
    bad = coords.clone()
    bad[3] = torch.tensor([0, 4, 0])
    with pytest.raises(RuntimeError, match=r"coords\[3\] = \(0, 4, 0\) is outside"):
        ops.scatter_to_canvas(feats, bad, 2, 4, 4)
    assert torch.equal(ops.scatter_to_canvas(feats, bad, 2, 4, 4, check=False), want)
    # int64 coords that would wrap into the canvas when narrowed to int32 are skipped too
    wrapping = coords.long()
    wrapping[1] = torch.tensor([2**32, 2**32 + 1, 2**32 + 2])
    wrapping[3] = torch.tensor([-2**32, 1, 1])
    for layout in (False, True):
        got = ops.scatter_to_canvas(feats, wrapping, 2, 4, 4, channels_last=layout, check=False)
        assert torch.equal(got, want)


def test_canvas_gradient_is_zero_for_skipped_rows(rng):
    feats = torch.from_numpy(rng.standard_normal((5, 2))).requires_grad_()
    coords = torch.tensor([[0, 0, 1], [-1, -1, -1], [0, 2, 2], [0, 9, 0], [0, 1, 1]])
    assert torch.autograd.gradcheck(
        lambda f: ops.scatter_to_canvas(f, coords, 1, 3, 3, check=False), (feats,))
    ops.scatter_to_canvas(feats, coords, 1, 3, 3, check=False).sum().backward()
    assert torch.equal(feats.grad[[1, 3]], torch.zeros(2, 2, dtype=feats.dtype))


def test_segment_gradients_with_a_tail(rng):
    n, m = 30, 7
    order, offsets = random_segments(rng, n, m, tail=9)
    feats = torch.from_numpy(rng.standard_normal((n, 3))).requires_grad_()
    for check in (True, False):
        assert torch.autograd.gradcheck(
            lambda f: torch.ops.polarstream.segment_sum(f, order, offsets, check), (feats,))
        assert torch.autograd.gradcheck(
            lambda f: torch.ops.polarstream.segment_max(f, order, offsets, check)[0], (feats,))


def test_decoration_gradients_on_the_bounded_index(rng):
    points = torch.from_numpy(random_cloud(rng, 60, max_range=30.0)).double()
    coarse = ops.PolarGrid(range_bounds=(0.0, 40.0), shape=(6, 4))
    index = ops.pillar_index_bounded(points, coarse, 1, 5)
    assert torch.autograd.gradcheck(
        lambda p: ops.pillar_decorations(p, index, coarse, check=False),
        (points.requires_grad_(),))


@pytest.mark.parametrize("device", DEVICES)
def test_opcheck_with_check_false(rng, device):
    points = torch.from_numpy(random_cloud(rng, 300)).to(device)
    index = ops.pillar_index_bounded(points, GRID, 1, 150)
    feats = torch.randn(300, 6, device=device, requires_grad=True)
    order = torch.arange(300, device=device)
    polar, low, high, shape, offset = GRID.schema_args()
    for check in (True, False):
        torch.library.opcheck(torch.ops.polarstream.segment_max.default,
                              (feats, order, index.offsets, check))
        torch.library.opcheck(torch.ops.polarstream.segment_sum.default,
                              (feats, order, index.offsets, check))
        torch.library.opcheck(torch.ops.polarstream.pillar_decorations.default,
                              (points, index.inverse, index.coords, index.order, index.offsets,
                               polar, low, high, shape, offset, check))
        pillar_feats = torch.randn(150, 4, device=device, requires_grad=True)
        torch.library.opcheck(torch.ops.polarstream.scatter_to_canvas.default,
                              (pillar_feats, index.coords, 1, *GRID.shape, False, check))


@requires_cuda
def test_unchecked_ops_never_synchronise_on_cuda(rng):
    points = torch.from_numpy(random_cloud(rng, 20000)).cuda()
    index = ops.pillar_index_bounded(points, GRID, 1, 8000)
    feats = torch.randn(20000, 32, device="cuda")
    order = torch.arange(20000, device="cuda")

    def step():
        dec = ops.pillar_decorations(points, index, GRID, check=False)
        pooled, _ = torch.ops.polarstream.segment_max(feats, order, index.offsets, False)
        torch.ops.polarstream.segment_sum(feats, order, index.offsets, False)
        return dec, ops.scatter_to_canvas(pooled, index.coords, 1, *GRID.shape, check=False)

    step()
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        step()
    finally:
        torch.cuda.set_sync_debug_mode("default")


@requires_cuda
def test_unchecked_malformed_segments_agree_with_cpu(rng):
    n, m = 50, 40
    feats = torch.from_numpy(rng.standard_normal((n, 33))).float()
    for _ in range(10):
        order, offsets = malformed_segments(rng, n, m)
        cpu = torch.ops.polarstream.segment_max(feats, order, offsets, False)
        gpu = torch.ops.polarstream.segment_max(feats.cuda(), order.cuda(), offsets.cuda(), False)
        for a, b in zip(cpu, gpu):
            assert torch.equal(a, b.cpu())
        cpu = torch.ops.polarstream.segment_sum(feats.double(), order, offsets, False)
        gpu = torch.ops.polarstream.segment_sum(feats.double().cuda(), order.cuda(),
                                                offsets.cuda(), False)
        assert torch.equal(cpu, gpu.cpu())
