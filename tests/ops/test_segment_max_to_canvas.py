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


def unchecked_without_sync(args, size, channels_last):
    """``segment_max_to_canvas(*args, *size, check=False)`` on CUDA, failing on any host
    synchronisation."""
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        return ops.segment_max_to_canvas(*args, *size, channels_last=channels_last, check=False)
    finally:
        torch.cuda.set_sync_debug_mode("default")


@requires_cuda
@pytest.mark.parametrize("channels_last", [False, True])
def test_cuda_matches_cpu_and_reads_nothing_back(rng, channels_last):
    for n, m, channels in ((20000, 3000, 64), (5000, 700, 33), (100, 64, 1)):
        feats, _, segments, coords, size = random_pillars(rng, n, m, channels, torch.bfloat16,
                                                          height=64, width=64)
        want = fused(feats, segments, coords, size, channels_last, "cpu")
        args = (feats.cuda(), ops.PillarSegments(segments.order.cuda(), segments.offsets.cuda()),
                coords.cuda())
        got = unchecked_without_sync(args, size, channels_last)
        torch.testing.assert_close(got.cpu(), want, rtol=0, atol=0, equal_nan=True)


# --- rows already grouped by pillar: segments given as offsets alone ---------------------------

INT_VIEW = {torch.float64: torch.int64, torch.float32: torch.int32, torch.float16: torch.int16,
            torch.bfloat16: torch.int16}


def bits(t):
    """``t`` as its raw bits, so that +0 and -0 differ; every NaN made the same one first (a
    conversion through float32 need not keep a NaN's payload)."""
    t = t.cpu()
    return t.masked_fill(t.isnan(), float("nan")).contiguous().view(INT_VIEW[t.dtype])


def grouped_rows(feats, segments, padding=0):
    """The rows of ``feats`` in the order of ``segments`` (pillar p's rows at
    ``offsets[p]:offsets[p + 1]``), then ``padding`` rows of no pillar."""
    used = int(segments.offsets[-1])
    rows = feats.index_select(0, segments.order[:used])
    return torch.cat((rows, torch.randn(padding, feats.shape[1]).to(feats.dtype)))


def first_wins_canvas(feats, offsets, coords, size, channels_last):
    """The canvas of one pass over each pillar's grouped rows in order (float64 NumPy, which keeps
    the sign of zero): the first of equal values and the first NaN stay, as the kernels must keep
    them."""
    values = feats.double().numpy()
    canvas = torch.zeros(size[0], feats.shape[1], size[1], size[2], dtype=feats.dtype)
    for p, (b, row, col) in enumerate(coords.tolist()):
        begin, end = int(offsets[p]), int(offsets[p + 1])
        if b < 0 or end <= begin:
            continue
        best = values[begin].copy()
        for v in values[begin + 1:end]:
            take = ~np.isnan(best) & (np.isnan(v) | (v > best))
            best = np.where(take, v, best)
        canvas[b, :, row, col] = torch.from_numpy(best).to(feats.dtype)
    return canvas.contiguous(memory_format=torch.channels_last) if channels_last else canvas


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("channels_last", [False, True])
def test_grouped_rows_equal_the_ordered_form_bit_for_bit(rng, device, dtype, channels_last):
    for n, m, channels in ((3000, 150, 64), (2000, 90, 128), (500, 40, 7), (200, 30, 33),
                           (0, 10, 4), (50, 0, 8)):
        feats, _, segments, coords, size = random_pillars(rng, n, m, channels, dtype)
        want = fused(feats, segments, coords, size, channels_last, "cpu")
        rows = grouped_rows(feats, segments, padding=int(rng.integers(0, 5)))
        got = ops.segment_max_to_canvas(rows.to(device), segments.offsets.to(device),
                                        coords.to(device), *size, channels_last=channels_last)
        assert got.is_contiguous(memory_format=torch.channels_last if channels_last
                                 else torch.contiguous_format)
        assert torch.equal(bits(got.cpu()), bits(want))


@settings(max_examples=40, deadline=None, database=None)
@given(n=st.integers(0, 300), m=st.integers(0, 60), channels=st.integers(1, 70),
       channels_last=st.booleans(), dtype=st.sampled_from(DTYPES),
       seed=st.integers(0, 2**32 - 1))
def test_property_grouped_rows_keep_the_first_of_equal_values(n, m, channels, channels_last,
                                                              dtype, seed):
    """Signed zeros, NaN and repeated values in every pillar: the canvas holds the first of the
    equal maxima (+0 before -0 stays +0) and the first NaN, bit for bit."""
    rng = np.random.default_rng(seed)
    _, _, segments, coords, size = random_pillars(rng, n, m, channels, dtype)
    used = int(segments.offsets[-1])
    choices = np.array([0.0, -0.0, 1.0, -1.0, np.nan, 2.0])
    feats = torch.from_numpy(choices[rng.integers(0, len(choices), (used, channels))]).to(dtype)
    got = ops.segment_max_to_canvas(feats, segments.offsets, coords, *size,
                                    channels_last=channels_last)
    want = first_wins_canvas(feats, segments.offsets, coords, size, channels_last)
    assert torch.equal(bits(got), bits(want))


