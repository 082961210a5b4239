"""Streaming runtime under faults: poisoned points, all-outside sectors, failed steps, bad sector
indices and poses, and one long stream mixing every fault class."""

import numpy as np
import pytest
import torch

from model_fixtures import lidar_points, pose
from polarstream.data.sectors import slice_points
from polarstream.models import PolarStreamModel, small_config
from polarstream.streaming import StreamingRuntime
from polarstream.streaming import runtime as runtime_module

pytestmark = pytest.mark.usefixtures("one_thread")


def _runtime(num_sectors, seed=0):
    torch.manual_seed(seed)
    return StreamingRuntime(PolarStreamModel(small_config(num_sectors)).eval())


def _feed(runtime, points, num_sectors, ego_pose, replace=None, skip=()):
    """Streams one sweep of ``points``; ``replace[s]`` is sector s's points instead of its slice."""
    replace = replace or {}
    for part in slice_points(points, num_sectors):
        if part.sector in skip:
            continue
        sector_points = replace.get(part.sector, points[part.indices])
        runtime.process_sector(sector_points, part.sector, ego_pose)
    return runtime.end_sweep()


def _assert_same_sweep(a, b):
    assert torch.equal(a.detections.boxes, b.detections.boxes)
    assert torch.equal(a.detections.scores, b.detections.scores)
    assert torch.equal(a.labels, b.labels) and torch.equal(a.panoptic, b.panoptic)


def test_poisoned_points_are_dropped_and_the_next_sweeps_are_unaffected(rng):
    num_sectors = 4
    sweeps = [lidar_points(rng, 3000) for _ in range(3)]
    poisoned = sweeps[0].copy()
    bad = rng.choice(len(poisoned), 20, replace=False)
    poisoned[bad[:10], 3] = np.nan                    # intensity
    poisoned[bad[10:15], 4] = np.inf                  # time lag
    poisoned[bad[15:], 2] = -np.inf                   # z
    clean = _runtime(num_sectors)
    faulty = _runtime(num_sectors)
    # the poisoned sweep equals the same sweep without those points, except for their labels
    keep = np.setdiff1d(np.arange(len(poisoned)), bad)
    first_faulty = _feed(faulty, poisoned, num_sectors, np.eye(4))
    first_clean = _feed(clean, sweeps[0][keep], num_sectors, np.eye(4))
    assert torch.isfinite(first_faulty.detections.scores).all()
    assert torch.equal(first_faulty.detections.boxes, first_clean.detections.boxes)
    for runtime in (clean, faulty):
        for context in runtime.context.previous:
            assert torch.isfinite(context).all()
    for k, points in enumerate(sweeps[1:], start=1):
        _assert_same_sweep(_feed(faulty, points, num_sectors, pose(0.3 * k, 0.0, 0.01 * k)),
                           _feed(clean, points, num_sectors, pose(0.3 * k, 0.0, 0.01 * k)))


def test_a_sector_with_no_point_in_the_grid_runs_like_an_empty_one(rng):
    num_sectors = 4
    points = lidar_points(rng, 3000)
    far = lidar_points(rng, 200) * np.array([40.0, 40.0, 1.0, 1.0, 1.0], np.float32)
    far[:, :2] += np.sign(far[:, :2]) * 60.0          # beyond the grid's 50 m
    empty = np.zeros((0, 5), np.float32)
    outside, reference = _runtime(num_sectors), _runtime(num_sectors)
    result = outside.process_sector(far, 0, np.eye(4))
    assert result.labels.shape == (len(far),)
    assert int(result.labels.min()) >= 1 and int(result.labels.max()) <= 16
    reference.process_sector(empty, 0, np.eye(4))
    for part in slice_points(points, num_sectors)[1:]:
        for runtime in (outside, reference):
            runtime.process_sector(points[part.indices], part.sector, np.eye(4))
    a, b = outside.end_sweep(), reference.end_sweep()
    assert torch.equal(a.detections.boxes, b.detections.boxes)
    _assert_same_sweep(_feed(outside, points, num_sectors, pose(0.5, 0.0, 0.0)),
                       _feed(reference, points, num_sectors, pose(0.5, 0.0, 0.0)))


def test_a_failed_step_leaves_the_state_as_it_was(rng, monkeypatch):
    num_sectors = 4
    points = lidar_points(rng, 3000)
    parts = slice_points(points, num_sectors)
    failing, reference = _runtime(num_sectors), _runtime(num_sectors)
    for runtime in (failing, reference):
        _feed(runtime, points, num_sectors, np.eye(4))
        runtime.process_sector(points[parts[0].indices], 0, pose(0.4, 0.0, 0.0))
    before = failing.state_nbytes()

    def broken_heads(*args):
        raise RuntimeError("injected")

    # fails after the backbone wrote its context and before the NMS runs
    monkeypatch.setattr(failing.model, "heads", broken_heads)
    with pytest.raises(RuntimeError, match="injected"):
        failing.process_sector(points[parts[1].indices], 1, pose(0.4, 0.0, 0.0))
    monkeypatch.undo()
    # fails after the NMS took the sector's candidates
    nms_calls = []
    monkeypatch.setattr(failing.detections.nms, "update",
                        lambda *a: nms_calls.append(1) or type(failing.detections.nms).update(
                            failing.detections.nms, *a))
    monkeypatch.setattr(runtime_module, "Detections", broken_heads)
    with pytest.raises(RuntimeError, match="injected"):
        failing.process_sector(points[parts[1].indices], 1, pose(0.4, 0.0, 0.0))
    monkeypatch.undo()
    assert nms_calls == [1]
    assert failing.state_nbytes() == before and failing.sectors == [0]
    # the failed sector counts as missing: the rest of the sweep equals a stream that skipped it
    for part in parts[2:]:
        for runtime in (failing, reference):
            runtime.process_sector(points[part.indices], part.sector, pose(0.4, 0.0, 0.0))
    _assert_same_sweep(failing.end_sweep(), reference.end_sweep())
    _assert_same_sweep(_feed(failing, points, num_sectors, pose(0.8, 0.0, 0.0)),
                       _feed(reference, points, num_sectors, pose(0.8, 0.0, 0.0)))


