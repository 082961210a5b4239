"""The streaming baselines through ``StreamingRuntime``: every sector's result equals the model's
own sector-by-sector forward with the same memory state, over sweeps with ego motion, with
missing and empty sectors; reset and bounded state."""

import numpy as np
import pytest
import torch

from model_fixtures import lidar_points, pose
from polarstream.data.sectors import rotate_xy, sector_angle, slice_points
from polarstream.models import MemoryMode, PolarStreamModel, small_cartesian_config
from polarstream.models.registry import memory_state
from polarstream.models.geometry import grid_at_stride
from polarstream.models.heads.segmentation import point_cells, point_logits
from polarstream.models.postprocess import SweepDetections, decode_detections
from polarstream.streaming import StreamingRuntime
from polarstream.streaming.runtime import ego_motion

pytestmark = pytest.mark.usefixtures("one_thread")


def model_sweep(model, points, state, ego, skip=()):
    """The model's own forward, sector by sector: per sector (NMS update, point labels)."""
    config = model.config
    head_grid = grid_at_stride(config.sector_grid, config.head_stride)
    nms = SweepDetections(config.postprocess)
    results = []
    with torch.no_grad():
        for part in slice_points(points, config.num_sectors):
            if part.sector in skip:
                continue
            angle = sector_angle(part.sector, config.num_sectors)
            xyz = torch.from_numpy(points[part.indices])
            canonical = torch.cat((rotate_xy(xyz[:, :2], -angle), xyz[:, 2:]), 1)
            if state is not None:
                state.begin_sector(part.sector, ego)
            out = model(canonical, memory=state)
            candidates = decode_detections(out.detection, head_grid, config.postprocess,
                                           config.detection.rotation_invariant)[0]
            update = nms.update(candidates.rotated(angle))
            cells = point_cells(canonical, out.pillars.index, config.sector_grid)
            results.append((update, point_logits(out.segmentation, cells).argmax(1) + 1))
    if state is not None:
        state.end_sweep()
    return results


def runtime_sweep(runtime, points, ego_pose, skip=()):
    results = [runtime.process_sector(points[p.indices], p.sector, ego_pose, indices=p.indices)
               for p in slice_points(points, runtime.num_sectors) if p.sector not in skip]
    return results, runtime.end_sweep()


@pytest.mark.parametrize("memory", list(MemoryMode))
@pytest.mark.parametrize("num_sectors", [1, 4, 8])
def test_runtime_equals_the_models_sector_by_sector_forward(rng, memory, num_sectors):
    model = PolarStreamModel(small_cartesian_config(num_sectors, memory)).eval()
    runtime = StreamingRuntime(model)
    state = memory_state(model.config)
    poses = [pose(0, 0, 0), pose(1.5, -0.7, 0.04), pose(3.1, -1.2, 0.09)]
    skips = [(), (1,) if num_sectors > 2 else (), ()]
    clouds = [lidar_points(rng, 4000) for _ in poses]
    clouds[2] = clouds[1]
    for k, (ego_pose, points, skip) in enumerate(zip(poses, clouds, skips)):
        ego = None if k == 0 else ego_motion(poses[k - 1], ego_pose)
        expected = model_sweep(model, points, state, ego, skip)
        got, _ = runtime_sweep(runtime, points, ego_pose, skip)
        assert len(got) == len(expected)
        assert sum(len(r.added_ids) for r in got) > 0
        for result, (update, labels) in zip(got, expected):
            for a, b in zip(result.added, update.added):
                assert torch.equal(a, b)
            assert torch.equal(result.added_ids, update.added_ids)
            assert torch.equal(result.removed_ids, update.removed_ids)
            assert torch.equal(result.labels, labels)


@pytest.mark.parametrize("memory", list(MemoryMode))
def test_empty_sectors_reset_and_bounded_state(rng, memory):
    num_sectors = 8
    runtime = StreamingRuntime(PolarStreamModel(small_cartesian_config(num_sectors, memory)).eval())
    empty = np.zeros((0, 5), np.float32)
    for sector in range(num_sectors):
        result = runtime.process_sector(empty, sector, np.eye(4))
        assert result.labels.shape == (0,) and torch.isfinite(result.added.boxes).all()
    runtime.end_sweep()
    runtime.reset()
    points = lidar_points(rng, 3000)
    _, first = runtime_sweep(runtime, points, np.eye(4))
    sizes = []
    for k in range(6):
        runtime_sweep(runtime, points, pose(0.5 * k, 0, 0.01 * k))
        sizes.append(runtime.state_nbytes())
    assert len(set(sizes)) == 1
    runtime.reset()
    _, after_reset = runtime_sweep(runtime, points, np.eye(4))
    for a, b in zip(first.detections, after_reset.detections):
        assert torch.equal(a, b)
    assert torch.equal(first.labels, after_reset.labels)
