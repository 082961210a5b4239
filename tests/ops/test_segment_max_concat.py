"""segment_max_concat (each row beside its pillar's max, rows grouped by pillar) against a NumPy
loop over the pillars: random segments with empty pillars and rows of no pillar, NaN and -inf,
every dtype, vector widths and lane splits on CUDA, bad offsets checked and unchecked, autograd
and opcheck, and the pillar net's inference path against its differentiable one."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from devices import DEVICES, requires_cuda
from polarstream import ops

DTYPES = [torch.float64, torch.float32, torch.float16, torch.bfloat16]


def random_rows(rng, n, m, channels, dtype, covered=None):
    """Features [n, C] (some NaN and -inf) and offsets [m + 1] from 0 over the first ``covered``
    rows (default: a random prefix) in random, possibly empty, segments."""
    feats = rng.standard_normal((n, channels))
    feats[rng.random((n, channels)) < 0.02] = np.nan
    feats[rng.random((n, channels)) < 0.02] = -np.inf
    covered = rng.integers(0, n + 1) if covered is None else covered
    cuts = np.sort(rng.integers(0, covered + 1, max(m - 1, 0)))
    offsets = np.concatenate(([0], cuts, [covered])) if m else np.array([0])
    return torch.from_numpy(feats).to(dtype), torch.from_numpy(offsets.astype(np.int64))


def reference(feats, offsets):
    """The NumPy loop: each row, then its pillar's channel maxima (NaN wins) or zeros."""
    values = feats.double().numpy()
    n, c = values.shape
    pooled = np.zeros((n, c))
    for begin, end in zip(offsets[:-1].tolist(), offsets[1:].tolist()):
        if end > begin:
            segment = values[begin:end]
            best = segment.max(0)  # NaN propagates
            pooled[begin:end] = best
    return np.concatenate((values, pooled), 1)


INT_VIEW = {torch.float64: torch.int64, torch.float32: torch.int32, torch.float16: torch.int16,
            torch.bfloat16: torch.int16}
TIES = np.array([0.0, -0.0, 1.0, -1.0, np.nan, 2.0])  # signed zeros, repeats and NaN


def tied_rows(rng, n, m, channels, dtype):
    """Rows of TIES values in random segments: equal maxima in most pillars."""
    _, offsets = random_rows(rng, n, m, channels, dtype)
    feats = torch.from_numpy(TIES[rng.integers(0, len(TIES), (n, channels))]).to(dtype)
    return feats, offsets


def first_wins(feats, offsets):
    """The reference in the feats' dtype from one pass over each pillar's rows in order (float64
    NumPy, which keeps the sign of zero): the first of equal values and the first NaN stay."""
    values = feats.double().numpy()
    pooled = np.zeros_like(values)
    for begin, end in zip(offsets[:-1].tolist(), offsets[1:].tolist()):
        if end > begin:
            best = values[begin].copy()
            for v in values[begin + 1:end]:
                best = np.where(~np.isnan(best) & (np.isnan(v) | (v > best)), v, best)
            pooled[begin:end] = best
    return torch.cat((feats, torch.from_numpy(pooled).to(feats.dtype)), 1)


def bits(t):
    """``t`` as its raw bits, so that +0 and -0 differ; every NaN made the same one first (a
    conversion through float32 need not keep a NaN's payload)."""
    t = t.cpu()
    return t.masked_fill(t.isnan(), float("nan")).contiguous().view(INT_VIEW[t.dtype])


def check_equal(got, feats, offsets):
    assert got.dtype == feats.dtype and got.shape == (feats.shape[0], 2 * feats.shape[1])
    assert got.is_contiguous()
    np.testing.assert_array_equal(got.cpu().double().numpy(), reference(feats, offsets))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", DTYPES)
def test_matches_the_reference(rng, device, dtype):
    for n, m, channels, covered in ((3000, 700, 32, 2900), (500, 40, 7, None), (200, 30, 33, 200),
                                    (300, 1, 64, 300), (64, 64, 128, 64), (0, 10, 4, 0),
                                    (50, 0, 4, 0), (40, 5, 0, 30)):
        feats, offsets = random_rows(rng, n, m, channels, dtype, covered)
        got = ops.segment_max_concat(feats.to(device), offsets.to(device))
        check_equal(got, feats, offsets)


@settings(max_examples=40, deadline=None, database=None)
@given(n=st.integers(0, 300), m=st.integers(0, 80), channels=st.integers(0, 70),
       dtype=st.sampled_from(DTYPES), seed=st.integers(0, 2**32 - 1))