@pytest.mark.parametrize("sector", [1.5, "1", None, np.float64(1.0)])
def test_a_non_integer_sector_raises_before_anything_changes(rng, sector):
    points = lidar_points(rng, 2000)
    parts = slice_points(points, 4)
    bad, good = _runtime(4), _runtime(4)
    for runtime in (bad, good):
        runtime.process_sector(points[parts[0].indices], 0, np.eye(4))
    trailing = list(bad.context.trailing)
    with pytest.raises(ValueError, match="integer"):
        bad.process_sector(points[parts[1].indices], sector, np.eye(4))
    assert all(a is b for a, b in zip(trailing, bad.context.trailing))
    bad.process_sector(points[parts[1].indices], np.int64(1), np.eye(4))
    good.process_sector(points[parts[1].indices], 1, np.eye(4))
    _assert_same_sweep(bad.end_sweep(), good.end_sweep())


@pytest.mark.parametrize("broken", ["singular", "scaled", "sheared", "last_row"])
def test_a_pose_that_is_not_a_rigid_transform_is_refused_at_once(rng, broken):
    matrix = pose(1.0, 2.0, 0.3)
    if broken == "singular":
        matrix[:3, :3] = 0.0
    elif broken == "scaled":
        matrix[:3, :3] *= 2.0
    elif broken == "sheared":
        matrix[0, 1] += 0.1
    else:
        matrix[3, 0] = 1.0
    runtime = _runtime(2)
    with pytest.raises(ValueError, match="rigid"):
        runtime.process_sector(lidar_points(rng, 100), 0, matrix)
    assert runtime.sectors == [] and runtime.pose is None


def test_later_sectors_of_a_sweep_must_bring_the_sweeps_pose(rng):
    """The pose is checked in full at a sweep's first sector; a later sector's must equal it
    (within 1e-6), and one that is not even rigid is named as such."""
    matrix = pose(*rng.uniform(-5, 5, 2), float(rng.uniform(-3, 3)))
    points = lidar_points(rng, 800)
    parts = slice_points(points, 4)
    runtime = _runtime(4)
    runtime.process_sector(points[parts[0].indices], 0, matrix)
    nearby = matrix + rng.uniform(-1, 1, (4, 4)) * 5e-7 * np.r_[np.ones(3), 0][:, None]
    runtime.process_sector(points[parts[1].indices], 1, nearby)  # the same pose, rounded
    moved = pose(*(matrix[:2, 3] + 0.5), 0.0)
    with pytest.raises(ValueError, match="share the sweep's ego pose"):
        runtime.process_sector(points[parts[2].indices], 2, moved)
    for broken in (np.full((4, 4), np.nan), matrix * 2.0, matrix[:3]):
        with pytest.raises(ValueError, match="rigid"):
            runtime.process_sector(points[parts[2].indices], 2, broken)
    assert runtime.sectors == [0, 1]
    runtime.process_sector(points[parts[2].indices], 2, matrix.copy())
    assert runtime.sectors == [0, 1, 2]


@pytest.mark.parametrize("static", [False, True])
def test_a_poisoned_point_with_finite_xy_gets_the_label_of_its_cell(rng, static):
    """The documented label of a dropped point with finite x, y: its cell's, in the staged and the
    static mode alike (the static step's staging keeps its coordinates for the point labels)."""
    num_sectors = 4
    points = lidar_points(rng, 3000)
    twins = points[rng.choice(len(points), 40, replace=False)].copy()
    poisoned = twins.copy()
    poisoned[:, 3] = np.nan
    poisoned[::2, 4] = np.inf
    cloud = np.concatenate((points, twins, poisoned))
    torch.manual_seed(0)
    model = PolarStreamModel(small_config(num_sectors)).eval()
    if static:
        from polarstream.models.inference import inference_model
        runtime = StreamingRuntime(inference_model(model, torch.float32), max_points=2000)
    else:
        runtime = StreamingRuntime(model)
    sweep = _feed(runtime, cloud, num_sectors, np.eye(4))
    labels = torch.empty(len(cloud), dtype=torch.long)
    labels[sweep.point_indices] = sweep.labels
    order = np.concatenate([part.indices for part in slice_points(cloud, num_sectors)])
    by_row = torch.empty_like(labels)
    by_row[torch.from_numpy(order)] = labels  # the default rows number the points as fed
    n, k = len(points), len(twins)
    assert torch.equal(by_row[n + k:], by_row[n:n + k])
    assert len(set(by_row[n:n + k].tolist())) > 1  # the twins do not all share one label
