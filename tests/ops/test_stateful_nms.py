"""stateful_nms and StatefulNMS against union / fixed oracles built on the greedy reference."""

import math

import numpy as np
import pytest
import torch
from hypothesis import assume, given, settings, strategies as st

import box_reference as ref
from box_strategies import ANY_SIZE, SIZE, THRESHOLD, nms_case, pick_threshold
from devices import DEVICES, requires_cuda
from polarstream.ops import StatefulNMS, box_iou_bev, stateful_nms


def oracle(kept_boxes, kept_scores, kept_labels, boxes, scores, labels, threshold, mode, cap):
    """Expected (keep, removed, added) from greedy NMS over the union (fixed: kept scores +inf)."""
    k = len(kept_boxes)
    all_boxes = torch.cat((kept_boxes, boxes)).double()
    all_scores = torch.cat((kept_scores, scores)).double().numpy().copy()
    if mode == "fixed":
        all_scores[:k] = np.inf
    lab = None if labels is None else torch.cat((kept_labels, labels)).numpy()
    iou = ref.iou_matrix(all_boxes, all_boxes)
    keep = ref.greedy_nms(iou, all_scores, threshold, lab, protected=k if mode == "fixed" else 0)
    keep = keep if cap is None else keep[:cap]
    removed = sorted(set(range(k)) - set(keep))
    added = sorted(i - k for i in keep if i >= k)
    return keep, removed, added, iou


def sector_candidates(rng, sector, n, num_labels=3):
    """Candidates of one sector: boxes around the sector's azimuth, some straddling the previous
    sector's boxes, so that state and new candidates interact."""
    theta = (sector + rng.uniform(-0.3, 1.0, n)) * (2 * np.pi / 8)
    r = rng.uniform(5, 20, n)
    boxes = np.stack([r * np.cos(theta), r * np.sin(theta), rng.uniform(1, 5, n),
                      rng.uniform(0.5, 2.5, n), rng.uniform(-np.pi, np.pi, n)], 1)
    return (torch.from_numpy(boxes).float(), torch.from_numpy(rng.uniform(0, 1, n)).float(),
            torch.from_numpy(rng.integers(0, num_labels, n)))


def unambiguous_sweep(rng, threshold, sectors=6, n=60):
    while True:
        cands = [sector_candidates(rng, s, n) for s in range(sectors)]
        boxes = torch.cat([c[0] for c in cands]).double()
        if ref.unambiguous(ref.iou_matrix(boxes, boxes), threshold):
            return cands


def _oracle_coverage(sweep, threshold, mode, per_class, per_sector):
    """(sectors that hit the box cap, boxes removed) when the oracle runs ``sweep``."""
    boxes, scores, labels = torch.zeros(0, 5), torch.zeros(0), torch.zeros(0, dtype=torch.long)
    capped = removed_total = 0
    for sector, (b, s, c) in enumerate(sweep):
        keep, removed, _, _ = oracle(boxes, scores, labels, b, s, c if per_class else None,
                                     threshold, mode, per_sector * (sector + 1))
        capped += len(keep) == per_sector * (sector + 1)
        removed_total += len(removed)
        boxes, scores, labels = (torch.cat(p)[keep] for p in ((boxes, b), (scores, s), (labels, c)))
    return capped, removed_total


def sweep_where(rng, threshold, covers):
    """The first unambiguous sweep drawn for which ``covers(sweep)`` holds."""
    while True:
        sweep = unambiguous_sweep(rng, threshold)
        if covers(sweep):
            return sweep


def covering_sweep(rng, threshold, mode, per_class, per_sector):
    """An unambiguous sweep whose run hits the box cap and, in union mode, removes kept boxes."""
    def covers(sweep):
        capped, removed = _oracle_coverage(sweep, threshold, mode, per_class, per_sector)
        return capped > 0 and (mode == "fixed" or removed > 0)
    return sweep_where(rng, threshold, covers)


def sector_survivors(sweep, threshold, per_class, per_sector):
    """(boxes, labels) that each sector's own NMS keeps, sector after sector, in rank order."""
    kept = [oracle(torch.zeros(0, 5), torch.zeros(0), torch.zeros(0, dtype=torch.long), b, s,
                   c if per_class else None, threshold, "union", per_sector)[0]
            for b, s, c in sweep]
    return (torch.cat([b[k] for (b, _, _), k in zip(sweep, kept)]),
            torch.cat([c[k] for (_, _, c), k in zip(sweep, kept)]))


