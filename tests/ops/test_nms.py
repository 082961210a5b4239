"""nms_bev against the greedy Python reference, threshold edges, ties, class awareness, errors."""

import math

import numpy as np
import pytest
import torch
from hypothesis import assume, given, settings, strategies as st

import box_reference as ref
from box_strategies import ANY_SIZE, THRESHOLD, nms_case, pick_threshold, seven_dof
from devices import DEVICES, requires_cuda
from polarstream.ops import box_iou_bev, nms_bev, stateful_nms


def unambiguous_case(rng, n, threshold, spread, num_labels=1, seven=False):
    """Random boxes, scores and labels with no pair IoU within 1e-5 of the threshold."""
    while True:
        boxes = torch.from_numpy(ref.random_boxes(rng, n, spread, seven)).float()
        iou = ref.iou_matrix(boxes.double(), boxes.double())
        if ref.unambiguous(iou, threshold):
            scores = torch.from_numpy(rng.uniform(0, 1, n)).float()
            labels = torch.from_numpy(rng.integers(0, num_labels, n))
            return boxes, scores, labels, iou


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("threshold", [0.01, 0.1, 0.5, 0.9])
def test_agnostic_matches_greedy_reference(rng, device, threshold):
    boxes, scores, _, iou = unambiguous_case(rng, 300, threshold, spread=15)
    keep = nms_bev(boxes.to(device), scores.to(device), threshold)
    assert keep.dtype == torch.long and keep.device.type == device
    assert keep.tolist() == ref.greedy_nms(iou, scores.numpy(), threshold)


@pytest.mark.parametrize("device", DEVICES)
def test_class_aware_matches_reference_and_per_class_runs(rng, device):
    boxes, scores, labels, iou = unambiguous_case(rng, 400, 0.1, spread=12, num_labels=4, seven=True)
    keep = nms_bev(boxes.to(device), scores.to(device), 0.1, labels.to(device)).cpu()
    assert keep.tolist() == ref.greedy_nms(iou, scores.numpy(), 0.1, labels.numpy())
    # Equivalent to NMS of each class alone, merged by rank.
    merged = []
    for c in range(4):
        idx = torch.nonzero(labels == c).flatten()
        merged += idx[nms_bev(boxes[idx], scores[idx], 0.1)].tolist()
    rank = {int(i): r for r, i in enumerate(ref.rank_order(scores.numpy()))}
    assert keep.tolist() == sorted(merged, key=rank.__getitem__)
    # int32 labels behave like int64.
    assert nms_bev(boxes, scores, 0.1, labels.int()).tolist() == keep.tolist()


def threshold_edge_case(rng, threshold, pairs=500):
    """`pairs` pairs (A, B) far apart from other pairs; B overlaps A at IoU threshold +- 1e-5 in
    float64, then the boxes are rounded to fp32 and the exact IoU of the rounded boxes decides."""
    side = int(math.ceil(math.sqrt(pairs)))
    cells = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:pairs]
    centre = (cells - side / 2) * 12.0  # a pair lies within 5.6 m of its cell centre
    length = rng.uniform(2.0, 4.0, pairs)
    width = rng.uniform(0.8, 2.0, pairs)
    yaw = rng.uniform(-np.pi, np.pi, pairs)
    target = threshold + rng.choice([-1e-5, 1e-5], pairs)
    along = rng.random(pairs) < 0.5  # shift along the heading or across it
    extent = np.where(along, length, width)
    shift = extent * (1 - target) / (1 + target)  # same-size boxes: IoU = (e - d) / (e + d)
    direction = np.where(along, yaw, yaw + np.pi / 2)
    a = np.stack([centre[:, 0], centre[:, 1], length, width, yaw], 1)
    b = a.copy()
    b[:, 0] += shift * np.cos(direction)
    b[:, 1] += shift * np.sin(direction)
    boxes = torch.from_numpy(np.concatenate([a, b])).float()
    exact = ref.overlap_pairs(boxes[:pairs].double(), boxes[pairs:].double())
    scores = torch.from_numpy(rng.uniform(0.5, 1.0, 2 * pairs)).float()
    scores[pairs:] = scores[:pairs] * 0.9  # A outranks its B
    return boxes, scores, exact


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("threshold", [0.1, 0.5])
def test_threshold_plus_minus_1e5(rng, device, threshold):
    pairs = 500
    boxes, scores, exact = threshold_edge_case(rng, threshold, pairs)
    decided = np.abs(exact - threshold) > 1e-6  # fp32 rounding of the inputs left a clear side
    assert decided.mean() > 0.8
    assert (exact[decided] > threshold).mean() > 0.3 and (exact[decided] < threshold).mean() > 0.3
    keep = set(nms_bev(boxes.to(device), scores.to(device), threshold).tolist())
    assert set(range(pairs)) <= keep
    b_kept = np.array([pairs + i in keep for i in range(pairs)])
    np.testing.assert_array_equal(b_kept[decided], exact[decided] < threshold)


