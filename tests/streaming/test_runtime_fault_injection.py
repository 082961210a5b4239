"""One long stream (over 10,000 sectors of the small network) that mixes every fault class the
runtime documents; each is handled as promised, memory stays flat, and a clean sweep after the
faults equals the same sweep of a fault-free stream."""

import collections
import dataclasses
import os

import numpy as np
import pytest
import torch

from model_fixtures import lidar_points, pose
from polarstream.data.sectors import slice_points
from polarstream.models import PolarStreamModel, small_config
from polarstream.streaming import StreamingRuntime

pytestmark = pytest.mark.usefixtures("one_thread")

NUM_SECTORS = 32
SECTORS = 10_000  # sectors run (faulty ones included) before the clean check
FAULTS = ("missing", "empty", "out_of_order", "outside", "nan_point", "dropped_sweep", "reset")


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _check_sector_result(result, num_points):
    assert result.labels.shape == (num_points,)
    if num_points:
        assert int(result.labels.min()) >= 1 and int(result.labels.max()) <= 16
    assert torch.isfinite(result.added.boxes).all() and torch.isfinite(result.added.scores).all()


def _clean_sweep(runtime, points, ego_pose):
    for part in slice_points(points, NUM_SECTORS):
        runtime.process_sector(points[part.indices], part.sector, ego_pose)
    return runtime.end_sweep()


@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="reads the RSS from /proc")
def test_a_long_stream_with_every_fault_class(rng):
    torch.manual_seed(int(rng.integers(2**31)))
    config = small_config(NUM_SECTORS)
    # random weights score most cells; a trained network's few candidates keep the NMS cheap
    config = dataclasses.replace(config, postprocess=dataclasses.replace(config.postprocess,
                                                                         top_k=16))
    model = PolarStreamModel(config).eval()
    runtime = StreamingRuntime(model)
    clouds = [lidar_points(rng, 1200) for _ in range(4)]
    parts = [slice_points(c, NUM_SECTORS) for c in clouds]
    outside = lidar_points(rng, 40)
    outside[:, :2] *= 80.0 / np.maximum(np.hypot(outside[:, 0], outside[:, 1]), 1e-3)[:, None]
    injected, sectors_run = collections.Counter(), 0
    state_sizes, rss = [], []
    ego = np.eye(4)
    sweep = 0
    while sectors_run < SECTORS:
        sweep += 1
        ego = ego @ pose(0.4, 0.05, 0.01)
        if sweep == 20:
            rss.append(_rss_bytes())
        fault = FAULTS[int(rng.integers(len(FAULTS)))] if rng.random() < 0.6 else None
        if fault == "dropped_sweep":
            injected[fault] += 1
            continue
        if fault == "reset":
            injected[fault] += 1
            runtime.reset()
        k = int(rng.integers(len(clouds)))
        target = int(rng.integers(NUM_SECTORS))
        fed = 0
        for part in parts[k]:
            points = clouds[k][part.indices]
            if part.sector == target and fault == "missing":
                injected[fault] += 1
                continue
            if part.sector == target and fault == "empty":
                injected[fault] += 1
                points = points[:0]
            if part.sector == target and fault == "outside":
                injected[fault] += 1
                points = outside
            if part.sector == target and fault == "nan_point" and len(points):
                injected[fault] += 1
                points = points.copy()
                points[0, int(rng.integers(5))] = np.nan
            result = runtime.process_sector(points, part.sector, ego)
            _check_sector_result(result, len(points))
            sectors_run += 1
            fed += 1
            if part.sector == target and fault == "out_of_order":
                injected[fault] += 1
                before = runtime.state_nbytes()
                with pytest.raises(ValueError, match="increase"):
                    runtime.process_sector(points, max(part.sector - 1, 0), ego)
                assert runtime.state_nbytes() == before
        assert fed
        sweep_result = runtime.end_sweep()
        assert torch.isfinite(sweep_result.detections.boxes).all()
        state_sizes.append(runtime.state_nbytes())
    rss.append(_rss_bytes())
    assert all(injected[f] > 0 for f in FAULTS), (sectors_run, injected)
    # a reset leaves no previous sweep for one sweep (half the context); nothing ever grows
    steady = collections.Counter(state_sizes).most_common(1)[0][0]
    assert max(state_sizes) == steady, "the state grows past its steady size"
    assert rss[1] - rss[0] < 64 * 2**20, f"RSS grew from {rss[0]} to {rss[1]} bytes"

    # after a reset, a clean sweep equals the same sweep of a fresh stream exactly (without a
    # reset the bidirectional context carries every earlier sweep forward, attenuated: the
    # lockstep test below compares those sweeps with the faults' documented equivalents)
    fresh = StreamingRuntime(model)
    runtime.reset()
    for cloud, ego_pose in ((clouds[0], ego), (clouds[1], ego @ pose(0.4, 0.0, 0.01))):
        a, b = _clean_sweep(runtime, cloud, ego_pose), _clean_sweep(fresh, cloud, ego_pose)
        assert torch.equal(a.detections.boxes, b.detections.boxes)
        assert torch.equal(a.labels, b.labels) and torch.equal(a.panoptic, b.panoptic)
    print(f"sectors run {sectors_run}, faults {dict(injected)}, state {state_sizes[-1]} bytes, "
          f"RSS {rss[0] / 2**20:.1f} -> {rss[1] / 2**20:.1f} MiB")


def test_faults_equal_their_documented_equivalents_sweep_by_sweep(rng):
    """A faulty stream and a clean one fed what the runtime promises each fault is equivalent
    to (a NaN point = the point removed, an all-outside sector = an empty one, a refused
    out-of-order call = no call) give identical boxes and labels after every sweep."""
    num_sectors = 8
    torch.manual_seed(int(rng.integers(2**31)))
    model = PolarStreamModel(small_config(num_sectors)).eval()
    faulty, clean = StreamingRuntime(model), StreamingRuntime(model)
    outside = lidar_points(rng, 30)
    outside[:, :2] *= 75.0 / np.maximum(np.hypot(outside[:, 0], outside[:, 1]), 1e-3)[:, None]
    ego = np.eye(4)
    for sweep in range(24):
        ego = ego @ pose(0.3, 0.02, 0.02)
        cloud = lidar_points(rng, 1500)
        for part in slice_points(cloud, num_sectors):
            points = cloud[part.indices]
            fault = rng.choice(["none", "nan_point", "outside", "out_of_order"])
            if fault == "nan_point" and len(points) > 1:
                poisoned = points.copy()
                poisoned[0, int(rng.integers(5))] = rng.choice([np.nan, np.inf, -np.inf])
                a = faulty.process_sector(poisoned, part.sector, ego)
                b = clean.process_sector(points[1:], part.sector, ego)
                assert torch.equal(a.labels[1:], b.labels)
            elif fault == "outside":
                a = faulty.process_sector(outside, part.sector, ego)
                b = clean.process_sector(points[:0], part.sector, ego)
            else:
                a = faulty.process_sector(points, part.sector, ego)
                b = clean.process_sector(points, part.sector, ego)
                if fault == "out_of_order":
                    with pytest.raises(ValueError):
                        faulty.process_sector(points, part.sector, ego)
            assert torch.equal(a.added.boxes, b.added.boxes)
        x, y = faulty.end_sweep(), clean.end_sweep()
        assert torch.equal(x.detections.boxes, y.detections.boxes)
        assert torch.equal(x.box_ids, y.box_ids)
