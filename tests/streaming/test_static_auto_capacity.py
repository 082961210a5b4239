"""``StreamingRuntime(model, max_points="auto")``: the static mode's buffers grow to the next power
of two when a sector needs it, mid-sweep too, and it still streams as the staged runtime."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from devices import requires_cuda
from model_fixtures import lidar_points, pose, random_eval_model
from polarstream.data.sectors import slice_points
from polarstream.models import ContextMode, small_config
from polarstream.models.inference import inference_model
from polarstream.streaming import StreamingRuntime
from polarstream.streaming.runtime import INITIAL_MAX_POINTS


def growing_sweeps(rng, sizes):
    """One sweep per cloud size, each cut into 4 sectors, all sectors present; sector 2 also
    holds the sector-2 points of a second, independent cloud of that size, so that it is the
    largest (no near-duplicate points: their near-equal scores would let rounding reorder the
    NMS between the runtimes)."""
    sweeps = []
    for i, n in enumerate(sizes):
        cloud, extra = lidar_points(rng, n), lidar_points(rng, n)
        dense = extra[slice_points(extra, 4)[2].indices]
        sweeps.append((np.concatenate([cloud, dense]).astype(cloud.dtype),
                       pose(0.7 * i, -0.2 * i, 0.03 * i)))
    return sweeps


def sector_sizes(cloud):
    return [len(p.indices) for p in slice_points(cloud, 4)]


def stream_sweep(runtime, cloud, world_from_lidar):
    results = [runtime.process_sector(cloud[p.indices], p.sector, world_from_lidar)
               for p in slice_points(cloud, 4)]
    return [(r.added_ids, r.removed_ids, r.labels) for r in results], runtime.end_sweep()


def assert_same_sweep(got, want):
    (got_sectors, got_sweep), (want_sectors, want_sweep) = got, want
    for g, w in zip(got_sectors, want_sectors):
        assert all(torch.equal(a, b) for a, b in zip(g, w))
    assert torch.equal(got_sweep.box_ids, want_sweep.box_ids)
    assert torch.equal(got_sweep.labels, want_sweep.labels)
    assert torch.equal(got_sweep.panoptic, want_sweep.panoptic)
    for g, w in zip(got_sweep.detections, want_sweep.detections):
        torch.testing.assert_close(g, w, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("nms_mode", ["union", "fixed", "sector"])  # sector: not deferred
def test_auto_capacity_grows_mid_sweep_and_streams_as_the_staged_runtime(rng, one_thread,
                                                                         nms_mode):
    config = small_config(4, ContextMode.BIDIRECTIONAL)
    config = replace(config, postprocess=replace(config.postprocess, nms_mode=nms_mode))
    network = inference_model(random_eval_model(config), torch.float64)
    staged, auto = StreamingRuntime(network), StreamingRuntime(network, max_points="auto")
    assert auto.static.grow and auto.static.max_points == INITIAL_MAX_POINTS
    capacities = []
    for cloud, world_from_lidar in growing_sweeps(rng, (900, 3000, 1200, 9000)):
        sizes = sector_sizes(cloud)
        assert sizes[2] > max(sizes[:2])
        auto.static._allocate_points(sizes[0])  # sector 0 fits, sector 2 grows it mid-sweep
        before = auto.static.max_points
        assert_same_sweep(stream_sweep(auto, cloud, world_from_lidar),
                          stream_sweep(staged, cloud, world_from_lidar))
        after = auto.static.max_points
        assert after == 1 << (max(sizes) - 1).bit_length()  # the next power of two
        capacities.append(after)
    assert len(set(capacities)) > 1


def test_a_fixed_capacity_still_refuses_and_a_bad_one_names_auto(rng, one_thread):
    network = inference_model(random_eval_model(small_config(4)), torch.float64)
    fixed = StreamingRuntime(network, max_points=100)
    assert not fixed.static.grow
    with pytest.raises(ValueError, match="more than max_points = 100"):
        fixed.process_sector(lidar_points(rng, 101), 0, np.eye(4))
    for bad in ("Auto", "256", ""):
        with pytest.raises(ValueError, match="a positive integer or 'auto'"):
            StreamingRuntime(network, max_points=bad)


def test_reallocating_the_points_drops_the_captured_graphs(one_thread):
    """A graph reads the buffers it was captured with: any reallocation of the point buffers
    (growing, or a capacity set anew) drops every captured step and its outputs."""
    static = StreamingRuntime(inference_model(random_eval_model(small_config(4)), torch.float64),
                              max_points="auto").static
    for capacity in (64, 4096):
        static._graphs[(0, True, 0)], static._outputs[(0, True, 0)] = object(), object()
        static._allocate_points(capacity)
        assert not static._graphs and not static._outputs
        assert static.max_points == capacity and static.points.shape[0] == capacity
    static._graphs[(1, False, 1)] = object()
    static._grow_to(5000)
    assert not static._graphs and static.max_points == 8192


@requires_cuda
def test_auto_capacity_on_cuda_captures_again_after_growing(rng):
    config = small_config(4, ContextMode.BIDIRECTIONAL)
    network = inference_model(random_eval_model(config, torch.float64).cuda(), torch.float64)
    staged, auto = StreamingRuntime(network), StreamingRuntime(network, max_points="auto")
    assert auto.static.graphs
    for i, (cloud, world_from_lidar) in enumerate(growing_sweeps(rng, (1500, 1500, 6000))):
        if i == 2:  # graphs captured at the first capacity; sector 2 of this sweep grows it
            assert auto.static._graphs
            auto.static._allocate_points(sector_sizes(cloud)[0])
        got, want = stream_sweep(auto, cloud, world_from_lidar), stream_sweep(staged, cloud,
                                                                              world_from_lidar)
        (_, got_sweep), (_, want_sweep) = got, want
        assert torch.equal(got_sweep.box_ids, want_sweep.box_ids)
        assert (got_sweep.labels == want_sweep.labels).float().mean() > 0.999
        torch.testing.assert_close(got_sweep.detections.boxes, want_sweep.detections.boxes,
                                   rtol=1e-9, atol=1e-9)
        assert auto.static._graphs  # captured at this capacity
    assert auto.static.max_points >= max(sector_sizes(cloud))