def test_property_equals_the_reference(n, m, channels, dtype, seed):
    feats, offsets = random_rows(np.random.default_rng(seed), n, m, channels, dtype)
    check_equal(ops.segment_max_concat(feats, offsets), feats, offsets)


@settings(max_examples=40, deadline=None, database=None)
@given(n=st.integers(0, 200), m=st.integers(0, 40), channels=st.integers(1, 40),
       dtype=st.sampled_from(DTYPES), seed=st.integers(0, 2**32 - 1))
def test_property_keeps_the_first_of_equal_maxima_bit_for_bit(n, m, channels, dtype, seed):
    feats, offsets = tied_rows(np.random.default_rng(seed), n, m, channels, dtype)
    got = ops.segment_max_concat(feats, offsets)
    assert torch.equal(bits(got), bits(first_wins(feats, offsets)))


def test_non_contiguous_features(rng):
    feats, offsets = random_rows(rng, 300, 20, 6, torch.float32)
    strided = torch.stack((feats, feats), -1)[..., 0]
    assert not strided.is_contiguous()
    check_equal(ops.segment_max_concat(strided, offsets), feats, offsets)


def test_equals_max_gather_and_cat_on_the_pillars_rows(rng):
    """The composition it replaces in the pillar net, on the rows of a pillar."""
    feats, offsets = random_rows(rng, 1000, 90, 16, torch.float32)
    covered = int(offsets[-1])
    pillar = torch.searchsorted(offsets[1:], torch.arange(covered), right=True)
    segments = ops.PillarSegments(torch.arange(covered), offsets)
    pooled = ops.dynamic_scatter(feats[:covered], pillar, 90, "max", segments, argmax=False)
    want = torch.cat((feats[:covered], pooled.index_select(0, pillar)), 1)
    got = ops.segment_max_concat(feats, offsets)
    torch.testing.assert_close(got[:covered], want, rtol=0, atol=0, equal_nan=True)


def test_bad_input_raises_clear_errors(rng):
    feats, offsets = random_rows(rng, 100, 10, 3, torch.float32, covered=90)
    for bad, message in ((offsets + 1, "offsets must start at 0"),
                         (torch.cat((offsets[:-1], offsets[-1:] + 20)),
                          r"end at most at feats.size\(0\) = 100, got 0 and 110"),
                         (torch.tensor([0, 50, 20, 90]), "offsets must be non-decreasing")):
        with pytest.raises(RuntimeError, match=message):
            ops.segment_max_concat(feats, bad)
    with pytest.raises(RuntimeError, match="offsets must be Long"):
        ops.segment_max_concat(feats, offsets.int())
    with pytest.raises(RuntimeError, match="offsets must have 1 dimensions"):
        ops.segment_max_concat(feats, offsets[None])
    with pytest.raises(RuntimeError, match="offsets must have num_pillars"):
        ops.segment_max_concat(feats, offsets[:0])
    with pytest.raises(RuntimeError, match="feats must have 2 dimensions"):
        ops.segment_max_concat(feats[:, 0], offsets)
    with pytest.raises(RuntimeError, match="feats must be a floating point tensor"):
        ops.segment_max_concat(feats.long(), offsets)


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=25, deadline=None, database=None)
@given(n=st.integers(1, 200), m=st.integers(0, 40), channels=st.integers(1, 40),
       seed=st.integers(0, 2**32 - 1))
