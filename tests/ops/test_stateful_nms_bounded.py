"""stateful_nms_bounded and BoundedStatefulNMS against the oracle of test_stateful_nms (greedy
NMS on the valid rows) and against StatefulNMS, with padded states and invalid candidates."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

import box_reference as ref
from devices import DEVICES, requires_cuda
from polarstream.ops import StatefulNMS
from polarstream.ops.stateful_nms_bounded import BoundedStatefulNMS, stateful_nms_bounded
from test_stateful_nms import oracle, sector_candidates


def padded(values, capacity, fill):
    """``values`` [n, ...] followed by ``fill`` rows up to ``capacity``."""
    extra = torch.full((capacity - values.shape[0], *values.shape[1:]), fill, dtype=values.dtype)
    return torch.cat((values, extra))


def expected(kept_boxes, kept_scores, kept_labels, count, boxes, scores, labels, score_threshold,
             iou_threshold, mode, cap):
    """(keep, removed, added, counts) of the bounded op from the oracle on the valid rows."""
    capacity = kept_boxes.shape[0]
    count = min(max(count, 0), capacity)
    valid = np.flatnonzero((scores > score_threshold).numpy())
    keep, removed, added, iou = oracle(
        kept_boxes[:count], kept_scores[:count], None if labels is None else kept_labels[:count],
        boxes[valid], scores[valid], None if labels is None else labels[valid], iou_threshold, mode,
        min(max(cap, 0), capacity))
    keep = [k if k < count else capacity + valid[k - count] for k in keep]
    added = [int(valid[a]) for a in added]
    out = (padded(torch.tensor(keep, dtype=torch.long), capacity, -1),
           padded(torch.tensor(removed, dtype=torch.long), capacity, -1),
           padded(torch.tensor(added, dtype=torch.long), boxes.shape[0], -1),
           torch.tensor([len(keep), len(removed), len(added)]))
    return out, iou


def random_case(rng, capacity, count, k, per_class, nan_share=0.1):
    state = sector_candidates(rng, 0, capacity)
    new = sector_candidates(rng, 1, k)
    scores = new[1].clone()
    scores[torch.from_numpy(rng.random(k) < nan_share)] = float("nan")
    state_scores = state[1].clone()
    state_scores[count:] = float("nan")  # padding rows must never matter
    return (state[0], state_scores, state[2] if per_class else None, count, new[0], scores,
            new[2] if per_class else None)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("mode", ["union", "fixed"])
@pytest.mark.parametrize("per_class", [True, False])
def test_matches_the_oracle_on_the_valid_rows(rng, device, mode, per_class):
    for capacity, count, k, cap in ((40, 12, 60, 30), (40, 0, 60, 40), (25, 25, 50, 25),
                                    (30, 10, 0, 30), (30, 35, 20, 100), (20, -3, 30, 0)):
        kb, ks, kl, count, b, s, l = random_case(rng, capacity, count, k, per_class)
        want, iou = expected(kb, ks, kl, count, b, s, l, 0.3, 0.1, mode, cap)
        if not ref.unambiguous(iou, 0.1):
            continue
        on = dict(device=device)
        got = stateful_nms_bounded(kb.to(**on), ks.to(**on), None if kl is None else kl.to(**on),
                                   torch.tensor(count, **on), b.to(**on), s.to(**on),
                                   None if l is None else l.to(**on), 0.3, 0.1, mode,
                                   torch.tensor(cap, **on))
        for name, g, w in zip(got._fields, got, want):
            assert torch.equal(g.cpu(), w), (name, capacity, count, k, cap)


@settings(max_examples=40, deadline=None, database=None)
@given(capacity=st.integers(0, 30), count=st.integers(-2, 32), k=st.integers(0, 40),
       cap=st.integers(-1, 40), threshold=st.sampled_from([-np.inf, 0.0, 0.4, 0.95, np.inf]),
       mode=st.sampled_from(["union", "fixed"]), per_class=st.booleans(),
       seed=st.integers(0, 2**32 - 1))
def test_property_matches_the_oracle(capacity, count, k, cap, threshold, mode, per_class, seed):
    rng = np.random.default_rng(seed)
    kb, ks, kl, count, b, s, l = random_case(rng, capacity, count, k, per_class, nan_share=0.2)
    want, iou = expected(kb, ks, kl, count, b, s, l, threshold, 0.1, mode, cap)
    if not ref.unambiguous(iou, 0.1):
        return
    got = stateful_nms_bounded(kb, ks, kl, torch.tensor(count), b, s, l, threshold, 0.1, mode,
                               torch.tensor(cap))
    for name, g, w in zip(got._fields, got, want):
        assert torch.equal(g, w), name


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("mode", ["union", "fixed"])
def test_a_sweep_keeps_the_boxes_and_ids_of_stateful_nms(rng, device, mode):
    sectors, threshold = 6, 0.25
    reference = StatefulNMS(0.1, True, mode, max_boxes_per_sector=15)
    bounded = BoundedStatefulNMS(15 * sectors, 5, 2, torch.float32, torch.device(device), threshold,
                                 0.1, True, mode, 15, sectors)
    for sweep in range(2):
        reference.reset()
        bounded.reset()
        for sector in range(sectors):
            boxes, scores, labels = sector_candidates(rng, sector, 60)
            extra = torch.from_numpy(rng.normal(size=(60, 2))).float()
            keep = scores > threshold
            want = reference.update(boxes[keep], scores[keep], labels[keep])
            on = dict(device=device)
            got = bounded.update(boxes.to(**on), extra.to(**on), scores.to(**on), labels.to(**on))
            count = int(got.counts[0])
            assert count == len(reference.ids) == int(bounded.state.count)
            assert torch.equal(bounded.state.ids[:count].cpu(), reference.ids)
            assert torch.equal(bounded.state.boxes[:count].cpu(), reference.boxes)
            assert torch.equal(bounded.state.scores[:count].cpu(), reference.scores)
            assert torch.equal(bounded.state.labels[:count].cpu(), reference.labels)
            added = int(got.counts[2])
            assert torch.equal(got.added_ids[:added].cpu(), want.ids)
            assert (got.added_ids[added:] == -1).all()
            removed = int(got.counts[1])
            assert torch.equal(got.removed_ids[:removed].cpu(), want.removed_ids)
            assert (bounded.state.ids[count:] == -1).all()


def test_a_step_into_changes_nothing_until_advance(rng):
    """step_into (what a CUDA graph of an update replays) reads one buffer set and writes the
    other; the object itself changes only at advance, and the pair is update."""
    def make():
        return BoundedStatefulNMS(40, 5, 2, torch.float32, torch.device("cpu"), 0.2, 0.1, True,
                                  "union", 20, 2)
    stepped, updated = make(), make()
    for sector in range(2):
        boxes, scores, labels = sector_candidates(rng, sector, 30)
        extra = torch.from_numpy(rng.normal(size=(30, 2))).float()
        current = [t.clone() for t in stepped.state]
        side, updates = stepped.side, stepped.num_updates
        got = stepped.step_into(side, boxes, extra, scores, labels,
                                stepped.caps[stepped.next_update()])
        assert (stepped.side, stepped.num_updates) == (side, updates)
        assert all(torch.equal(a, b) for a, b in zip(current, stepped.state))
        again = stepped.step_into(side, boxes, extra, scores, labels, stepped.caps[updates])
        assert all(torch.equal(a, b) for a, b in zip(got, again))  # a replay writes the same
        stepped.advance()
        want = updated.update(boxes, extra, scores, labels)
        assert all(torch.equal(a, b) for a, b in zip(got, want))
        assert all(torch.equal(a, b) for a, b in zip(stepped.state, updated.state))
    with pytest.raises(ValueError, match="more updates"):
        stepped.advance()


def test_the_extra_columns_follow_their_boxes(rng):
    bounded = BoundedStatefulNMS(40, 5, 3, torch.float64, torch.device("cpu"), 0.0, 0.1, False,
                                 "union", 20, 2)
    for sector in range(2):
        boxes, scores, labels = sector_candidates(rng, sector, 30)
        extra = boxes[:, :3].double() * 2  # a payload that names its box
        bounded.update(boxes.double(), extra, scores.double(), labels)
        count = int(bounded.state.count)
        torch.testing.assert_close(bounded.state.extra[:count], bounded.state.boxes[:count, :3] * 2,
                                   rtol=0, atol=0)


def test_bad_input_raises_clear_errors():
    boxes, scores = torch.zeros(4, 5), torch.zeros(4)
    one = torch.tensor(1)
    with pytest.raises(RuntimeError, match="kept_count must be a 0-dim int64 tensor"):
        stateful_nms_bounded(boxes, scores, None, torch.tensor([1]), boxes, scores, None, 0.1, 0.1,
                             "union", one)
    with pytest.raises(RuntimeError, match="cap must be a 0-dim int64 tensor"):
        stateful_nms_bounded(boxes, scores, None, one, boxes, scores, None, 0.1, 0.1, "union",
                             torch.tensor(1.0))
    with pytest.raises(RuntimeError, match="score_threshold must not be NaN"):
        stateful_nms_bounded(boxes, scores, None, one, boxes, scores, None, float("nan"), 0.1,
                             "union", one)
    with pytest.raises(RuntimeError, match="both be given"):
        stateful_nms_bounded(boxes, scores, torch.zeros(4, dtype=torch.long), one, boxes, scores,
                             None, 0.1, 0.1, "union", one)
    with pytest.raises(ValueError, match="mode"):
        stateful_nms_bounded(boxes, scores, None, one, boxes, scores, None, 0.1, 0.1, "sector", one)
    nms = BoundedStatefulNMS(8, 5, 2, torch.float32, torch.device("cpu"), 0.1, num_sectors=1)
    nms.update(boxes, torch.zeros(4, 2), scores, torch.zeros(4, dtype=torch.long))
    with pytest.raises(ValueError, match="more updates than the 1 sectors"):
        nms.update(boxes, torch.zeros(4, 2), scores, torch.zeros(4, dtype=torch.long))


@pytest.mark.parametrize("device", DEVICES)
def test_opcheck(rng, device):
    kb, ks, kl, count, b, s, l = random_case(rng, 20, 8, 30, True)
    on = dict(device=device)
    torch.library.opcheck(torch.ops.polarstream.stateful_nms_bounded.default,
                          (kb.to(**on), ks.to(**on), kl.to(**on), torch.tensor(count, **on),
                           b.to(**on), s.to(**on), l.to(**on), 0.3, 0.1, False,
                           torch.tensor(20, **on)))


@requires_cuda
def test_cuda_update_reads_nothing_back(rng):
    bounded = BoundedStatefulNMS(60, 5, 2, torch.float32, torch.device("cuda"), 0.3, 0.1, True,
                                 "union", 20, 3)
    cands = [tuple(t.cuda() for t in sector_candidates(rng, s, 50)) for s in range(3)]
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        for boxes, scores, labels in cands:
            bounded.update(boxes, torch.zeros(50, 2, device="cuda"), scores, labels)
    finally:
        torch.cuda.set_sync_debug_mode("default")
    assert int(bounded.state.count) > 0


@requires_cuda
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32, torch.bfloat16])
def test_cuda_equals_cpu_with_counts_and_caps_outside_the_state_and_rounded_thresholds(rng,
                                                                                       dtype):
    """Device-side counts and caps below 0 and past the capacity (the kernels clamp them where
    they read them), thresholds that the dtype rounds (0.3 is not a bfloat16) and NaN scores:
    every output of the CUDA op equals the CPU op's."""
    for _ in range(40):
        capacity, k = int(rng.integers(0, 80)), int(rng.integers(0, 120))
        count, cap = int(rng.integers(-5, capacity + 6)), int(rng.integers(-3, capacity + 10))
        mode, per_class = str(rng.choice(["union", "fixed"])), bool(rng.integers(0, 2))
        threshold = float(rng.choice([-np.inf, 0.3, 0.5001, 0.7, np.inf]))
        case = random_case(rng, capacity, max(count, 0), k, per_class, nan_share=0.2)
        kb, ks, kl, _, b, s, l = (t.to(dtype) if isinstance(t, torch.Tensor)
                                  and t.is_floating_point() else t for t in case)
        wide = [t.double() if isinstance(t, torch.Tensor) and t.is_floating_point() else t
                for t in (kb, ks, kl, count, b, s, l)]
        _, iou = expected(*wide, threshold, 0.1, mode, cap)
        if not ref.unambiguous(iou, 0.1):  # an overlap too close to the threshold to compare
            continue
        args = [kb, ks, kl, torch.tensor(count), b, s, l, threshold, 0.1, mode, torch.tensor(cap)]
        want = stateful_nms_bounded(*args)
        on_gpu = [a.cuda() if isinstance(a, torch.Tensor) else a for a in args]
        got = stateful_nms_bounded(*on_gpu)
        for name, g, w in zip(got._fields, got, want):
            assert torch.equal(g.cpu(), w), (name, capacity, count, k, cap, mode, threshold)
