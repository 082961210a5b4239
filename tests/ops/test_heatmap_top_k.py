"""heatmap_top_k against an independent NumPy ranking (descending score, equal scores by index,
NaN first) and against torch.sigmoid + torch.topk, with ties, special values, batches, every
size from k = 0 to all entries, the fallback paths and bad arguments."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from devices import DEVICES, requires_cuda
from polarstream import ops

MAX_KERNEL_ENTRIES = 8192  # entries a sample the CUDA kernel takes (more run torch.topk)


def reference(heatmap, k):
    """(scores [B, k], index [B, k]) by a stable NumPy sort of the sigmoid scores, computed by
    torch on the same device (so that the values are the op's), NaN first."""
    scores = torch.sigmoid(heatmap).reshape(heatmap.shape[0], -1).cpu().numpy()
    values, indices = [], []
    for row in scores:
        nan = np.isnan(row)
        key = np.where(nan, np.inf, row)  # NaN above everything
        order = np.lexsort((np.arange(len(row)), -key.astype(np.float64)))[:k]
        indices.append(order)
        values.append(row[order])
    batch = heatmap.shape[0]
    return (np.array(values).reshape(batch, k), np.array(indices, dtype=np.int64).reshape(batch, k))


def random_heatmap(gen, shape, device, dtype=torch.float32, ties=False, special=False):
    """Logits with distinct scores (a shuffled ramp whose sigmoids are far apart in float32),
    or with many equal ones (``ties``), and optionally NaN, +-inf and saturating values."""
    count = int(np.prod(shape))
    if ties:
        logits = torch.randint(-3, 3, shape, generator=gen).double()
    else:
        ramp = (torch.arange(count, dtype=torch.float64) - count / 2) * (10.0 / max(count, 1))
        logits = ramp[torch.randperm(count, generator=gen)].reshape(shape)
    if special:
        mask = torch.rand(shape, generator=gen)
        logits[mask < 0.03] = float("nan")
        logits[(mask >= 0.03) & (mask < 0.06)] = float("inf")
        logits[(mask >= 0.06) & (mask < 0.09)] = -float("inf")
        logits[(mask >= 0.09) & (mask < 0.12)] = 40.0  # sigmoid saturates to 1: ties
    return logits.to(device=device, dtype=dtype)


def check(heatmap, k, exact_ties):
    """The op's scores equal the reference's; its indices too when ``exact_ties`` (else every
    index carries the score reported beside it)."""
    got = ops.heatmap_top_k(heatmap, k)
    assert got.scores.shape == (heatmap.shape[0], k) and got.index.dtype == torch.int64
    values, indices = reference(heatmap, k)
    np.testing.assert_array_equal(got.scores.cpu().numpy(), values)
    if exact_ties:
        np.testing.assert_array_equal(got.index.cpu().numpy(), indices)
    else:
        flat = torch.sigmoid(heatmap).reshape(heatmap.shape[0], -1)
        np.testing.assert_array_equal(flat.gather(1, got.index).cpu().numpy(), values)
        assert all(len(set(row)) == k for row in got.index.cpu().tolist())
    return got


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("kind", ["plain", "ties", "special"])
@pytest.mark.parametrize("k", [1, 7, 100, 1000])
def test_top_k_matches_the_reference(seed, device, kind, k):
    gen = torch.Generator().manual_seed(seed)
    heatmap = random_heatmap(gen, (2, 10, 16, 32), device, ties=kind == "ties",
                             special=kind == "special")
    # the GPU's one-block kernel orders ties by index; the CPU's torch.topk in its own way
    got = check(heatmap, k, exact_ties=device == "cuda" or kind == "plain")
    if kind == "plain":  # distinct scores: torch.topk's indices too
        want = torch.sigmoid(heatmap).reshape(2, -1).topk(k, dim=1)
        torch.testing.assert_close(got.index, want.indices, rtol=0, atol=0)


@pytest.mark.parametrize("device", DEVICES)
def test_every_k_from_none_to_all_entries(seed, device):
    gen = torch.Generator().manual_seed(seed)
    heatmap = random_heatmap(gen, (1, 3, 5, 7), device, ties=True)
    for k in range(0, 106):
        check(heatmap, k, exact_ties=device == "cuda")
    with pytest.raises(ValueError, match=r"k must lie in \[0, C \* H \* W\] = \[0, 105\]"):
        ops.heatmap_top_k(heatmap, 106)
    with pytest.raises(ValueError, match="k must lie"):
        ops.heatmap_top_k(heatmap, -1)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float16, torch.bfloat16])