def test_float64_decisions_at_the_threshold_match_the_rounding_reference(rng):
    # float64 overlaps must round exactly as written (no fused multiply-add): a threshold set at
    # an IoU, or one ulp either side of it, then decides as in the reference.
    boxes = ref.random_boxes(rng, 48, spread=1.5)
    scores = rng.uniform(0, 1, len(boxes))
    iou = ref.iou_matrix_as_kernels(boxes, boxes)
    tb, ts = torch.from_numpy(boxes), torch.from_numpy(scores)
    np.testing.assert_array_equal(box_iou_bev(tb, tb).numpy(), iou)
    values = np.unique(iou[(iou > 0) & (iou < 1)])
    for value in rng.choice(values, min(12, len(values)), replace=False):
        for threshold in (np.nextafter(value, 0.0), value, np.nextafter(value, 1.0)):
            keep = nms_bev(tb, ts, float(threshold))
            assert keep.tolist() == ref.greedy_nms(iou, scores, threshold)


@pytest.mark.parametrize("threads", [1, 2])
def test_many_blocks_match_the_reference_on_any_thread_count(rng, threads):
    # The CPU kernel resolves candidates 64 at a time; its decisions must be those of visiting the
    # boxes one by one (class-agnostic, class-aware, and fixed mode with a cap).
    boxes, scores, labels, iou = unambiguous_case(rng, 1200, 0.1, spread=20, num_labels=3)
    state = 200
    fixed_scores = scores.double().numpy().copy()
    fixed_scores[:state] = np.inf
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        assert nms_bev(boxes, scores, 0.1).tolist() == ref.greedy_nms(iou, scores.numpy(), 0.1)
        assert (nms_bev(boxes, scores, 0.1, labels).tolist()
                == ref.greedy_nms(iou, scores.numpy(), 0.1, labels.numpy()))
        step = stateful_nms(boxes[:state], scores[:state], None, boxes[state:], scores[state:], None,
                            0.1, mode="fixed", max_boxes=500)
        assert step.keep.tolist() == ref.greedy_nms(iou, fixed_scores, 0.1, protected=state)[:500]
    finally:
        torch.set_num_threads(previous)


@pytest.mark.parametrize("device", DEVICES)
def test_ties_are_stable_by_index(device):
    boxes = torch.tensor([[0, 0, 2, 2, 0.0]] * 4 + [[10, 0, 2, 2, 0.0]] * 3)
    scores = torch.tensor([0.5, 0.7, 0.7, 0.5, 0.7, 0.7, 0.1])
    keep = nms_bev(boxes.to(device), scores.to(device), 0.5).tolist()
    assert keep == [1, 4]
    # -0.0 and +0.0 tie; NaN ranks last but its box still suppresses nothing above it.
    scores = torch.tensor([-0.0, 0.0, math.nan, 0.2, -1.0, math.nan, -math.inf])
    far = boxes.clone()
    far[:, 0] = torch.arange(7) * 10.0
    assert nms_bev(far.to(device), scores.to(device), 0.5).tolist() == [3, 0, 1, 4, 6, 2, 5]


@pytest.mark.parametrize("device", DEVICES)
def test_degenerate_boxes_and_sizes(device):
    empty = torch.zeros(0, 5, device=device)
    assert nms_bev(empty, torch.zeros(0, device=device), 0.1).shape == (0,)
    one = torch.tensor([[1.0, 2, 3, 4, 5]], device=device)
    assert nms_bev(one, torch.ones(1, device=device), 0.1).tolist() == [0]
    # Non-finite or zero-size boxes overlap nothing: kept, and they suppress nothing.
    boxes = torch.tensor([[math.nan, 0, 2, 2, 0], [0, 0, 2, 2, 0], [0, 0, 0, 2, 0],
                          [0, 0, math.inf, 2, 0], [0, 0, 2, 2, 0]], device=device)
    scores = torch.tensor([0.9, 0.8, 0.7, 0.6, 0.5], device=device)
    assert nms_bev(boxes, scores, 0.1).tolist() == [0, 1, 2, 3]