def test_unchecked_malformed_offsets_stay_in_bounds(device, n, m, channels, seed):
    """Any int64 offsets with check=False: every row still holds its own values first, and the
    rest of the output is written (no uninitialised memory: only values of feats or zeros)."""
    rng = np.random.default_rng(seed)
    feats = torch.from_numpy(rng.standard_normal((n, channels))).float()
    offsets = torch.from_numpy(rng.choice(np.array([-2**62, -1, 0, 1, n // 2, n, n + 1, 2**62]),
                                          m + 1)).long()
    got = ops.segment_max_concat(feats.to(device), offsets.to(device), check=False).cpu()
    assert torch.equal(got[:, :channels], feats)
    values = set(feats.flatten().tolist()) | {0.0}
    assert set(got[:, channels:].flatten().tolist()) <= values


def test_it_refuses_a_gradient(rng):
    feats, offsets = random_rows(rng, 100, 10, 3, torch.float64)
    with pytest.raises(RuntimeError, match="segment_max_concat has no gradient"):
        ops.segment_max_concat(feats.requires_grad_(), offsets)
    with torch.no_grad():
        assert ops.segment_max_concat(feats, offsets).shape == (100, 6)


@pytest.mark.parametrize("device", DEVICES)
def test_opcheck(rng, device):
    feats, offsets = random_rows(rng, 200, 20, 5, torch.float32)
    feats = torch.nan_to_num(feats)  # opcheck compares outputs without equal_nan
    torch.library.opcheck(torch.ops.polarstream.segment_max_concat.default,
                          (feats.to(device), offsets.to(device)))
    torch.library.opcheck(torch.ops.polarstream.segment_max_concat.default,
                          (feats.to(device), offsets.to(device), False))


@pytest.mark.parametrize("device", DEVICES)
def test_the_pillar_nets_inference_path_equals_its_differentiable_one(rng, device):
    from polarstream.models.pillars import pillar_canvas as module
    grid = ops.PolarGrid(range_bounds=(0.3, 50.0), azimuth_bounds=(-0.8, 0.8), shape=(64, 40))
    n = 4000
    points = torch.from_numpy(np.concatenate((
        rng.uniform((-10, -10, -4), (50, 50, 2), (n, 3)), rng.random((n, 2))), 1)).float()
    layer0 = torch.nn.Sequential(torch.nn.Linear(16, 32), torch.nn.ReLU()).to(device)
    layer1 = torch.nn.Sequential(torch.nn.Linear(64, 48), torch.nn.ReLU()).to(device)
    points = points.to(device)
    with_grad = module.bounded_pillar_canvas(layer0, layer1, points, grid).canvas
    assert with_grad.requires_grad
    with torch.no_grad():
        inference = module.bounded_pillar_canvas(layer0, layer1, points, grid).canvas
        trained_form = module.pillar_canvas(layer0, layer1, points, grid).canvas
    torch.testing.assert_close(inference, with_grad.detach(), rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(trained_form, with_grad.detach(), rtol=1e-6, atol=1e-6)
    assert inference.abs().sum() > 0


@requires_cuda
@pytest.mark.parametrize("dtype", DTYPES)
def test_cuda_matches_cpu_and_reads_nothing_back(rng, dtype):
    # channels of every vector width and lane split: 1 lane a row (8 bf16 / fp16 channels) to 32
    for n, m, channels, covered in ((60000, 15000, 32, 59000), (20000, 3000, 128, 20000),
                                    (5000, 700, 33, 4000), (3000, 100, 8, 3000),
                                    (2000, 50, 264, 1999), (100, 64, 1, 90), (5000, 2, 16, 5000)):
        feats, offsets = random_rows(rng, n, m, channels, dtype, covered)
        want = ops.segment_max_concat(feats, offsets)
        args = (feats.cuda(), offsets.cuda())
        torch.cuda.synchronize()
        torch.cuda.set_sync_debug_mode("error")
        try:
            got = ops.segment_max_concat(*args, check=False)
        finally:
            torch.cuda.set_sync_debug_mode("default")
        torch.testing.assert_close(got.cpu(), want, rtol=0, atol=0, equal_nan=True)
        # a misaligned view (one vector lane narrower) takes the narrower kernels
        odd = torch.empty(n * channels + 1, dtype=dtype, device="cuda")[1:].view(n, channels)
        odd.copy_(args[0])
        torch.testing.assert_close(ops.segment_max_concat(odd, args[1]).cpu(), want, rtol=0,
                                   atol=0, equal_nan=True)


@requires_cuda
@pytest.mark.parametrize("dtype", DTYPES)
def test_cuda_keeps_the_first_of_equal_maxima_bit_for_bit(rng, dtype):
    """The lane groups meet lower group first: +0 before -0 stays +0 and the first NaN stays, as
    on the CPU, at every vector width and lane split, in pillars long enough for every group."""
    for n, m, channels in ((4000, 20, 8), (4000, 30, 32), (3000, 10, 128), (2000, 40, 3),
                           (2000, 5, 264)):
        feats, offsets = tied_rows(rng, n, m, channels, dtype)
        want = ops.segment_max_concat(feats, offsets)
        assert torch.equal(bits(want), bits(first_wins(feats, offsets)))
        got = ops.segment_max_concat(feats.cuda(), offsets.cuda(), check=False)
        assert torch.equal(bits(got.cpu()), bits(want)), channels
