"""box_iou_bev against the NumPy clipping reference (and shapely), degenerate cases, errors."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

import box_reference as ref
from devices import DEVICES, requires_cuda
from polarstream.ops import box_iou_bev

TOL = {torch.float64: 1e-9, torch.float32: 2e-5}


def t(array, device="cpu", dtype=torch.float32):
    return torch.as_tensor(np.asarray(array, dtype=np.float64), dtype=dtype, device=device)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_random_boxes_match_reference(rng, device, dtype):
    a, b = ref.random_boxes(rng, 150), ref.random_boxes(rng, 120)
    ta, tb = t(a, device, dtype), t(b, device, dtype)
    # The reference sees exactly the values the kernel sees.
    expected = ref.iou_matrix(ta.double(), tb.double())
    got = box_iou_bev(ta, tb)
    assert got.dtype == dtype and got.shape == (150, 120)
    assert (expected > 0).mean() > 0.1  # the case exercises real overlaps
    np.testing.assert_allclose(got.cpu().double().numpy(), expected, rtol=0, atol=TOL[dtype])


FIELD = st.one_of(st.floats(-8, 8), st.floats(1e-3, 20),
                  st.sampled_from([0.0, -0.0, 1e-30, 1e30, -1e30, math.inf, -math.inf, math.nan]))


@settings(max_examples=100, deadline=None, database=None)
@given(rows=st.lists(st.tuples(FIELD, FIELD, FIELD, FIELD, FIELD), min_size=1, max_size=6),
       iof=st.booleans())
def test_float64_overlaps_round_like_the_rounding_reference(rows, iof):
    # Bit for bit, special values included: the CPU compiles the geometry without contraction.
    boxes = torch.tensor(rows, dtype=torch.float64)
    got = box_iou_bev(boxes, boxes, mode="iof" if iof else "iou")
    np.testing.assert_array_equal(got.numpy(), ref.iou_matrix_as_kernels(rows, rows, iof))


def test_reference_agrees_with_shapely(rng):
    shapely = pytest.importorskip("shapely.geometry")
    a, b = ref.random_boxes(rng, 40), ref.random_boxes(rng, 40)
    ca, cb = ref.corners(a), ref.corners(b)
    expected = np.zeros((40, 40))
    for i in range(40):
        for j in range(40):
            pa, pb = shapely.Polygon(ca[i]), shapely.Polygon(cb[j])
            inter = pa.intersection(pb).area
            expected[i, j] = inter / (pa.area + pb.area - inter)
    np.testing.assert_allclose(ref.iou_matrix(a, b), expected, atol=1e-10)
    np.testing.assert_allclose(box_iou_bev(t(a, dtype=torch.float64), t(b, dtype=torch.float64)).numpy(),
                               expected, atol=1e-10)


def test_seven_dof_and_strided_inputs_equal_five_dof(rng):
    seven = t(ref.random_boxes(rng, 50, seven=True))
    five = seven[:, [0, 1, 3, 4, 6]].contiguous()
    expected = box_iou_bev(five, five)
    torch.testing.assert_close(box_iou_bev(seven, seven), expected, rtol=0, atol=0)
    transposed = five.t().contiguous().t()  # column-major
    assert not transposed.is_contiguous()
    padded = torch.cat((five, torch.ones(len(five), 3)), dim=1)[:, :5]  # row stride 8
    torch.testing.assert_close(box_iou_bev(transposed, padded), expected, rtol=0, atol=0)
    torch.testing.assert_close(box_iou_bev(five[::2], five), expected[::2], rtol=0, atol=0)


@pytest.mark.parametrize("device", DEVICES)
def test_aligned_and_iof(rng, device):
    a, b = ref.random_boxes(rng, 200, spread=1.0), ref.random_boxes(rng, 200, spread=1.0)
    ta, tb = t(a, device, torch.float64), t(b, device, torch.float64)
    np.testing.assert_allclose(box_iou_bev(ta, tb, aligned=True).cpu().numpy(),
                               ref.overlap_pairs(a, b), atol=1e-9)
    np.testing.assert_allclose(box_iou_bev(ta, tb, mode="iof").cpu().numpy(),
                               ref.iou_matrix(a, b, iof=True), atol=1e-9)
    np.testing.assert_allclose(box_iou_bev(ta, tb, aligned=True, mode="iof").cpu().numpy(),
                               ref.overlap_pairs(a, b, iof=True), atol=1e-9)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_degenerate_cases(device, dtype):
    big = 2e5 if dtype == torch.float32 else 1e9
    cases = [  # (box a, box b, exact IoU)
        ([0, 0, 4, 2, 0.3], [0, 0, 4, 2, 0.3], 1.0),                     # identical
        ([0, 0, 4, 2, 0.0], [0, 0, 4, 2, math.pi], 1.0),                 # same box, flipped heading
        ([0, 0, 4, 2, 0.0], [0, 0, 2, 4, math.pi / 2], 1.0),             # same box, swapped sides
        ([0, 0, 2, 2, 0.0], [2, 0, 2, 2, 0.0], 0.0),                     # touching edges
        ([0, 0, 2, 2, 0.0], [2, 2, 2, 2, 0.0], 0.0),                     # touching corners
        ([0, 0, 2, 2, 0.0], [1, 0, 2, 2, 0.0], 1 / 3),                   # half overlap
        ([0, 0, 4, 4, 0.0], [0.5, 0.5, 1, 1, 0.7], 1 / 16),              # contained
        ([0, 0, 0, 2, 0.0], [0, 0, 2, 2, 0.0], 0.0),                     # zero length
        ([0, 0, 0, 0, 0.0], [0, 0, 0, 0, 0.0], 0.0),                     # both empty
        ([0, 0, -2, 2, 0.0], [0, 0, 2, 2, 0.0], 0.0),                    # negative size
        ([big, -big, 4, 2, 1.0], [big, -big, 4, 2, 1.0], 1.0),           # huge coordinates
        ([big, big, 2, 2, 0.0], [big + 1, big, 2, 2, 0.0], 1 / 3),
        ([0, 0, 1e-3, 1e-3, 0.0], [0, 0, 1e-3, 1e-3, 0.0], 1.0),         # tiny
        ([0, 0, 1e4, 1e-2, 0.0], [0, 0, 1e-2, 1e4, 0.0], 1e-6 / (2 - 1e-6)),  # needles crossing
    ]
    a = t([c[0] for c in cases], device, dtype)
    b = t([c[1] for c in cases], device, dtype)
    got = box_iou_bev(a, b, aligned=True).cpu().double().numpy()
    np.testing.assert_allclose(got, [c[2] for c in cases], rtol=1e-5, atol=2e-6)
    np.testing.assert_allclose(got, box_iou_bev(b, a, aligned=True).cpu().double().numpy(),
                               atol=2e-6)


@pytest.mark.parametrize("device", DEVICES)
def test_nearly_parallel_edges(rng, device):
    # Same box rotated by tiny angles and nudged by sub-ulp-scale offsets: IoU must stay ~1.
    n = 200
    base = np.tile([[10.0, -7.0, 4.0, 1.8, 0.4]], (n, 1))
    other = base.copy()
    other[:, 4] += rng.choice([-1, 1], n) * 10.0 ** rng.uniform(-9, -4, n)
    other[:, :2] += rng.normal(0, 1e-6, (n, 2))
    for dtype in (torch.float32, torch.float64):
        ta, tb = t(base, device, dtype), t(other, device, dtype)
        got = box_iou_bev(ta, tb, aligned=True).cpu().double().numpy()
        expected = ref.overlap_pairs(ta.double(), tb.double())
        np.testing.assert_allclose(got, expected, atol=TOL[dtype] * 5)
        assert np.all(got > 0.999)


@pytest.mark.parametrize("device", DEVICES)
def test_non_finite_boxes_give_zero_never_nan(device):
    good = [0.0, 0.0, 2.0, 2.0, 0.0]
    bad = [[math.nan, 0, 2, 2, 0], [0, 0, math.inf, 2, 0], [0, 0, 2, 2, math.nan],
           [math.inf, math.inf, 2, 2, 0], [0, 0, 1e30, 1e30, 0]]
    a = t(bad, device)
    got = box_iou_bev(a, t([good] * 5, device), aligned=True)
    assert torch.isfinite(got).all()
    torch.testing.assert_close(got[:4].cpu(), torch.zeros(4))
    assert 0 <= got[4] <= 1


def test_half_precision_types_follow_fp32(rng):
    a, b = t(ref.random_boxes(rng, 40)), t(ref.random_boxes(rng, 40))
    for dtype in (torch.float16, torch.bfloat16):
        got = box_iou_bev(a.to(dtype), b.to(dtype))
        assert got.dtype == dtype
        expected = ref.iou_matrix(a.to(dtype).double(), b.to(dtype).double())
        np.testing.assert_allclose(got.double().numpy(), expected, atol=1e-2)


def test_empty_inputs():
    assert box_iou_bev(torch.zeros(0, 5), torch.zeros(3, 5)).shape == (0, 3)
    assert box_iou_bev(torch.zeros(3, 7), torch.zeros(0, 7)).shape == (3, 0)
    assert box_iou_bev(torch.zeros(0, 5), torch.zeros(0, 5), aligned=True).shape == (0,)


def test_bad_arguments_name_the_argument():
    ok = torch.zeros(2, 5)
    with pytest.raises(RuntimeError, match="boxes1 must be"):
        box_iou_bev(torch.zeros(2, 4), ok)
    with pytest.raises(RuntimeError, match="boxes2 must have 2 dimensions"):
        box_iou_bev(ok, torch.zeros(5))
    with pytest.raises(RuntimeError, match="boxes1 must be a floating point"):
        box_iou_bev(ok.long(), ok)
    with pytest.raises(RuntimeError, match="same dtype"):
        box_iou_bev(ok, ok.double())
    with pytest.raises(RuntimeError, match="aligned=True"):
        box_iou_bev(ok, torch.zeros(3, 5), aligned=True)
    with pytest.raises(ValueError, match="mode"):
        box_iou_bev(ok, ok, mode="giou")


@pytest.mark.parametrize("device", DEVICES)
def test_opcheck_and_compile(rng, device):
    a, b = t(ref.random_boxes(rng, 30), device), t(ref.random_boxes(rng, 20, seven=True), device)
    op = torch.ops.polarstream.box_iou_bev.default
    for args in [(a, b[:, [0, 1, 3, 4, 6]], False, False), (a, a, True, True), (a[:0], a, False, False)]:
        torch.library.opcheck(op, args)
    compiled = torch.compile(lambda x, y: box_iou_bev(x, y).max(dim=1).values, fullgraph=True)
    torch.testing.assert_close(compiled(a, b), box_iou_bev(a, b).max(dim=1).values)


@requires_cuda
def test_cuda_matches_cpu(rng):
    a, b = ref.random_boxes(rng, 700, spread=6), ref.random_boxes(rng, 500, spread=6, seven=True)
    for dtype in (torch.float32, torch.float64):
        cpu = box_iou_bev(t(a, dtype=dtype), t(b, dtype=dtype))
        gpu = box_iou_bev(t(a, "cuda", dtype), t(b, "cuda", dtype)).cpu()
        torch.testing.assert_close(gpu, cpu, rtol=0, atol=TOL[dtype] / 4)


# The documented size range (docs/nms.md, box_iou_bev's docstring): sides of any size in it, aspect
# ratios up to 100, any yaw and centres up to ten sizes from the origin.
SIZE_RANGE = {torch.float32: (1e-37, 1e37), torch.float64: (1e-300, 1e300)}


def unit_scaled(a, b):
    """The pairs a[i], b[i] (float64) with all lengths divided by a power of two near a[i]'s size,
    exactly, so that the float64 reference sees boxes of about unit size."""
    k = np.frexp(np.maximum(a[:, 2], a[:, 3]))[1][:, None]
    scaled = []
    for boxes in (a, b):
        boxes = boxes.copy()
        boxes[:, :2] = np.ldexp(boxes[:, :2] - a[:, :2], -k)
        boxes[:, 2:4] = np.ldexp(boxes[:, 2:4], -k)
        scaled.append(boxes)
    return scaled


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@settings(max_examples=40, deadline=None, database=None)
@given(data=st.data())
def test_identical_and_shifted_boxes_anywhere_in_the_size_range(device, dtype, data):
    """Identical boxes have IoU 1 and boxes shifted by a fraction of their size the reference
    IoU, at every size in the documented range."""
    lo, hi = SIZE_RANGE[dtype]
    n = 16
    floats = lambda a, b: st.lists(st.floats(a, b), min_size=n, max_size=n).map(np.array)
    length = 10.0 ** data.draw(floats(math.log10(lo), math.log10(hi)))
    width = np.clip(length * 10.0 ** data.draw(floats(-2, 2)), lo, hi)
    yaw = data.draw(floats(-2 * math.pi, 2 * math.pi))
    size = np.maximum(length, width)
    centre = size[:, None] * data.draw(floats(-10, 10)).reshape(-1, 1) * np.array([[1.0, -0.7]])
    along, across = data.draw(floats(-1.2, 1.2)) * length, data.draw(floats(-1.2, 1.2)) * width
    a = np.stack([centre[:, 0], centre[:, 1], length, width, yaw], 1)
    b = a.copy()
    b[:, 0] += along * np.cos(yaw) - across * np.sin(yaw)
    b[:, 1] += along * np.sin(yaw) + across * np.cos(yaw)
    ta, tb = t(a, device, dtype), t(b, device, dtype)
    same = box_iou_bev(ta, ta, aligned=True).cpu().double().numpy()
    np.testing.assert_allclose(same, 1.0, rtol=0, atol=TOL[dtype])
    got = box_iou_bev(ta, tb, aligned=True).cpu().double().numpy()
    with np.errstate(invalid="ignore", divide="ignore"):  # the reference's parallel edges
        expected = ref.overlap_pairs(*unit_scaled(ta.cpu().double().numpy(), tb.cpu().double().numpy()))
    assert (expected > 0).any()
    np.testing.assert_allclose(got, expected, rtol=0, atol=TOL[dtype])
