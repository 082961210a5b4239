"""Streaming runtime: n = 1 equals the plain forward, state handling, bad input, bounded memory."""

import numpy as np
import pytest
import torch

from devices import DEVICES
from model_fixtures import lidar_points
from polarstream.data.sectors import slice_points
from polarstream.models import ContextMode, PolarStreamModel, small_config
from polarstream.models.heads.segmentation import point_cells, point_logits
from polarstream.models.postprocess import SweepDetections, decode_detections
from polarstream.models.geometry import grid_at_stride
from polarstream.streaming import StreamingRuntime

pytestmark = pytest.mark.usefixtures("one_thread")


def stream(runtime, points, num_sectors, pose=None, skip=()):
    pose = np.eye(4) if pose is None else pose
    results = [runtime.process_sector(points[s.indices], s.sector, pose, indices=s.indices)
               for s in slice_points(points, num_sectors) if s.sector not in skip]
    return results, runtime.end_sweep()


@pytest.mark.parametrize("context", list(ContextMode))
def test_one_sector_stream_equals_the_plain_full_sweep_forward(rng, context):
    config = small_config(1, context)
    model = PolarStreamModel(config).eval()
    points = lidar_points(rng, 6000)
    _, sweep = stream(StreamingRuntime(model), points, 1)
    with torch.no_grad():
        tensor = torch.from_numpy(points)
        out = model(tensor)
        head_grid = grid_at_stride(config.sector_grid, config.head_stride)
        candidates = decode_detections(out.detection, head_grid, config.postprocess, True)[0]
        nms = SweepDetections(config.postprocess)
        nms.update(candidates)
        expected = nms.kept()
        labels = point_logits(out.segmentation,
                              point_cells(tensor, out.pillars.index, config.sector_grid)).argmax(1) + 1
    for got, want in zip(sweep.detections, expected):
        torch.testing.assert_close(got, want, rtol=0, atol=0)
    assert torch.equal(sweep.labels, labels)
    assert torch.equal(sweep.point_indices, torch.arange(len(points)))


