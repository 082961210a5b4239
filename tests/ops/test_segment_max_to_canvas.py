"""The inference forms of the pillar max: segment_max_values (no argmax), and
segment_max_to_canvas (max and scatter in one pass) against the NumPy reference max placed into a
canvas, with NaN, empty pillars, unused and outside rows, both layouts, bad input and autograd."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from devices import DEVICES, requires_cuda
from pillar_reference import reference_segment_max
from polarstream import ops

DTYPES = [torch.float64, torch.float32, torch.float16, torch.bfloat16]


def random_pillars(rng, n, m, channels, dtype, height=9, width=11, batch_size=2):
    """Point features [n, C] (some NaN and -inf), their pillars (10 % dropped), the CSR segments
    and unique cells coords [m, 3] (some unused rows of batch -1)."""
    feats = rng.standard_normal((n, channels))
    feats[rng.random((n, channels)) < 0.02] = np.nan
    feats[rng.random((n, channels)) < 0.02] = -np.inf
    inverse = rng.integers(0, max(m, 1), n) if m else np.full(n, -1)
    inverse[rng.random(n) < 0.1] = -1
    cells = rng.choice(batch_size * height * width, m, replace=False)
    coords = np.stack((cells // (height * width), cells // width % height, cells % width), 1)
    coords[rng.random(m) < 0.1] = -1
    segments = ops.pillar_segments(torch.from_numpy(inverse), m)
    return (torch.from_numpy(feats).to(dtype), inverse, segments, torch.from_numpy(coords),
            (batch_size, height, width))


def reference_canvas(feats, inverse, coords, size):
    """The reference max of each pillar at its cell of a zero [B, C, H, W] canvas (float64)."""
    want, _ = reference_segment_max(feats.double().numpy(), inverse, coords.shape[0])
    canvas = np.zeros((size[0], feats.shape[1], size[1], size[2]))
    for (b, row, col), values in zip(coords.tolist(), want):
        if b >= 0:
            canvas[b, :, row, col] = values
    return canvas


def fused(feats, segments, coords, size, channels_last, device, check=True):
    on = ops.PillarSegments(segments.order.to(device), segments.offsets.to(device))
    return ops.segment_max_to_canvas(feats.to(device), on, coords.to(device), *size,
                                     channels_last=channels_last, check=check)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("channels_last", [False, True])
def test_canvas_matches_the_reference(rng, device, dtype, channels_last):
    for n, m, channels in ((3000, 150, 64), (500, 40, 7), (200, 30, 33), (0, 10, 4), (50, 0, 4)):
        feats, inverse, segments, coords, size = random_pillars(rng, n, m, channels, dtype)
        canvas = fused(feats, segments, coords, size, channels_last, device)
        assert canvas.dtype == dtype and canvas.shape == (size[0], channels, size[1], size[2])
        assert canvas.is_contiguous(memory_format=torch.channels_last if channels_last
                                    else torch.contiguous_format)
        np.testing.assert_array_equal(canvas.cpu().double().numpy(),
                                      reference_canvas(feats, inverse, coords, size))


@settings(max_examples=30, deadline=None, database=None)
@given(n=st.integers(0, 300), m=st.integers(0, 60), channels=st.integers(1, 70),
       channels_last=st.booleans(), seed=st.integers(0, 2**32 - 1))
def test_property_equals_max_then_scatter(n, m, channels, channels_last, seed):
    rng = np.random.default_rng(seed)
    feats, inverse, segments, coords, size = random_pillars(rng, n, m, channels, torch.float32)
    features, _ = ops.dynamic_scatter(feats, torch.from_numpy(inverse), m, "max", segments)
    want = ops.scatter_to_canvas(features, coords, *size, channels_last=channels_last)
    got = fused(feats, segments, coords, size, channels_last, "cpu")
    torch.testing.assert_close(got, want, rtol=0, atol=0, equal_nan=True)
    assert got.stride() == want.stride()


@pytest.mark.parametrize("device", DEVICES)
def test_rows_outside_the_canvas(rng, device):
    feats, inverse, segments, coords, size = random_pillars(rng, 400, 30, 5, torch.float32)
    bad = coords.clone()
    bad[3] = torch.tensor([0, size[1], 0])  # one row past the last
    with pytest.raises(RuntimeError, match=r"coords\[3\] = \(0, 9, 0\) is outside the canvas"):
        fused(feats, segments, bad, size, False, device)
    # unchecked: the row is skipped, as scatter_to_canvas skips it
    bad[5] = torch.tensor([2**40, 0, 0])
    got = fused(feats, segments, bad, size, False, device, check=False)
    skipped = coords.clone()
    skipped[[3, 5]] = -1
    np.testing.assert_array_equal(got.cpu().numpy(),
                                  reference_canvas(feats, inverse, skipped, size))


def test_non_contiguous_features(rng):
    feats, inverse, segments, coords, size = random_pillars(rng, 300, 20, 6, torch.float32)
    strided = torch.stack((feats, feats), -1)[..., 0]
    assert not strided.is_contiguous()
    np.testing.assert_array_equal(fused(strided, segments, coords, size, True, "cpu").numpy(),
                                  reference_canvas(feats, inverse, coords, size))


def test_bad_input_raises_clear_errors(rng):
    feats, inverse, segments, coords, size = random_pillars(rng, 100, 10, 3, torch.float32)
    with pytest.raises(RuntimeError, match=r"coords must have one row per pillar "
                       r"\(offsets gives 10\), got 9 rows"):
        fused(feats, segments, coords[:9], size, False, "cpu")
    with pytest.raises(RuntimeError, match="coords must be int64 or int32"):
        fused(feats, segments, coords.float(), size, False, "cpu")
    with pytest.raises(RuntimeError, match="non-negative"):
        fused(feats, segments, coords, (1, -1, 3), False, "cpu")
    broken = ops.PillarSegments(segments.order, segments.offsets.flip(0))
    with pytest.raises(RuntimeError, match="offsets"):
        fused(feats, broken, coords, size, False, "cpu")


def test_it_refuses_a_gradient(rng):
    feats, _, segments, coords, size = random_pillars(rng, 100, 10, 3, torch.float64)
    with pytest.raises(RuntimeError, match="segment_max_to_canvas has no gradient"):
        fused(feats.requires_grad_(), segments, coords, size, False, "cpu")
    with torch.no_grad():
        assert fused(feats, segments, coords, size, False, "cpu").shape[1] == 3


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("channels_last", [False, True])
def test_opcheck(rng, device, channels_last):
    feats, _, segments, coords, size = random_pillars(rng, 200, 20, 5, torch.float32)
    feats = torch.nan_to_num(feats)  # opcheck compares outputs without equal_nan
    torch.library.opcheck(torch.ops.polarstream.segment_max_to_canvas.default,
                          (feats.to(device), segments.order.to(device),
                           segments.offsets.to(device), coords.to(device), *size, channels_last))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", DTYPES)
def test_max_without_argmax_has_the_same_values(rng, device, dtype):
    feats, inverse, segments, _, _ = random_pillars(rng, 2000, 100, 40, dtype)
    on = dict(device=device)
    args = (feats.to(**on), torch.from_numpy(inverse).to(**on), 100, "max",
            ops.PillarSegments(segments.order.to(**on), segments.offsets.to(**on)))
    out, _ = ops.dynamic_scatter(*args)
    alone = ops.dynamic_scatter(*args, argmax=False)
    torch.testing.assert_close(alone, out, rtol=0, atol=0, equal_nan=True)
    raw = torch.ops.polarstream.segment_max_values(args[0], args[4].order, args[4].offsets)
    torch.testing.assert_close(raw, out, rtol=0, atol=0, equal_nan=True)


def test_max_without_argmax_keeps_its_gradient(rng):
    feats, inverse, segments, _, _ = random_pillars(rng, 300, 30, 4, torch.float64)
    feats = torch.nan_to_num(feats, nan=0.5, neginf=-3.0)
    index = torch.from_numpy(inverse)
    weights = torch.from_numpy(rng.standard_normal((30, 4)))
    grads = []
    for argmax in (True, False):
        leaf = feats.clone().requires_grad_()
        out = ops.dynamic_scatter(leaf, index, 30, "max", segments, argmax=argmax)
        (out[0] if argmax else out).mul(weights).sum().backward()
        grads.append(leaf.grad)
    assert torch.equal(grads[0], grads[1]) and grads[0].abs().sum() > 0
    # gradcheck away from ties (the filled NaN / -inf above tie on purpose): distinct values
    distinct = torch.from_numpy(rng.standard_normal((feats.shape[0], 2))).requires_grad_()
    torch.autograd.gradcheck(
        lambda x: ops.dynamic_scatter(x, index, 30, "max", segments, argmax=False), (distinct,))


@pytest.mark.parametrize("device", DEVICES)
def test_opcheck_without_argmax(rng, device):
    feats, _, segments, _, _ = random_pillars(rng, 200, 20, 5, torch.float32)
    feats = torch.nan_to_num(feats)  # opcheck compares outputs without equal_nan
    torch.library.opcheck(torch.ops.polarstream.segment_max_values.default,
                          (feats.to(device), segments.order.to(device),
                           segments.offsets.to(device)))


@requires_cuda
@pytest.mark.parametrize("channels_last", [False, True])
def test_cuda_matches_cpu_and_reads_nothing_back(rng, channels_last):
    for n, m, channels in ((20000, 3000, 64), (5000, 700, 33), (100, 64, 1)):
        feats, _, segments, coords, size = random_pillars(rng, n, m, channels, torch.bfloat16,
                                                          height=64, width=64)
        want = fused(feats, segments, coords, size, channels_last, "cpu")
        args = (feats.cuda(), ops.PillarSegments(segments.order.cuda(), segments.offsets.cuda()),
                coords.cuda())
        torch.cuda.synchronize()
        torch.cuda.set_sync_debug_mode("error")
        try:
            got = ops.segment_max_to_canvas(*args, *size, channels_last=channels_last,
                                            check=False)
        finally:
            torch.cuda.set_sync_debug_mode("default")
        torch.testing.assert_close(got.cpu(), want, rtol=0, atol=0, equal_nan=True)