def overlapping_pairs(boxes, labels, threshold, per_class):
    """Whether two of ``boxes`` (of one label when ``per_class``) overlap above ``threshold``."""
    iou = ref.iou_matrix(boxes.double(), boxes.double())
    np.fill_diagonal(iou, 0)
    same = (labels[:, None] == labels[None]).numpy() if per_class else True
    return bool((iou * same > threshold).any())


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("mode", ["union", "fixed"])
@pytest.mark.parametrize("per_class", [True, False])
def test_sweep_matches_oracle(rng, device, mode, per_class):
    threshold, per_sector = 0.1, 12
    nms = StatefulNMS(threshold, per_class=per_class, mode=mode, max_boxes_per_sector=per_sector)
    state = dict(boxes=torch.zeros(0, 5), scores=torch.zeros(0), labels=torch.zeros(0, dtype=torch.long),
                 ids=torch.zeros(0, dtype=torch.long))
    seen, num_removed, capped = 0, 0, 0
    sweep = covering_sweep(rng, threshold, mode, per_class, per_sector)
    for sector, (boxes, scores, labels) in enumerate(sweep):
        result = nms.update(boxes.to(device), scores.to(device), labels.to(device))
        keep, removed, added, _ = oracle(state["boxes"], state["scores"], state["labels"], boxes,
                                         scores, labels if per_class else None, threshold, mode,
                                         per_sector * (sector + 1))
        assert result.keep.tolist() == added
        assert result.ids.tolist() == [seen + i for i in added]
        assert result.removed_ids.tolist() == state["ids"][removed].tolist()
        if mode == "fixed":
            assert removed == []
        num_removed += len(removed)
        capped += len(keep) == per_sector * (sector + 1)
        new_ids = torch.arange(seen, seen + len(boxes))
        for name, new in (("boxes", boxes), ("scores", scores), ("labels", labels), ("ids", new_ids)):
            state[name] = torch.cat((state[name], new))[keep]
            got = getattr(nms, name)
            assert got.device.type == device
            assert torch.equal(got.cpu(), state[name]), name
        seen += len(boxes)
    assert nms.num_sectors == 6
    assert capped > 0 and (mode == "fixed" or num_removed > 0)  # as covering_sweep chose
    nms.reset()
    assert nms.boxes is None and nms.num_sectors == 0


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("per_class", [True, False])
def test_sector_mode_is_each_sectors_nms_alone(rng, device, per_class):
    threshold, per_sector = 0.1, 12
    nms = StatefulNMS(threshold, per_class=per_class, mode="sector", max_boxes_per_sector=per_sector)
    expected_boxes, seen = [], 0
    sweep = sweep_where(rng, threshold, lambda sw: overlapping_pairs(
        *sector_survivors(sw, threshold, per_class, per_sector), threshold, per_class))
    for boxes, scores, labels in sweep:
        result = nms.update(boxes.to(device), scores.to(device), labels.to(device))
        keep, _, _, _ = oracle(torch.zeros(0, 5), torch.zeros(0), torch.zeros(0, dtype=torch.long),
                               boxes, scores, labels if per_class else None, threshold, "union",
                               per_sector)
        assert result.keep.tolist() == sorted(keep)
        assert result.ids.tolist() == [seen + i for i in sorted(keep)]
        assert result.removed_ids.numel() == 0
        expected_boxes.append(boxes[keep])  # this sector's survivors, in rank order
        assert torch.equal(nms.boxes.cpu(), torch.cat(expected_boxes))
        seen += len(boxes)
    # Overlapping boxes of neighbouring sectors both survive: nothing suppresses across sectors.
    assert overlapping_pairs(nms.boxes.cpu(), nms.labels.cpu(), threshold, per_class)


@pytest.mark.parametrize("device", DEVICES)
def test_union_kept_box_loses_to_better_new_box(device):
    kept = torch.tensor([[0.0, 0, 4, 2, 0], [20, 0, 4, 2, 0]], device=device)
    kept_scores = torch.tensor([0.5, 0.4], device=device)
    new = torch.tensor([[0.2, 0, 4, 2, 0], [20.2, 0, 4, 2, 0]], device=device)
    new_scores = torch.tensor([0.9, 0.1], device=device)
    step = stateful_nms(kept, kept_scores, None, new, new_scores, None, 0.1, "union")
    assert step.keep.tolist() == [2, 1] and step.removed.tolist() == [0] and step.added.tolist() == [0]
    step = stateful_nms(kept, kept_scores, None, new, new_scores, None, 0.1, "fixed")
    assert step.keep.tolist() == [0, 1] and step.removed.tolist() == [] and step.added.tolist() == []
    # The cap keeps the best boxes by rank, and reports capped state boxes as removed.
    far = new + torch.tensor([0.0, 50, 0, 0, 0], device=device)
    step = stateful_nms(kept, kept_scores, None, far, new_scores, None, 0.1, "union", max_boxes=2)
    assert step.keep.tolist() == [2, 0] and step.removed.tolist() == [1] and step.added.tolist() == [0]
    step = stateful_nms(kept, kept_scores, None, far, new_scores, None, 0.1, "fixed", max_boxes=3)
    assert step.keep.tolist() == [0, 1, 2] and step.added.tolist() == [0]