def test_other_dtypes_equal_sigmoid_then_topk(seed, device, dtype):
    gen = torch.Generator().manual_seed(seed)
    heatmap = random_heatmap(gen, (2, 4, 8, 8), device, dtype)
    got = ops.heatmap_top_k(heatmap, 50)
    want = torch.sigmoid(heatmap).reshape(2, -1).topk(50, dim=1)
    assert got.scores.dtype == dtype
    torch.testing.assert_close(got.scores, want.values, rtol=0, atol=0)
    flat = torch.sigmoid(heatmap).reshape(2, -1)
    torch.testing.assert_close(flat.gather(1, got.index), want.values, rtol=0, atol=0)


@pytest.mark.parametrize("device", DEVICES)
def test_non_contiguous_maps_and_bad_arguments(seed, device):
    gen = torch.Generator().manual_seed(seed)
    merged = random_heatmap(gen, (2, 12, 6, 9), device)
    heatmap = merged[:, 2:9].contiguous(memory_format=torch.channels_last)[:, :, :, 1:]
    check(heatmap, 40, exact_ties=True)
    with pytest.raises((ValueError, RuntimeError), match="heatmap"):
        ops.heatmap_top_k(heatmap[0], 3)
    with pytest.raises((ValueError, RuntimeError), match="heatmap"):
        ops.heatmap_top_k(heatmap.long(), 3)


@pytest.mark.parametrize("device", DEVICES)
def test_opcheck(seed, device):
    gen = torch.Generator().manual_seed(seed)
    heatmap = random_heatmap(gen, (2, 3, 4, 5), device)
    torch.library.opcheck(torch.ops.polarstream.heatmap_top_k.default, (heatmap, 9))


@requires_cuda
def test_large_maps_and_k_take_the_torch_path(seed):
    gen = torch.Generator().manual_seed(seed)
    big = random_heatmap(gen, (1, 10, 128, 128), "cuda")  # 163840 entries: n = 1's heat map
    got = check(big, 1000, exact_ties=False)
    torch.testing.assert_close(got.scores, torch.sigmoid(big).reshape(1, -1).topk(1000).values,
                               rtol=0, atol=0)
    check(random_heatmap(gen, (1, 10, 32, 32), "cuda"), 3000, exact_ties=False)
    # just past the kernel's limit (kMaxKernelEntries, csrc/cuda/heatmap_top_k.cu), and a sector
    # of n = 4 on the paper's grid: torch's order of equal scores
    for shape in ((2, 1, 1, MAX_KERNEL_ENTRIES + 1), (1, 10, 32, 128)):
        check(random_heatmap(gen, shape, "cuda", ties=True), 1000, exact_ties=False)
    check(random_heatmap(gen, (2, 1, 1, MAX_KERNEL_ENTRIES), "cuda", ties=True), 1000,
          exact_ties=True)


@requires_cuda
@settings(max_examples=60, deadline=None)
@given(batch=st.integers(1, 3), classes=st.integers(1, 10), rows=st.integers(1, 16),
       cols=st.integers(1, MAX_KERNEL_ENTRIES // 160), ties=st.booleans(),
       special=st.booleans(), seed=st.integers(0, 2**31 - 1), fraction=st.floats(0.0, 1.0))
def test_cuda_kernel_matches_the_reference(batch, classes, rows, cols, ties, special, seed,
                                           fraction):
    gen = torch.Generator().manual_seed(seed)
    heatmap = random_heatmap(gen, (batch, classes, rows, cols), "cuda", ties=ties,
                             special=special)
    entries = classes * rows * cols
    check(heatmap, min(2048, int(round(fraction * entries))), exact_ties=True)


@settings(max_examples=40, deadline=None)
@given(batch=st.integers(1, 3), classes=st.integers(1, 6), rows=st.integers(1, 12),
       cols=st.integers(1, 40), ties=st.booleans(), special=st.booleans(),
       seed=st.integers(0, 2**31 - 1), fraction=st.floats(0.0, 1.0))
def test_any_map_matches_the_reference(batch, classes, rows, cols, ties, special, seed, fraction):
    """Random shapes, ties and special values on every device: the reference's scores, and on a
    GPU its indices too (on the CPU, torch.topk's order of equal scores)."""
    gen = torch.Generator().manual_seed(seed)
    for device in DEVICES:
        heatmap = random_heatmap(gen, (batch, classes, rows, cols), device, ties=ties,
                                 special=special)
        k = int(round(fraction * classes * rows * cols))
        check(heatmap, k, exact_ties=device == "cuda" or not (ties or special))