@pytest.mark.parametrize("device", DEVICES)
def test_grouped_rows_bad_offsets_raise_clear_errors(rng, device):
    feats, _, segments, coords, size = random_pillars(rng, 100, 10, 3, torch.float32)
    rows = grouped_rows(feats, segments).to(device)
    offsets, coords = segments.offsets.to(device), coords.to(device)
    call = lambda o, **kw: ops.segment_max_to_canvas(rows, o, coords, *size, **kw)  # noqa: E731
    with pytest.raises(RuntimeError, match="offsets must start at 0"):
        call(offsets + 1)
    with pytest.raises(RuntimeError, match=r"end at most at feats.size\(0\)"):
        call(offsets * 0 + offsets[-1] + 7 - torch.arange(len(offsets), device=device).flip(0))
    broken = torch.zeros_like(offsets)
    broken[1] = 2  # 0, 2, 0, ...: starts at 0 and ends inside the rows, but decreases
    with pytest.raises(RuntimeError, match="offsets must be non-decreasing"):
        call(broken)
    with pytest.raises(RuntimeError, match="offsets must be Long, got Int"):
        call(offsets.int())
    with pytest.raises(RuntimeError, match="offsets"):
        call(offsets[:, None])
    with pytest.raises(RuntimeError, match="coords must have one row per pillar"):
        call(offsets[:-1])


@pytest.mark.parametrize("seed", range(3))
def test_grouped_rows_unchecked_malformed_offsets_stay_in_bounds_on_every_backend(seed):
    """Unchecked offsets that start late, decrease and end past the rows: every backend clamps
    them the same way (csrc/segments.h), so the canvases agree bit for bit."""
    rng = np.random.default_rng(seed)
    n, m, channels = 300, 40, 16
    feats = torch.from_numpy(rng.standard_normal((n, channels))).float()
    offsets = torch.from_numpy(np.sort(rng.integers(-20, n + 50, m + 1)))
    offsets[[3, 7]] = offsets[[7, 3]]  # out of order
    cells = rng.choice(2 * 9 * 11, m, replace=False)
    coords = torch.from_numpy(np.stack((cells // 99, cells // 11 % 9, cells % 11), 1))
    outs = [ops.segment_max_to_canvas(feats.to(d), offsets.to(d), coords.to(d), 2, 9, 11,
                                      channels_last=last, check=False).cpu()
            for d in DEVICES for last in (False, True)]
    assert all(torch.isfinite(o).all() for o in outs)
    assert all(torch.equal(bits(o), bits(outs[0])) for o in outs[1:])


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("channels_last", [False, True])
def test_opcheck_grouped_rows(rng, device, channels_last):
    feats, _, segments, coords, size = random_pillars(rng, 200, 20, 8, torch.float32)
    rows = torch.nan_to_num(grouped_rows(feats, segments, padding=3))
    torch.library.opcheck(torch.ops.polarstream.segment_max_to_canvas.default,
                          (rows.to(device), None, segments.offsets.to(device),
                           coords.to(device), *size, channels_last))


@requires_cuda
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("channels_last", [False, True])
def test_cuda_grouped_rows_match_cpu_bit_for_bit_at_every_vector_width(rng, dtype,
                                                                       channels_last):
    """Every vector width and lane split (1 to 256 channels, aligned and misaligned rows), signed
    zeros, NaN and pillars of up to a few hundred rows, with nothing read back."""
    choices = np.array([0.0, -0.0, 1.0, np.nan, -np.inf])
    for channels in (1, 2, 3, 4, 8, 16, 24, 33, 64, 128, 256):
        feats, _, segments, coords, size = random_pillars(rng, 6000, 40, channels, dtype,
                                                          height=16, width=16)
        rows = grouped_rows(feats, segments, padding=2)
        mixed = torch.from_numpy(choices[rng.integers(0, len(choices), rows.shape)]).to(dtype)
        rows = torch.where(torch.from_numpy(rng.random(rows.shape) < 0.5), mixed, rows)
        want = ops.segment_max_to_canvas(rows, segments.offsets, coords, *size,
                                         channels_last=channels_last)
        for shifted in (False, True):
            on = rows.cuda()
            if shifted:
                storage = torch.zeros(on.numel() + 1, dtype=dtype, device="cuda")
                on = storage[1:].view(rows.shape).copy_(on)
            got = unchecked_without_sync((on, segments.offsets.cuda(), coords.cuda()), size,
                                         channels_last)
            assert torch.equal(bits(got.cpu()), bits(want)), (channels, shifted)