@pytest.mark.parametrize("device", DEVICES)
def test_fixed_mode_never_removes_kept_boxes_even_if_they_overlap(device):
    kept = torch.tensor([[0.0, 0, 4, 2, 0], [0.1, 0, 4, 2, 0]], device=device)  # overlap each other
    new = torch.tensor([[0.0, 0.05, 4, 2, 0], [9, 9, 1, 1, 0]], device=device)
    step = stateful_nms(kept, torch.tensor([0.1, 0.2], device=device), None, new,
                        torch.tensor([math.inf, 0.5], device=device), None, 0.1, "fixed")
    assert step.keep.tolist() == [0, 1, 3] and step.removed.tolist() == []
    assert step.added.tolist() == [1]


@pytest.mark.parametrize("device", DEVICES)
def test_empty_state_and_empty_candidates(device):
    none = torch.zeros(0, 7, device=device)
    boxes = torch.tensor([[0.0, 0, 0, 4, 2, 1, 0], [0.1, 0, 0, 4, 2, 1, 0]], device=device)
    scores = torch.tensor([0.3, 0.6], device=device)
    step = stateful_nms(none, torch.zeros(0, device=device), None, boxes, scores, None, 0.1)
    assert step.keep.tolist() == [1] and step.added.tolist() == [1] and step.removed.tolist() == []
    step = stateful_nms(boxes, scores, None, none, torch.zeros(0, device=device), None, 0.1)
    assert step.keep.tolist() == [1] and step.removed.tolist() == [0] and step.added.tolist() == []
    step = stateful_nms(none, torch.zeros(0, device=device), None, none, torch.zeros(0, device=device),
                        None, 0.1)
    assert [len(x) for x in step] == [0, 0, 0]
    nms = StatefulNMS(per_class=False, max_boxes_per_sector=None)
    assert len(nms.update(boxes[:0], scores[:0]).keep) == 0
    assert nms.update(boxes, scores).ids.tolist() == [1]


def test_bad_arguments():
    boxes, scores, labels = torch.zeros(2, 5), torch.zeros(2), torch.zeros(2, dtype=torch.long)
    with pytest.raises(RuntimeError, match="kept_labels and labels must both be given"):
        stateful_nms(boxes, scores, None, boxes, scores, labels, 0.1)
    with pytest.raises(RuntimeError, match="kept_boxes and boxes must have the same dtype"):
        stateful_nms(boxes.double(), scores.double(), None, boxes, scores, None, 0.1)
    with pytest.raises(RuntimeError, match="kept_scores must have one entry per box"):
        stateful_nms(boxes, scores[:1], None, boxes, scores, None, 0.1)
    with pytest.raises(RuntimeError, match="max_boxes must be >= 0"):
        stateful_nms(boxes, scores, None, boxes, scores, None, 0.1, max_boxes=-1)
    with pytest.raises(ValueError, match="mode"):
        stateful_nms(boxes, scores, None, boxes, scores, None, 0.1, mode="merge")
    with pytest.raises(ValueError, match="mode"):
        StatefulNMS(mode="merge")
    nms = StatefulNMS()
    with pytest.raises(ValueError, match="labels are required"):
        nms.update(boxes, scores)
    nms.update(boxes, scores, labels)
    with pytest.raises(ValueError, match=r"boxes must be \[N, 5\]"):
        nms.update(torch.zeros(2, 7), scores, labels)


@pytest.mark.parametrize("device", DEVICES)
def test_opcheck_and_compile(rng, device):
    (kb, ks, kl), (nb, ns, nl) = [tuple(x.to(device) for x in sector_candidates(rng, s, 40)) for s in (0, 1)]
    op = torch.ops.polarstream.stateful_nms.default
    for args in [(kb, ks, kl, nb, ns, nl, 0.1, False, 50), (kb, ks, None, nb, ns, None, 0.1, True, None),
                 (kb[:0], ks[:0], kl[:0], nb, ns, nl, 0.1, False, None)]:
        torch.library.opcheck(op, args)

    def step(kb, ks, kl, nb, ns, nl):
        out = stateful_nms(kb, ks, kl, nb, ns, nl, 0.1, "union", 50)
        return torch.cat((ks, ns))[out.keep].sum(), out.removed.numel() + out.added.numel()

    compiled = torch.compile(step, fullgraph=True)
    eager = step(kb, ks, kl, nb, ns, nl)
    got = compiled(kb, ks, kl, nb, ns, nl)
    torch.testing.assert_close(got[0], eager[0])
    assert int(got[1]) == int(eager[1])


