"""dynamic_scatter (max / mean / sum) against the NumPy reference, gradients and bad input."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from polarstream import ops
from pillar_reference import reference_segment_max, reference_segment_sum
from devices import DEVICES

TOLERANCE = {torch.float64: 1e-12, torch.float32: 1e-5, torch.float16: 2e-3, torch.bfloat16: 2e-2}


def random_inverse(rng, n, num_pillars, dropped=0.1):
    inverse = rng.integers(0, num_pillars, n)
    inverse[rng.random(n) < dropped] = -1
    return inverse


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", list(TOLERANCE))
@pytest.mark.parametrize("channels", [1, 7, 64, 130])
def test_max_matches_reference(rng, device, dtype, channels):
    n, m = 3000, 400
    feats = torch.from_numpy(rng.standard_normal((n, channels))).to(dtype)
    inverse = random_inverse(rng, n, m)
    out, argmax = ops.dynamic_scatter(feats.to(device), torch.from_numpy(inverse).to(device), m)
    want, want_arg = reference_segment_max(feats.double().numpy(), inverse, m)
    np.testing.assert_array_equal(out.cpu().double().numpy(), want)  # max is exact in any dtype
    np.testing.assert_array_equal(argmax.cpu().numpy(), want_arg)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", list(TOLERANCE))
@pytest.mark.parametrize("reduce", ["sum", "mean"])
def test_sum_and_mean_match_reference(rng, device, dtype, reduce):
    n, m, c = 4000, 300, 33
    feats = torch.from_numpy(rng.standard_normal((n, c))).to(dtype)
    inverse = random_inverse(rng, n, m)
    out = ops.dynamic_scatter(feats.to(device), torch.from_numpy(inverse).to(device), m, reduce)
    want = reference_segment_sum(feats.double().numpy(), inverse, m)
    if reduce == "mean":
        want /= np.maximum(np.bincount(inverse[inverse >= 0], minlength=m), 1)[:, None]
    tol = TOLERANCE[dtype] * 20
    np.testing.assert_allclose(out.cpu().double().numpy(), want, rtol=tol, atol=tol)


@pytest.mark.parametrize("device", DEVICES)
def test_ties_take_the_lowest_index_and_nan_propagates(rng, device):
    n, m, c = 2000, 50, 8
    feats = rng.integers(-2, 3, (n, c)).astype(np.float32)  # many ties
    feats[rng.random((n, c)) < 0.01] = np.nan
    feats[rng.random((n, c)) < 0.01] = -np.inf
    inverse = random_inverse(rng, n, m)
    out, argmax = ops.dynamic_scatter(torch.from_numpy(feats).to(device),
                                      torch.from_numpy(inverse).to(device), m)
    want, want_arg = reference_segment_max(feats, inverse, m)
    np.testing.assert_array_equal(out.cpu().numpy(), want)
    np.testing.assert_array_equal(argmax.cpu().numpy(), want_arg)
    assert np.isnan(want).any()
    mean = ops.dynamic_scatter(torch.from_numpy(feats).to(device),
                               torch.from_numpy(inverse).to(device), m, "mean")
    assert torch.equal(torch.isnan(mean).cpu(), torch.from_numpy(np.isnan(want)))


@pytest.mark.parametrize("device", DEVICES)
def test_empty_inputs_and_empty_pillars(device):
    feats = torch.zeros(0, 4, device=device)
    inverse = torch.zeros(0, dtype=torch.long, device=device)
    out, argmax = ops.dynamic_scatter(feats, inverse, 0)
    assert out.shape == (0, 4) and argmax.shape == (0, 4)
    feats = torch.ones(3, 2, device=device)
    inverse = torch.tensor([2, -1, 2], device=device)
    out, argmax = ops.dynamic_scatter(feats, inverse, 4)
    assert out.cpu().tolist() == [[0, 0], [0, 0], [1, 1], [0, 0]]
    assert argmax.cpu().tolist() == [[-1, -1], [-1, -1], [0, 0], [-1, -1]]
    assert ops.dynamic_scatter(feats, inverse, 4, "mean").cpu()[2].tolist() == [1, 1]
    all_dropped = torch.full((3,), -1, device=device)
    assert ops.dynamic_scatter(feats, all_dropped, 2, "sum").abs().sum() == 0


@pytest.mark.parametrize("device", DEVICES)
def test_precomputed_segments_and_non_contiguous_feats(rng, device):
    points = torch.from_numpy(rng.uniform(-40, 40, (5000, 3)).astype(np.float32)).to(device)
    index = ops.pillar_index(points, ops.PAPER_POLAR_GRID)
    feats = torch.randn(16, 5000, device=device).t()  # non-contiguous
    segments = ops.PillarSegments(index.order, index.offsets)
    fast = ops.dynamic_scatter(feats, index.inverse, index.num_pillars, segments=segments)
    slow = ops.dynamic_scatter(feats.contiguous(), index.inverse, index.num_pillars)
    assert torch.equal(fast[0], slow[0]) and torch.equal(fast[1], slow[1])


@pytest.mark.parametrize("reduce", ["max", "mean", "sum"])
def test_gradcheck_float64(rng, reduce):
    n, m, c = 60, 9, 3
    feats = torch.from_numpy(rng.standard_normal((n, c))).requires_grad_()
    inverse = torch.from_numpy(random_inverse(rng, n, m))

    def fn(f):
        result = ops.dynamic_scatter(f, inverse, m, reduce)
        return result[0] if reduce == "max" else result

    assert torch.autograd.gradcheck(fn, (feats,))
    assert torch.autograd.gradgradcheck(fn, (feats,))


def test_max_gradient_goes_to_the_lowest_tied_index():
    feats = torch.tensor([[1.0], [3.0], [3.0], [2.0]], requires_grad=True)
    out, _ = ops.dynamic_scatter(feats, torch.tensor([0, 0, 0, 0]), 1)
    out.sum().backward()
    assert feats.grad.flatten().tolist() == [0.0, 1.0, 0.0, 0.0]


def test_segments_from_inverse(rng):
    inverse = random_inverse(rng, 1000, 37)
    order, offsets = ops.pillar_segments(torch.from_numpy(inverse), 37)
    kept = np.flatnonzero(inverse >= 0)
    np.testing.assert_array_equal(order.numpy(), kept[np.argsort(inverse[kept], kind="stable")])
    np.testing.assert_array_equal(np.diff(offsets.numpy()), np.bincount(inverse[kept], minlength=37))


@pytest.mark.parametrize("device", DEVICES)
def test_bad_input_raises_clear_errors(device):
    feats = torch.zeros(4, 2, device=device)
    with pytest.raises(RuntimeError, match="inverse must be -1 or in"):
        ops.dynamic_scatter(feats, torch.tensor([0, 5, 1, 1], device=device), 3)
    with pytest.raises(RuntimeError, match="inverse must be -1 or in"):
        ops.dynamic_scatter(feats, torch.tensor([0, -2, 1, 1], device=device), 3)
    with pytest.raises(ValueError, match="reduce must be"):
        ops.dynamic_scatter(feats, torch.zeros(4, dtype=torch.long, device=device), 1, "min")
    with pytest.raises(ValueError, match="feats must be"):
        ops.dynamic_scatter(feats, torch.zeros(3, dtype=torch.long, device=device), 1)
    with pytest.raises(RuntimeError, match="feats must be a floating point"):
        ops.dynamic_scatter(feats.long(), torch.zeros(4, dtype=torch.long, device=device), 1)
    with pytest.raises(RuntimeError, match="inverse must be int64 or int32"):
        ops.dynamic_scatter(feats, torch.zeros(4, device=device), 1)
    with pytest.raises(RuntimeError, match="num_pillars must be non-negative"):
        ops.dynamic_scatter(feats, torch.zeros(4, dtype=torch.long, device=device), -1)


MALFORMED_SEGMENTS = {  # (order, offsets) for 3 points, and the error they raise
    "offsets past order": ([0, 1], [0, 5], "offsets must start at 0 and end at most at order"),
    "offsets not from 0": ([0, 1], [1, 2], "offsets must start at 0 and end at most at order"),
    "decreasing offsets": ([0, 1, 2], [0, 2, 1, 3], "offsets must be non-decreasing"),
    "order past the points": ([0, 7], [0, 2], r"entries of the segments must be point indices in \[0, 3\)"),
    "negative order": ([-1, 0], [0, 2], r"entries of the segments must be point indices in \[0, 3\)"),
}


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("case", sorted(MALFORMED_SEGMENTS))
def test_malformed_segments_raise_on_every_backend(device, case):
    # One check in the host function: CUDA read past order before, the CPU raised.
    order, offsets, message = MALFORMED_SEGMENTS[case]
    order = torch.tensor(order, device=device)
    offsets = torch.tensor(offsets, device=device)
    feats = torch.randn(3, 4, device=device)
    for op in (torch.ops.polarstream.segment_max, torch.ops.polarstream.segment_sum):
        with pytest.raises(RuntimeError, match=message):
            op(feats, order, offsets)
    points = torch.randn(3, 3, device=device)
    coords = torch.zeros(len(offsets) - 1, 3, dtype=torch.int32, device=device)
    inverse = torch.full((3,), -1, device=device)
    polar, low, high, shape, offset = ops.PAPER_CARTESIAN_GRID.schema_args()
    with pytest.raises(RuntimeError, match=message):
        torch.ops.polarstream.pillar_decorations(points, inverse, coords, order, offsets, polar,
                                                 low, high, shape, offset)


def segment_reference(feats, order, offsets):
    """(max, argmax, sum) of each segment, visiting order[offsets[p]:offsets[p + 1]] in turn."""
    m, c = len(offsets) - 1, feats.shape[1]
    out, argmax, total = np.zeros((m, c)), np.full((m, c), -1), np.zeros((m, c))
    for p in range(m):
        for k in range(c):
            for i in order[offsets[p]:offsets[p + 1]]:
                v = feats[i, k]
                if argmax[p, k] < 0 or (not math.isnan(out[p, k]) and (math.isnan(v) or v > out[p, k])):
                    out[p, k], argmax[p, k] = v, i
                total[p, k] += v
    return out, argmax, total


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=80, deadline=None, database=None)
@given(data=st.data(), n=st.integers(0, 5))
def test_segments_raise_iff_malformed_else_match_reference(device, data, n):
    value = st.one_of(st.floats(-10, 10), st.just(math.nan), st.just(-math.inf))
    feats = np.array(data.draw(st.lists(st.tuples(value, value), min_size=n, max_size=n)),
                     np.float64).reshape(n, 2)
    index = st.integers(0, 9).flatmap(lambda k: st.integers(0, max(n - 1, 0)) if k < 8
                                      else st.integers(-2, n + 2))
    order = data.draw(st.lists(index, max_size=6))
    ends = sorted(data.draw(st.lists(st.integers(0, len(order)), max_size=4)))
    offsets = [0] + ends + [len(order)]
    if data.draw(st.booleans()):  # break the offsets now and then
        offsets[data.draw(st.integers(0, len(offsets) - 1))] += data.draw(st.sampled_from([-2, -1, 1, 3]))
    # segments may end before order does; the entries after them are never read
    well_formed = (offsets[0] == 0 and offsets[-1] <= len(order)
                   and all(a <= b for a, b in zip(offsets, offsets[1:]))
                   and all(0 <= i < n for i in order[:max(offsets[-1], 0)]))
    args = (torch.from_numpy(feats).to(device), torch.tensor(order, dtype=torch.long, device=device),
            torch.tensor(offsets, dtype=torch.long, device=device))
    unchecked, unchecked_arg = torch.ops.polarstream.segment_max(*args, False)  # never out of bounds
    assert unchecked.shape == (len(offsets) - 1, 2)
    assert ((unchecked_arg >= -1) & (unchecked_arg < max(n, 1))).all()
    if not well_formed:
        with pytest.raises(RuntimeError, match="offsets must|segments must be point"):
            torch.ops.polarstream.segment_max(*args)
        with pytest.raises(RuntimeError, match="offsets must|segments must be point"):
            torch.ops.polarstream.segment_sum(*args)
        return
    out, argmax = torch.ops.polarstream.segment_max(*args)
    want, want_arg, want_sum = segment_reference(feats, order, offsets)
    np.testing.assert_array_equal(out.cpu().numpy(), want)
    np.testing.assert_array_equal(argmax.cpu().numpy(), want_arg)
    np.testing.assert_array_equal(torch.ops.polarstream.segment_sum(*args).cpu().numpy(), want_sum)
    np.testing.assert_array_equal(unchecked.cpu().numpy(), want)
    np.testing.assert_array_equal(unchecked_arg.cpu().numpy(), want_arg)