@pytest.mark.parametrize("device", DEVICES)
def test_corners_that_just_meet_or_just_miss(rng, device):
    """Pairs of boxes whose corners point at each other along the line of their centres, the
    centres (1 -+ eps) times the sum of the circumscribed radii apart: a sliver of overlap or a
    gap (|eps| 1-5 %), the closest pairs a test of the circumscribed circles can skip or must not.
    At threshold 0 the second box of each pair goes exactly when the corners overlap."""
    pairs = 150
    half = rng.uniform(0.3, 3.0, (pairs, 2, 2))  # (pair, box, half length / half width)
    radius = np.hypot(half[..., 0], half[..., 1])
    eps = rng.uniform(0.01, 0.05, pairs) * rng.choice([-1, 1], pairs)
    yaw_a = rng.uniform(-np.pi, np.pi, pairs)
    theta = yaw_a + np.arctan2(half[:, 0, 1], half[:, 0, 0])  # a's corner direction
    yaw_b = theta + np.pi - np.arctan2(half[:, 1, 1], half[:, 1, 0])  # b's corner points back
    distance = (1 - eps) * radius.sum(1)
    grid = np.stack([np.arange(pairs) % 15, np.arange(pairs) // 15], 1) * 30.0 - 200.0
    centre_b = grid + distance[:, None] * np.stack([np.cos(theta), np.sin(theta)], 1)
    boxes = np.zeros((pairs, 2, 5))
    boxes[:, 0, :2], boxes[:, 1, :2] = grid, centre_b
    boxes[..., 2:4] = 2 * half
    boxes[:, 0, 4], boxes[:, 1, 4] = yaw_a, yaw_b
    boxes = torch.from_numpy(boxes.reshape(-1, 5))
    scores = torch.from_numpy(np.tile([0.9, 0.5], pairs) - np.repeat(np.arange(pairs), 2) * 1e-3)
    keep = set(nms_bev(boxes.to(device), scores.to(device), 0.0).tolist())
    assert keep == {2 * k + b for k in range(pairs) for b in (0, 1) if b == 0 or eps[k] < 0}


@pytest.mark.parametrize("device", DEVICES)
def test_tile_boundaries(rng, device):
    # Sizes around the 64-box tiles of the CUDA masks, a dense cluster so suppression crosses tiles.
    for n in (63, 64, 65, 128, 129):
        boxes, scores, _, iou = unambiguous_case(rng, n, 0.3, spread=3)
        assert nms_bev(boxes.to(device), scores.to(device), 0.3).tolist() == \
            ref.greedy_nms(iou, scores.numpy(), 0.3)


def test_bad_arguments_name_the_argument():
    boxes, scores = torch.zeros(3, 5), torch.zeros(3)
    with pytest.raises(RuntimeError, match="boxes must be"):
        nms_bev(torch.zeros(3, 6), scores, 0.1)
    with pytest.raises(RuntimeError, match="scores must have one entry per box"):
        nms_bev(boxes, torch.zeros(4), 0.1)
    with pytest.raises(RuntimeError, match="scores must have the dtype of boxes"):
        nms_bev(boxes, scores.double(), 0.1)
    with pytest.raises(RuntimeError, match="labels must be int64 or int32"):
        nms_bev(boxes, scores, 0.1, torch.zeros(3))
    with pytest.raises(RuntimeError, match="labels must have one entry per box"):
        nms_bev(boxes, scores, 0.1, torch.zeros(2, dtype=torch.long))
    with pytest.raises(RuntimeError, match="iou_threshold must be finite"):
        nms_bev(boxes, scores, math.nan)


@pytest.mark.parametrize("device", DEVICES)
def test_opcheck_and_compile(rng, device):
    boxes, scores, labels, _ = unambiguous_case(rng, 80, 0.2, spread=5, num_labels=3)
    boxes, scores, labels = boxes.to(device), scores.to(device), labels.to(device)
    op = torch.ops.polarstream.nms_bev.default
    for args in [(boxes, scores, 0.2, None), (boxes, scores, 0.2, labels), (boxes[:0], scores[:0], 0.2, None)]:
        torch.library.opcheck(op, args)

    def kept_score(b, s, l):
        return s[nms_bev(b, s, 0.2, l)].sum()

    compiled = torch.compile(kept_score, fullgraph=True)
    torch.testing.assert_close(compiled(boxes, scores, labels), kept_score(boxes, scores, labels))


@requires_cuda
def test_cuda_matches_cpu_large(rng):
    # Enough boxes for the scan's non-prefetched path (more than 4096 later pairs per tile).
    for n, labels in ((6000, 1), (3000, 10)):
        while True:  # no pair so close to the threshold that fp32 FMA contraction could flip it
            boxes = torch.from_numpy(ref.random_boxes(rng, n, spread=60)).float()
            if not ((box_iou_bev(boxes.double(), boxes.double()) - 0.1).abs() < 1e-6).any():
                break
        scores = torch.from_numpy(rng.permutation(n) / n).float()  # distinct: no ties
        lab = torch.from_numpy(rng.integers(0, labels, n))
        cpu = nms_bev(boxes, scores, 0.1, lab)
        gpu = nms_bev(boxes.cuda(), scores.cuda(), 0.1, lab.cuda()).cpu()
        assert gpu.tolist() == cpu.tolist()


# Property tests against greedy NMS over the reference IoUs (strategies in box_strategies).

@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=100, deadline=None, database=None)
@given(case=nms_case(size=ANY_SIZE), seven=st.booleans(), int32=st.booleans(),
       scale=st.sampled_from([1.0, 1.0, 2.0**-900, 2.0**-500, 2.0**500, 2.0**900]), data=st.data())
def test_float64_nms_equals_greedy_reference(device, case, seven, int32, scale, data):
    """float64 boxes decide exactly as greedy NMS over the rounding reference's IoUs, thresholds
    at an IoU or one ulp from it included; scaling the scene by a power of two changes nothing."""
    rows, scores, labels = case
    scaled = rows.copy()
    with np.errstate(over="ignore", under="ignore"):  # 1e300 sides scaled up: inf, as intended
        scaled[:, :4] *= scale
    iou = ref.iou_matrix_as_kernels(scaled, scaled)
    threshold = pick_threshold(data.draw, iou, scores, labels)
    if device == "cuda":  # CUDA's cos / sin may round differently in the last bit
        assume(ref.unambiguous(iou, threshold, 1e-9))
    lab = None if labels is None else torch.from_numpy(labels).to(torch.int32 if int32 else torch.int64).to(device)
    s = torch.from_numpy(scores).to(device)

    def run(r):
        return nms_bev(torch.from_numpy(seven_dof(r) if seven else r).to(device), s, threshold, lab)

    keep = run(scaled)
    assert keep.dtype == torch.long and keep.device.type == device
    assert keep.tolist() == ref.greedy_nms(iou, scores, threshold, labels)
    lengths, scaled_lengths = rows[:, :4], scaled[:, :4]
    moved = scaled_lengths[np.isfinite(scaled_lengths) & (scaled_lengths != 0)]
    if (np.array_equal(np.isfinite(lengths), np.isfinite(scaled_lengths))
            and np.array_equal(lengths == 0, scaled_lengths == 0)
            and np.all(np.abs(moved) >= np.finfo(np.float64).tiny)):  # scaled exactly
        assert keep.tolist() == run(rows).tolist()


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=100, deadline=None, database=None)
@given(case=nms_case(), threshold=THRESHOLD)
def test_float32_nms_equals_greedy_reference_away_from_the_threshold(device, case, threshold):
    """float32 boxes against the float64 reference of the rounded boxes, for cases with no IoU
    within 1e-5 of the threshold (there float32 may decide either way)."""
    rows, scores, labels = case
    rows = rows.astype(np.float32).astype(np.float64)
    with np.errstate(invalid="ignore", over="ignore"):  # NaN / inf boxes, parallel edges
        iou = ref.iou_matrix(rows, rows)
    assume(ref.unambiguous(iou, threshold))
    boxes = torch.from_numpy(rows).float().to(device)
    s = torch.from_numpy(scores).float().to(device)
    keep = nms_bev(boxes, s, threshold, None if labels is None else torch.from_numpy(labels).to(device))
    assert keep.tolist() == ref.greedy_nms(iou, s.cpu().double().numpy(), threshold, labels)
