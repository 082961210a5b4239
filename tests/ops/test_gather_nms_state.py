"""gather_nms_state against a plain-Python reference: random steps (including out-of-range and
-1 indices), NaN scores, empty sides, every dtype, opcheck, CPU/CUDA parity and bad input."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from devices import DEVICES, requires_cuda
from polarstream.ops.stateful_nms_bounded import (BoundedNMSStep, BoundedNMSState,
                                                  gather_nms_state, stateful_nms_bounded)


def reference(step, state, boxes, extra, scores, labels, threshold):
    """The next state and (added_ids, removed_ids), row by row with Python ints."""
    s, k = state.boxes.shape[0], boxes.shape[0]
    valid = [bool(v) for v in scores > threshold]
    first = int(state.num_candidates)
    new_ids = [first + sum(valid[:j]) if valid[j] else -1 for j in range(k)]
    rows = {name: [] for name in ("boxes", "extra", "scores", "labels", "ids")}
    for r in range(s):
        source = int(step.keep[r])
        if 0 <= source < s:
            row = (state.boxes[source], state.extra[source], state.scores[source],
                   state.labels[source], int(state.ids[source]))
        elif s <= source < s + k:
            j = source - s
            row = (boxes[j], extra[j], scores[j], labels[j], new_ids[j])
        else:
            row = (torch.zeros_like(state.boxes[0]) if s else None,
                   torch.zeros_like(state.extra[0]) if s else None, 0.0, 0, -1)
        for name, value in zip(rows, row):
            rows[name].append(value)
    like = state.boxes
    next_state = BoundedNMSState(
        torch.stack(rows["boxes"]) if s else like.new_empty(like.shape),
        torch.stack(rows["extra"]) if s else state.extra.new_empty(state.extra.shape),
        torch.tensor(rows["scores"], dtype=like.dtype).reshape(s),
        torch.tensor(rows["labels"], dtype=torch.long).reshape(s),
        torch.tensor(rows["ids"], dtype=torch.long).reshape(s),
        step.counts[0].clone(), torch.tensor(first + sum(valid)))
    removed_ids = [int(state.ids[i]) if 0 <= i < s else -1 for i in step.removed.tolist()]
    added_ids = [new_ids[i] if 0 <= i < k else -1 for i in step.added.tolist()]
    return next_state, torch.tensor(added_ids, dtype=torch.long), torch.tensor(
        removed_ids, dtype=torch.long)


def random_inputs(rng, s, k, d=7, e=2, dtype=torch.float32, nan_share=0.2):
    """A state of capacity s, k candidates and a step whose indices are random (some -1 and
    some out of range, which the op treats as -1)."""
    def floats(*shape):
        return torch.from_numpy(rng.normal(size=shape)).to(dtype)

    scores = torch.from_numpy(rng.random(k)).to(dtype)
    scores[torch.from_numpy(rng.random(k) < nan_share)] = float("nan")
    state = BoundedNMSState(floats(s, d), floats(s, e), torch.from_numpy(rng.random(s)).to(dtype),
                          torch.from_numpy(rng.integers(0, 10, s)),
                          torch.from_numpy(rng.integers(-1, 1000, s)),
                          torch.tensor(int(rng.integers(0, s + 1))),
                          torch.tensor(int(rng.integers(0, 500))))
    step = BoundedNMSStep(torch.from_numpy(rng.integers(-2, s + k + 3, s)),
                          torch.from_numpy(rng.integers(-2, s + 3, s)),
                          torch.from_numpy(rng.integers(-2, k + 3, k)),
                          torch.from_numpy(rng.integers(0, s + 1, 3)))
    return step, state, floats(k, d), floats(k, e), scores, torch.from_numpy(
        rng.integers(0, 10, k))


def assert_same(got, want, *context):
    """Bit-equal, NaN where NaN (candidate scores may be NaN)."""
    assert got.dtype == want.dtype and got.shape == want.shape, context
    torch.testing.assert_close(got, want, rtol=0, atol=0, equal_nan=True, msg=str(context))


def empty_like_state(state):
    """A second buffer set filled with garbage, so that stale values would show."""
    return BoundedNMSState(*(torch.full_like(t, 7) for t in state))


def moved(values, device):
    return type(values)(*(t.to(device) for t in values))


def run(step, state, boxes, extra, scores, labels, threshold, device):
    state = moved(state, device)
    out = moved(empty_like_state(state), device)
    ids = gather_nms_state(moved(step, device), state, boxes.to(device), extra.to(device),
                           scores.to(device), labels.to(device), threshold, out)
    return moved(out, "cpu"), [t.cpu() for t in ids]


def assert_matches(rng, device, s, k, dtype=torch.float32, threshold=0.4):
    step, state, boxes, extra, scores, labels = random_inputs(rng, s, k, dtype=dtype)
    want, want_added, want_removed = reference(step, state, boxes, extra, scores, labels,
                                               threshold)
    got, (added, removed) = run(step, state, boxes, extra, scores, labels, threshold, device)
    for name, g, w in zip(want._fields, got, want):
        assert_same(g, w, name, s, k, dtype)
    assert torch.equal(added, want_added)
    assert torch.equal(removed, want_removed)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.float16, torch.bfloat16])
def test_matches_the_reference(rng, device, dtype):
    for s, k in ((40, 60), (0, 30), (30, 0), (0, 0), (1, 1), (5, 2500)):
        assert_matches(rng, device, s, k, dtype)


@settings(max_examples=40, deadline=None, database=None)
@given(s=st.integers(0, 40), k=st.integers(0, 70), d=st.sampled_from([5, 7]),
       e=st.integers(0, 3), threshold=st.sampled_from([-np.inf, 0.0, 0.5, np.inf]),
       seed=st.integers(0, 2**32 - 1))
def test_property_matches_the_reference(s, k, d, e, threshold, seed):
    rng = np.random.default_rng(seed)
    step, state, boxes, extra, scores, labels = random_inputs(rng, s, k, d, e)
    want, want_added, want_removed = reference(step, state, boxes, extra, scores, labels,
                                               threshold)
    got, (added, removed) = run(step, state, boxes, extra, scores, labels, threshold, "cpu")
    for name, g, w in zip(want._fields, got, want):
        assert_same(g, w, name)
    assert torch.equal(added, want_added) and torch.equal(removed, want_removed)


def test_non_contiguous_inputs(rng):
    step, state, boxes, extra, scores, labels = random_inputs(rng, 20, 30)
    want = run(step, state, boxes, extra, scores, labels, 0.4, "cpu")
    strided = BoundedNMSState(*(torch.stack((t, t), -1)[..., 0] for t in state))
    assert not strided.boxes.is_contiguous()
    got = run(step, strided, boxes.t().contiguous().t(), extra, scores, labels, 0.4, "cpu")
    for g, w in zip(got[0], want[0]):
        assert_same(g, w)


@pytest.mark.parametrize("device", DEVICES)
def test_opcheck(rng, device):
    step, state, boxes, extra, scores, labels = random_inputs(rng, 12, 20)
    state = moved(state, device)
    out = moved(empty_like_state(state), device)
    torch.library.opcheck(torch.ops.polarstream.gather_nms_state.default,
                          (*moved(step, device), *state[:5], state.num_candidates,
                           boxes.to(device), extra.to(device), scores.to(device),
                           labels.to(device), 0.4, *out))


def test_bad_input_raises_clear_errors(rng):
    step, state, boxes, extra, scores, labels = random_inputs(rng, 6, 8)
    out = empty_like_state(state)
    args = (step, state, boxes, extra, scores, labels, 0.4)
    with pytest.raises(RuntimeError, match="next_boxes must not share memory with kept_boxes"):
        gather_nms_state(*args, state)
    with pytest.raises(RuntimeError, match="next_labels must not share memory with next_ids"):
        gather_nms_state(*args, out._replace(ids=out.labels))
    with pytest.raises(RuntimeError, match="next_scores must be contiguous"):
        gather_nms_state(*args, out._replace(scores=torch.zeros(12)[::2]))
    with pytest.raises(RuntimeError, match=r"added must have shape \[8\]"):
        gather_nms_state(step._replace(added=step.added[:3]), *args[1:], out)
    with pytest.raises(RuntimeError, match="scores must be Float, got Double"):
        gather_nms_state(step, state, boxes, extra, scores.double(), labels, 0.4, out)
    with pytest.raises(RuntimeError, match="labels must be Long, got Int"):
        gather_nms_state(step, state, boxes, extra, scores, labels.int(), 0.4, out)
    with pytest.raises(RuntimeError, match="score_threshold must not be NaN"):
        gather_nms_state(step, state, boxes, extra, scores, labels, float("nan"), out)
    with pytest.raises(RuntimeError, match="kept_boxes must be a floating point tensor"):
        gather_nms_state(step, state._replace(boxes=state.boxes.long()), boxes, extra, scores,
                         labels, 0.4, out)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16, torch.float32])
def test_the_threshold_is_rounded_to_the_scores_dtype(rng, device, dtype):
    """A score equal to the rounded threshold is not above it, the next value up is, on every
    backend and in both bounded ops."""
    threshold = 0.1
    at = torch.tensor(threshold, dtype=dtype)
    up = torch.nextafter(at, torch.tensor(1.0, dtype=dtype))
    step, state, _, extra, _, labels = random_inputs(rng, 4, 4, dtype=dtype)
    boxes = torch.tensor([[10.0 * i, 0, 0, 1, 1, 1, 0] for i in range(4)], dtype=dtype)
    scores = torch.stack((at, up, at, up))
    _, (added, _) = run(step._replace(added=torch.arange(4)), state, boxes, extra, scores,
                        labels, threshold, device)
    first = int(state.num_candidates)
    assert added.tolist() == [-1, first, -1, first + 1]
    on = dict(device=device)
    kept = stateful_nms_bounded(state.boxes.to(**on), state.scores.to(**on), None,
                                torch.tensor(0, **on), boxes.to(**on), scores.to(**on), None,
                                threshold, 0.1, "union", torch.tensor(4, **on))
    assert kept.counts.tolist()[2] == 2 and sorted(kept.added[:2].tolist()) == [1, 3]


@requires_cuda
def test_cuda_matches_cpu_and_reads_nothing_back(rng):
    for s, k in ((300, 1000), (500, 3000), (0, 5), (7, 0)):
        step, state, boxes, extra, scores, labels = random_inputs(rng, s, k)
        want = run(step, state, boxes, extra, scores, labels, 0.4, "cpu")
        on = [moved(step, "cuda"), moved(state, "cuda"), boxes.cuda(), extra.cuda(),
              scores.cuda(), labels.cuda()]
        out = moved(empty_like_state(state), "cuda")
        torch.cuda.synchronize()
        torch.cuda.set_sync_debug_mode("error")
        try:
            ids = gather_nms_state(*on, 0.4, out)
        finally:
            torch.cuda.set_sync_debug_mode("default")
        for g, w in zip(moved(out, "cpu"), want[0]):
            assert_same(g, w, s, k)
        for g, w in zip(ids, want[1]):
            assert torch.equal(g.cpu(), w)