def test_sweep_result_covers_every_keyframe_point_in_order(rng):
    num_sectors = 8
    runtime = StreamingRuntime(PolarStreamModel(small_config(num_sectors)).eval())
    points = lidar_points(rng, 5000)
    keyframe_count = 3000
    for s in slice_points(points, num_sectors):
        result = runtime.process_sector(points[s.indices], s.sector, np.eye(4), indices=s.indices,
                                        keyframe=s.indices < keyframe_count)
        assert result.labels.shape == (len(s.indices),)
        assert result.labels.min() >= 1 and result.labels.max() <= 16
        assert result.timing.capture == pytest.approx(50.0 / num_sectors)
        assert result.timing.end_to_end >= result.timing.runtime > 0
    sweep = runtime.end_sweep()
    assert torch.equal(sweep.point_indices, torch.arange(keyframe_count))
    assert torch.equal(sweep.panoptic // 1000, sweep.labels)
    assert len(sweep.detections.boxes) <= 83 * num_sectors
    assert sweep.sectors == list(range(num_sectors))


def test_second_sweep_uses_the_previous_one_and_reset_forgets_it(rng):
    num_sectors = 4
    runtime = StreamingRuntime(PolarStreamModel(small_config(num_sectors)).eval())
    points = lidar_points(rng, 4000)
    _, first = stream(runtime, points, num_sectors)
    assert runtime.context.has_previous
    _, second = stream(runtime, points, num_sectors)
    runtime.reset()
    _, after_reset = stream(runtime, points, num_sectors)
    for a, b in zip(first.detections, after_reset.detections):
        assert torch.equal(a, b)
    assert torch.equal(first.labels, after_reset.labels)
    assert not all(torch.equal(a, b) for a, b in zip(first.detections, second.detections)) or \
        not torch.equal(first.labels, second.labels)


def test_ego_motion_between_sweeps_is_used(rng):
    num_sectors = 4
    model = PolarStreamModel(small_config(num_sectors)).eval()
    points = lidar_points(rng, 4000)
    moved = np.eye(4)
    moved[:3, 3] = [3.0, -1.0, 0.0]
    results = []
    for pose in (np.eye(4), moved):
        runtime = StreamingRuntime(model)
        stream(runtime, points, num_sectors)
        _, sweep = stream(runtime, points, num_sectors, pose=pose)
        results.append(sweep)
        assert sweep.ego_motion[0].tolist() == pytest.approx([pose[0, 3], pose[1, 3], 0.0])
    assert not torch.equal(results[0].detections.scores, results[1].detections.scores)


def test_empty_sector_missing_sector_and_zero_point_cloud(rng):
    num_sectors = 4
    runtime = StreamingRuntime(PolarStreamModel(small_config(num_sectors)).eval())
    empty = np.zeros((0, 5), np.float32)
    result = runtime.process_sector(empty, 0, np.eye(4))
    assert result.labels.shape == (0,)
    assert torch.isfinite(result.added.boxes).all()
    points = lidar_points(rng, 4000)
    sectors = slice_points(points, num_sectors)
    runtime.process_sector(points[sectors[2].indices], 2, np.eye(4), indices=sectors[2].indices)
    sweep = runtime.end_sweep()
    assert sweep.sectors == [0, 2]
    assert torch.equal(sweep.point_indices, torch.from_numpy(np.sort(sectors[2].indices)))
    # the rows of the missing sectors 1 and 3 are zeros in the previous-sweep maps
    for kept in runtime.context.previous:
        rows = kept.shape[2] // num_sectors
        assert torch.count_nonzero(kept[:, :, rows:2 * rows]) == 0
        assert torch.count_nonzero(kept[:, :, 3 * rows:]) == 0
    for i in range(num_sectors):
        runtime.process_sector(empty, i, np.eye(4))
    sweep = runtime.end_sweep()
    assert sweep.labels.shape == (0,) and sweep.panoptic.shape == (0,)


def test_nan_points_get_a_defined_result(rng):
    runtime = StreamingRuntime(PolarStreamModel(small_config(1)).eval())
    points = lidar_points(rng, 2000)
    points[::7, int(rng.integers(3))] = np.nan
    points[::11, 0] = np.inf
    result = runtime.process_sector(points, 0, np.eye(4))
    assert result.labels.min() >= 1 and result.labels.max() <= 16
    assert torch.isfinite(result.added.boxes).all()
    sweep = runtime.end_sweep()
    assert sweep.panoptic.shape == (len(points),)


def test_bad_input_raises_clear_errors(rng):
    runtime = StreamingRuntime(PolarStreamModel(small_config(4)).eval())
    points = lidar_points(rng, 100)
    with pytest.raises(ValueError, match=r"\[N, 5\]"):
        runtime.process_sector(points[:, :3], 0, np.eye(4))
    with pytest.raises(ValueError, match="outside"):
        runtime.process_sector(points, 4, np.eye(4))
    runtime.process_sector(points, 1, np.eye(4))
    with pytest.raises(ValueError, match="increase"):
        runtime.process_sector(points, 1, np.eye(4))
    with pytest.raises(ValueError, match="increase"):
        runtime.process_sector(points, 0, np.eye(4))
    moved = np.eye(4)
    moved[0, 3] = 1.0
    with pytest.raises(ValueError, match="pose"):
        runtime.process_sector(points, 2, moved)
    with pytest.raises(ValueError, match="4x4"):
        runtime.process_sector(points, 3, np.full((4, 4), np.nan))
    runtime.end_sweep()
    with pytest.raises(RuntimeError, match="without any sector"):
        runtime.end_sweep()


def test_two_hundred_sectors_keep_memory_flat(rng):
    num_sectors = 8
    runtime = StreamingRuntime(PolarStreamModel(small_config(num_sectors)).eval())
    points = lidar_points(rng, 2000)
    sizes = []
    pose = np.eye(4)
    for sweep in range(25):
        pose = pose.copy()
        pose[0, 3] += 0.5
        for s in slice_points(points, num_sectors):
            runtime.process_sector(points[s.indices], s.sector, pose, indices=s.indices)
        runtime.end_sweep()
        sizes.append(runtime.state_nbytes())
    assert len(set(sizes[1:])) == 1, sizes


@pytest.mark.parametrize("device", DEVICES)
def test_a_host_pack_gives_back_every_tensor_with_its_shape_and_dtype(rng, device):
    """A pending result's tensors travel to the host as one buffer of bytes."""
    from polarstream.streaming.host_copy import HostPack, pack_bytes
    dtypes = [torch.float32, torch.int64, torch.float64, torch.bool, torch.bfloat16, torch.int32,
              torch.uint8, torch.float16]
    tensors = []
    for _ in range(int(rng.integers(1, 12))):
        dtype = dtypes[int(rng.integers(len(dtypes)))]
        shape = [(int(rng.integers(0, 5)), 7), (int(rng.integers(0, 5)),), (0, 2), (3,), ()][
            int(rng.integers(5))]
        values = torch.from_numpy(np.asarray(rng.normal(size=shape) * 100)).to(dtype).to(device)
        if values.dim() == 2 and rng.random() < 0.5:
            values = values[:, ::2]  # not contiguous
        tensors.append(values)
    packed = pack_bytes(tensors)
    assert packed.buffer.dtype == torch.uint8 and packed.buffer.dim() == 1
    back = HostPack(packed)
    if device == "cuda":
        torch.cuda.synchronize()
    for got, want in zip(back.unpack(), tensors, strict=True):
        assert got.device.type == "cpu" and got.dtype == want.dtype and got.shape == want.shape
        assert torch.equal(got, want.cpu())
    assert back.nbytes() == sum(t.numel() * t.element_size() for t in tensors)


def test_a_pending_result_reads_the_same_fields_from_its_packed_host_copy(rng):
    """The GPU form of a deferred sector result (its outputs packed into bytes, the labels of all
    ``max_points`` rows) gives the fields of the one holding its tensors."""
    from polarstream.models.postprocess import Detections
    from polarstream.ops import BoundedUpdate
    from polarstream.streaming.host_copy import HostPack, pack_bytes
    from polarstream.streaming.runtime import PendingSectorResult
    from polarstream.streaming.timing import SectorTiming
    k, s, capacity, n = (int(v) for v in rng.integers(1, 9, size=4))
    num_added, removed = int(rng.integers(0, k + 1)), int(rng.integers(0, s + 1))
    candidates = Detections(torch.randn(k, 7, dtype=torch.float64),
                            torch.randn(k, 2, dtype=torch.float64),
                            torch.rand(k, dtype=torch.float64), torch.randint(0, 10, (k,)))
    added = torch.full((k,), -1)
    added[:num_added] = torch.from_numpy(np.sort(rng.choice(k, num_added, replace=False)))
    update = BoundedUpdate(added, torch.randint(0, 99, (k,)), torch.randint(0, 99, (s,)),
                           torch.tensor([capacity, removed, num_added]))
    all_labels = torch.randint(1, 17, (n + int(rng.integers(0, 5)),))
    stats = torch.randint(0, 50, (4,))
    timing = SectorTiming(*([0.0] * len(SectorTiming._fields)))
    packed = HostPack(pack_bytes((*candidates, *update, all_labels, stats)))
    host = PendingSectorResult(3, candidates, update, all_labels[:n], stats, lambda: timing,
                               packed)
    own = PendingSectorResult(3, candidates, update, all_labels[:n], stats, lambda: timing)
    assert host.nbytes() == packed.nbytes()
    assert torch.equal(host.point_labels(), all_labels[:n])
    assert torch.equal(host.pillar_stats(), stats)
    for name in ("added_ids", "removed_ids", "labels"):
        assert torch.equal(getattr(host, name), getattr(own, name)), name
    assert host.added_ids.shape == (num_added,) and host.removed_ids.shape == (removed,)
    for got, want in zip(host.added, own.added, strict=True):
        assert torch.equal(got, want)
    assert host.timing == timing


@pytest.mark.parametrize("static", [False, True])
def test_default_explicit_and_shuffled_rows_give_the_same_sweep(rng, static):
    """The default rows (consecutive over the sectors fed, kept lazily), the same rows given
    explicitly, and each sector's points in a shuffled order with their rows beside them: the
    sweep lists the same key-frame points in ascending row order with the same labels."""
    num_sectors = 4
    model = PolarStreamModel(small_config(num_sectors)).eval()
    points = lidar_points(rng, 3000)
    sectors = slice_points(points, num_sectors)
    order = np.concatenate([s.indices for s in sectors])
    keyframe_count = 2000
    sweeps = []
    for how in ("default", "explicit", "shuffled"):
        runtime = StreamingRuntime(model, max_points=2000 if static else None)
        fed = 0
        for s in sectors:
            rows = np.arange(fed, fed + len(s.indices))  # the rows as the default numbers them
            fed += len(rows)
            if how == "shuffled":
                rows = rng.permutation(rows)
            cloud = points[order][rows]
            keyframe = rows < keyframe_count
            if how == "default":
                runtime.process_sector(cloud, s.sector, np.eye(4), keyframe=keyframe)
            else:
                runtime.process_sector(cloud, s.sector, np.eye(4), indices=rows, keyframe=keyframe)
        sweeps.append(runtime.end_sweep())
    for sweep in sweeps:
        assert torch.equal(sweep.point_indices, torch.arange(keyframe_count))
    assert torch.equal(sweeps[0].labels, sweeps[1].labels)
    assert torch.equal(sweeps[0].panoptic, sweeps[1].panoptic)
    # shuffled points within a sector may change pillar float sums, not which rows come out
    assert (sweeps[2].labels == sweeps[0].labels).float().mean() > 0.99