@requires_cuda
def test_cuda_matches_cpu(rng):
    for mode in ("union", "fixed"):
        while True:  # no pair so close to the threshold that fp32 FMA contraction could flip it
            kb, ks, kl = sector_candidates(rng, 0, 500)
            nb, ns, nl = sector_candidates(rng, 1, 1000)
            both = torch.cat((kb, nb)).double()
            if not ((box_iou_bev(both, both) - 0.1).abs() < 1e-6).any():
                break
        kept = stateful_nms(kb[:0], ks[:0], kl[:0], kb, ks, kl, 0.1, mode).keep
        kb, ks, kl = kb[kept], ks[kept], kl[kept]
        cpu = stateful_nms(kb, ks, kl, nb, ns, nl, 0.1, mode, 300)
        gpu = stateful_nms(kb.cuda(), ks.cuda(), kl.cuda(), nb.cuda(), ns.cuda(), nl.cuda(), 0.1, mode, 300)
        for c, g in zip(cpu, gpu):
            assert g.device.type == "cuda" and g.tolist() == c.tolist()


# Property tests: one step of random state and candidates (strategies in box_strategies).

def expected_step(iou, scores, labels, k, threshold, mode, cap):
    """(keep, removed, added) of one step from greedy NMS over the sequence state, then new."""
    scores = np.array(scores, np.float64)
    if mode == "fixed":
        scores[:k] = np.inf
    keep = ref.greedy_nms(iou, scores, threshold, labels, protected=k if mode == "fixed" else 0)
    keep = keep if cap is None else keep[:cap]
    return keep, sorted(set(range(k)) - set(keep)), sorted(i - k for i in keep if i >= k)


@st.composite
def step_case(draw, size):
    """(rows, scores, labels or None, K): the first K rows are the state."""
    rows, scores, labels = draw(nms_case(max_size=14, size=size))
    return rows, scores, labels, draw(st.integers(0, len(rows)))


def run_step(rows, scores, labels, k, threshold, mode, cap, dtype, device):
    b = torch.from_numpy(rows).to(dtype).to(device)
    s = torch.from_numpy(scores).to(dtype).to(device)
    lab = None if labels is None else torch.from_numpy(labels).to(device)
    step = stateful_nms(b[:k], s[:k], None if lab is None else lab[:k], b[k:], s[k:],
                        None if lab is None else lab[k:], threshold, mode, cap)
    for t in step:
        assert t.dtype == torch.long and t.device.type == device
    return [t.tolist() for t in step]


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=100, deadline=None, database=None)
@given(case=step_case(ANY_SIZE), mode=st.sampled_from(["union", "fixed"]),
       cap=st.one_of(st.none(), st.integers(0, 16)), data=st.data())
def test_float64_step_equals_greedy_reference(device, case, mode, cap, data):
    """float64 steps decide exactly as greedy NMS over the rounding reference's IoUs, thresholds
    at an IoU or one ulp from it included."""
    rows, scores, labels, k = case
    iou = ref.iou_matrix_as_kernels(rows, rows)
    ranked = scores.copy()
    if mode == "fixed":
        ranked[:k] = np.inf
    threshold = pick_threshold(data.draw, iou, ranked, labels)
    if device == "cuda":  # CUDA's cos / sin may round differently in the last bit
        assume(ref.unambiguous(iou, threshold, 1e-9))
    got = run_step(rows, scores, labels, k, threshold, mode, cap, torch.float64, device)
    assert got == list(expected_step(iou, scores, labels, k, threshold, mode, cap))


@pytest.mark.parametrize("device", DEVICES)
@settings(max_examples=100, deadline=None, database=None)
@given(case=step_case(SIZE), mode=st.sampled_from(["union", "fixed"]),
       cap=st.one_of(st.none(), st.integers(0, 16)), threshold=THRESHOLD)
def test_float32_step_equals_greedy_reference_away_from_the_threshold(device, case, mode, cap,
                                                                      threshold):
    """float32 steps against the float64 NumPy reference of the rounded boxes, for cases with no
    IoU within 1e-5 of the threshold."""
    rows, scores, labels, k = case
    rows = rows.astype(np.float32).astype(np.float64)
    scores = scores.astype(np.float32).astype(np.float64)
    with np.errstate(invalid="ignore", over="ignore"):  # NaN / inf boxes, parallel edges
        iou = ref.iou_matrix(rows, rows)
    assume(ref.unambiguous(iou, threshold))
    got = run_step(rows, scores, labels, k, threshold, mode, cap, torch.float32, device)
    assert got == list(expected_step(iou, scores, labels, k, threshold, mode, cap))
