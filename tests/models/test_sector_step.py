"""``SectorStep`` (one sector with its streaming state as tensors, the graph that
``polarstream export --format aoti`` compiles) streams exactly as the StreamingRuntime does.

``TensorStateStream`` below keeps the state the way a caller of the package does
(examples/cpp/stream_sectors.cpp): zeros for "no context", the conv inputs written into the
sweep's maps, the last rows kept as the next trailing rows, the maps swapped at the sweep's end.
"""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from devices import requires_cuda
from model_fixtures import lidar_points, pose, random_eval_model
from polarstream.data.sectors import rotate_xy, sector_angle, slice_points
from polarstream.models import ContextMode, small_config
from polarstream.models.config import small_cartesian_config
from polarstream.models.inference import inference_model
from polarstream.models.inference.sector_step import SectorStep
from polarstream.models.postprocess import Detections, SweepDetections
from polarstream.models.config import PostprocessConfig
from polarstream.streaming import StreamingRuntime
from polarstream.streaming.runtime import ego_motion


class TensorStateStream:
    """A stream over ``SectorStep`` with the state held as tensors (module docstring)."""

    def __init__(self, step: SectorStep):
        self.step = step
        self.n = step.config.num_sectors
        self.mode = step.mode
        dtype = step.network.dtype if hasattr(step.network, "point_dtype") else torch.float64
        shapes = step.layer_shapes()
        self.trailing = [torch.zeros(1, c, 1, w, dtype=dtype) for c, _, w in shapes]
        self.current = [torch.zeros(1, c, h, w, dtype=dtype) for c, h, w in shapes]
        self.previous = [torch.zeros(1, c, h, w, dtype=dtype) for c, h, w in shapes]
        self.detections = SweepDetections(step.config.postprocess)
        self.previous_pose = None
        self.point_dtype = getattr(step.network, "point_dtype", dtype)

    def _zero_rows(self, first, end):
        for m in self.current:
            h = m.shape[2] // self.n
            m[:, :, first * h:end * h] = 0

    def stream(self, cloud, sectors, world_from_lidar):
        """Streams the sectors ``sectors`` (a subset, increasing) of ``cloud``; (kept boxes,
        their ids, labels [N] with 0 for points of missing sectors)."""
        ego = (torch.zeros(1, 3, dtype=torch.float64) if self.previous_pose is None
               else ego_motion(self.previous_pose, world_from_lidar))
        self.detections.reset()
        labels = torch.zeros(len(cloud), dtype=torch.long)
        last = -1
        for part in slice_points(cloud, self.n):
            if part.sector not in sectors:
                continue
            if part.sector != last + 1:
                for t in self.trailing:
                    t.zero_()
                self._zero_rows(last + 1, part.sector)
            last = part.sector
            angle = sector_angle(part.sector, self.n)
            points = torch.from_numpy(cloud[part.indices]).to(self.point_dtype)
            canonical = torch.cat((rotate_xy(points[:, :2], -angle), points[:, 2:]), 1)
            with torch.no_grad():
                out = self.step(canonical, torch.tensor(part.sector), ego,
                                self.trailing if self.mode != ContextMode.NONE else [],
                                self.previous if self.mode == ContextMode.BIDIRECTIONAL else [])
            boxes, velocities, scores, classes, point_labels, _, *conv_inputs = out
            if self.mode != ContextMode.NONE:
                for layer, x in enumerate(conv_inputs):
                    h = x.shape[2]
                    self.trailing[layer].copy_(x[:, :, h - 1:])
                    self.current[layer][:, :, part.sector * h:(part.sector + 1) * h] = x
            keep = scores > self.step.config.postprocess.score_threshold
            candidates = Detections(boxes[keep], velocities[keep], scores[keep], classes[keep])
            self.detections.update(candidates.rotated(angle))
            labels[torch.from_numpy(part.indices)] = point_labels
        self._zero_rows(last + 1, self.n)
        if self.mode == ContextMode.BIDIRECTIONAL:
            self.previous, self.current = self.current, self.previous
        for t in self.trailing:
            t.zero_()
        self.previous_pose = world_from_lidar
        return self.detections.kept(), self.detections.kept_ids(), labels


def runtime_sweep(runtime, cloud, sectors, world_from_lidar):
    for part in slice_points(cloud, runtime.num_sectors):
        if part.sector in sectors:
            runtime.process_sector(cloud[part.indices], part.sector, world_from_lidar,
                                   indices=part.indices)
    return runtime.end_sweep()


CASES = {"n1-none": (small_config(1, ContextMode.NONE), "union"),
         "n4-trailing": (small_config(4, ContextMode.TRAILING), "union"),
         "n4-bidirectional": (small_config(4, ContextMode.BIDIRECTIONAL), "union"),
         "n8-bidirectional-fixed": (small_config(8, ContextMode.BIDIRECTIONAL), "fixed"),
         "n4-bidirectional-sector-nms": (small_config(4, ContextMode.BIDIRECTIONAL), "sector"),
         "n4-cartesian": (small_cartesian_config(4), "union")}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("inference_form", [False, True])
def test_tensor_state_stream_equals_the_runtime(rng, one_thread, case, inference_form):
    config, nms_mode = CASES[case]
    num_sectors = config.num_sectors
    config = replace(config, postprocess=replace(config.postprocess, nms_mode=nms_mode))
    model = random_eval_model(config)
    network = inference_model(model, torch.float64) if inference_form else model
    runtime = StreamingRuntime(network)
    stream = TensorStateStream(SectorStep(network).eval())
    everything = set(range(num_sectors))
    # three sweeps of a moving sensor, the second with a missing sector and an empty one
    sweeps = [(lidar_points(rng, 3000), everything, pose(0.0, 0.0, 0.0)),
              (lidar_points(rng, 2500), everything - {1}, pose(1.2, -0.4, 0.05)),
              (lidar_points(rng, 3000), everything, pose(2.5, -0.6, 0.11))]
    if num_sectors > 1:
        cloud = sweeps[1][0]
        theta = np.arctan2(cloud[:, 1], cloud[:, 0])
        sweeps[1] = (cloud[theta < 2.5], sweeps[1][1], sweeps[1][2])  # the last sector empty
    for cloud, sectors, world_from_lidar in sweeps:
        want = runtime_sweep(runtime, cloud, sectors, world_from_lidar)
        kept, ids, labels = stream.stream(cloud, sectors, world_from_lidar)
        assert len(want.box_ids) > 0
        assert torch.equal(ids, want.box_ids)
        for got_t, want_t in zip(kept, want.detections):
            assert torch.equal(got_t, want_t)
        delivered = torch.zeros(len(cloud), dtype=torch.bool)
        delivered[want.point_indices] = True
        assert torch.equal(labels[want.point_indices], want.labels)
        assert (labels[~delivered] == 0).all()


def test_decode_top_k_is_decode_detections_before_the_threshold(rng):
    from polarstream.models.postprocess.decode import decode_detections, decode_top_k
    from polarstream.models.geometry import grid_at_stride
    config = small_config(4)
    model = random_eval_model(config)
    points = torch.from_numpy(lidar_points(rng, 2000)).double()
    with torch.no_grad():
        maps = model(points[points[:, 0] > 0]).detection
    head_grid = grid_at_stride(config.sector_grid, config.head_stride)
    post = PostprocessConfig(score_threshold=0.3, top_k=50)
    every = decode_top_k(maps, head_grid, post, True)
    kept = decode_detections(maps, head_grid, post, True)[0]
    assert every.boxes.shape == (50, 7)
    above = every.scores > 0.3
    for a, b in zip(kept, every):
        assert torch.equal(a, b[above])


def test_a_streaming_memory_is_refused():
    from polarstream.models.config import han_config
    with pytest.raises(ValueError, match="streaming memory"):
        SectorStep(random_eval_model(han_config(4)))


def test_sector_step_exports_with_a_symbolic_point_count(rng):
    from polarstream.export.sector_package import export_sector_step, sector_step_inputs
    config = small_config(4)
    step = SectorStep(inference_model(random_eval_model(config), torch.float32)).eval()
    program = export_sector_step(step, torch.device("cpu"))
    for count in (0, 1, 700):
        points = torch.from_numpy(lidar_points(rng, count))
        points = points[torch.atan2(points[:, 1], points[:, 0]) < -2.0]
        inputs = sector_step_inputs(step, points, sector=2)
        with torch.no_grad():
            want = step(*inputs)
            got = program.module()(*inputs)
        assert len(got) == len(want) == 6 + len(step.layer_shapes())
        for g, w in zip(got, want):
            assert torch.equal(g, w)
    assert math.isfinite(float(want[2].sum()))


@pytest.mark.parametrize("mode", [ContextMode.TRAILING, ContextMode.BIDIRECTIONAL])
def test_a_known_first_sector_gives_the_device_select_outputs(rng, mode):
    """``first_sector`` (the static mode's graphs) computes the seam only for sector 0; the
    outputs are bit for bit those of the exported form, which selects it on the device."""
    step = SectorStep(inference_model(random_eval_model(small_config(4, mode)),
                                      torch.float64)).eval()
    shapes = step.layer_shapes()
    generator = torch.Generator().manual_seed(int(rng.integers(2**31)))
    trailing = [torch.randn(1, c, 1, w, dtype=torch.float64, generator=generator)
                for c, _, w in shapes]
    previous = ([torch.randn(1, c, h, w, dtype=torch.float64, generator=generator)
                 for c, h, w in shapes] if mode == ContextMode.BIDIRECTIONAL else [])
    ego = torch.tensor([[0.7, -0.3, 0.04]], dtype=torch.float64)
    points = torch.from_numpy(lidar_points(rng, 3000))
    points = points[torch.atan2(points[:, 1], points[:, 0]).abs() < 0.7]
    for sector in (0, 1, 3):
        with torch.no_grad():
            want = step(points, torch.tensor(sector), ego, trailing, previous)
            got = step(points, torch.tensor(sector), ego, trailing, previous,
                       first_sector=sector == 0)
        assert len(got) == len(want)
        for g, w in zip(got, want):
            assert torch.equal(g, w)
    if mode == ContextMode.BIDIRECTIONAL:  # the seam matters: sector 0 ignores trailing
        with torch.no_grad():
            zeros = [torch.zeros_like(t) for t in trailing]
            a = step(points, torch.tensor(0), ego, trailing, previous, first_sector=True)
            b = step(points, torch.tensor(0), ego, zeros, previous, first_sector=True)
            c = step(points, torch.tensor(0), ego, trailing, previous, first_sector=False)
        assert all(torch.equal(x, y) for x, y in zip(a, b))
        assert not all(torch.equal(x, y) for x, y in zip(a, c))


@pytest.mark.parametrize("case", sorted(CASES))
def test_static_mode_streams_as_the_staged_runtime(rng, one_thread, case):
    config, nms_mode = CASES[case]
    config = replace(config, postprocess=replace(config.postprocess, nms_mode=nms_mode))
    network = inference_model(random_eval_model(config), torch.float64)
    staged = StreamingRuntime(network)
    static = StreamingRuntime(network, max_points=3000)
    everything = set(range(config.num_sectors))
    sweeps = [(lidar_points(rng, 3000), everything, pose(0.0, 0.0, 0.0)),
              (lidar_points(rng, 2000), everything - {1}, pose(1.2, -0.4, 0.05)),
              (lidar_points(rng, 3000), everything, pose(2.5, -0.6, 0.11))]
    for cloud, sectors, world_from_lidar in sweeps:
        want = runtime_sweep(staged, cloud, sectors, world_from_lidar)
        got = runtime_sweep(static, cloud, sectors, world_from_lidar)
        assert len(want.box_ids) > 0
        assert torch.equal(got.box_ids, want.box_ids)
        # the pillar net's matrix products see max_points rows: equal up to rounding
        for g, w in zip(got.detections, want.detections):
            torch.testing.assert_close(g, w, rtol=1e-12, atol=1e-12)
        assert torch.equal(got.labels, want.labels) and got.dropped == want.dropped == (0, 0)


def test_static_mode_refuses_a_sector_over_its_capacity_and_keeps_its_state(rng, one_thread):
    config = small_config(4, ContextMode.BIDIRECTIONAL)
    network = inference_model(random_eval_model(config), torch.float64)
    staged, static = StreamingRuntime(network), StreamingRuntime(network, max_points=400)
    cloud = lidar_points(rng, 1200)
    parts = slice_points(cloud, 4)
    for runtime in (staged, static):
        runtime.process_sector(cloud[parts[0].indices], 0, np.eye(4))
    big = lidar_points(rng, 401)
    with pytest.raises(ValueError, match="more than max_points = 400"):
        static.process_sector(big, 1, np.eye(4))
    for runtime in (staged, static):  # the refused sector counts as missing
        for part in parts[1:]:
            runtime.process_sector(cloud[part.indices], part.sector, np.eye(4))
    want, got = staged.end_sweep(), static.end_sweep()
    assert torch.equal(got.box_ids, want.box_ids) and torch.equal(got.labels, want.labels)
    with pytest.raises(ValueError, match="max_points must be a positive integer"):
        StreamingRuntime(network, max_points=0)
    for static_only in (dict(graphs=False), dict(compile_step=True)):
        with pytest.raises(ValueError, match="apply to the static mode only"):
            StreamingRuntime(network, **static_only)
    with pytest.raises(ValueError, match="CUDA graphs need a CUDA device"):
        StreamingRuntime(network, max_points=10, graphs=True)
    trained_form = random_eval_model(config)  # its pillar index reads sizes back to the host
    with pytest.raises(ValueError, match="CUDA graphs need the network's inference form"):
        StreamingRuntime(trained_form, max_points=10, graphs=True)


@pytest.mark.parametrize("nms_mode", ["union", "sector"])
def test_static_mode_rolls_back_a_sector_that_fails_after_the_network(rng, one_thread,
                                                                      monkeypatch, nms_mode):
    """With the NMS in the step (union) and without it (sector): the trailing rows the next
    sector reads are those of the last sector that succeeded."""
    config = small_config(4, ContextMode.BIDIRECTIONAL)
    config = replace(config, postprocess=replace(config.postprocess, nms_mode=nms_mode))
    network = inference_model(random_eval_model(config), torch.float64)
    staged, static = StreamingRuntime(network), StreamingRuntime(network, max_points=2000)
    clouds = [lidar_points(rng, 2400) for _ in range(2)]
    for runtime in (staged, static):
        runtime_sweep(runtime, clouds[0], {0, 1, 2, 3}, np.eye(4))
    parts = slice_points(clouds[1], 4)
    for runtime in (staged, static):
        runtime.process_sector(clouds[1][parts[0].indices], 0, np.eye(4))
    # the last call of a sector: the step, its NMS update and the NMS's flip have all run
    commit = static.static.commit
    monkeypatch.setattr(static.static, "commit",
                        lambda: (_ for _ in ()).throw(RuntimeError("injected")))
    with pytest.raises(RuntimeError, match="injected"):
        static.process_sector(clouds[1][parts[1].indices], 1, np.eye(4))
    monkeypatch.setattr(static.static, "commit", commit)
    for runtime in (staged, static):  # sector 1 arrives again: its trailing rows are sector 0's
        for part in parts[1:]:
            runtime.process_sector(clouds[1][part.indices], part.sector, np.eye(4))
    want, got = staged.end_sweep(), static.end_sweep()
    assert torch.equal(got.box_ids, want.box_ids) and torch.equal(got.labels, want.labels)
    for g, w in zip(got.detections, want.detections):
        torch.testing.assert_close(g, w, rtol=1e-12, atol=1e-12)


def test_the_compiled_static_mode_streams_as_the_staged_runtime(rng, one_thread):
    """``compile_step``: the SectorStep under torch.compile (Inductor), with the NMS in the step
    and a missing sector (both compiled variants: sector 0 and the others)."""
    config = small_config(2, ContextMode.BIDIRECTIONAL)
    network = inference_model(random_eval_model(config), torch.float64)
    staged = StreamingRuntime(network)
    compiled = StreamingRuntime(network, max_points=2000, compile_step=True)
    sweeps = [(lidar_points(rng, 2000), {0, 1}, pose(0.0, 0.0, 0.0)),
              (lidar_points(rng, 2000), {1}, pose(0.9, -0.3, 0.04)),
              (lidar_points(rng, 2000), {0, 1}, pose(1.7, -0.5, 0.09))]
    for cloud, sectors, world_from_lidar in sweeps:
        want = runtime_sweep(staged, cloud, sectors, world_from_lidar)
        got = runtime_sweep(compiled, cloud, sectors, world_from_lidar)
        assert len(want.box_ids) > 0 and torch.equal(got.box_ids, want.box_ids)
        for g, w in zip(got.detections, want.detections):
            torch.testing.assert_close(g, w, rtol=1e-9, atol=1e-9)
        assert torch.equal(got.labels, want.labels) and torch.equal(got.panoptic, want.panoptic)


@requires_cuda
def test_the_compiled_static_mode_on_cuda_replays_graphs_as_the_staged_runtime(rng):
    """The compiled step (Triton kernels) captured in the CUDA graphs: compiled during the
    warm-ups before each capture, replayed with nothing read back."""
    config = small_config(4, ContextMode.BIDIRECTIONAL)
    network = inference_model(random_eval_model(config, torch.float64).cuda(), torch.float64)
    staged = StreamingRuntime(network)
    compiled = StreamingRuntime(network, max_points=3000, compile_step=True)
    assert compiled.static.graphs
    for sweep in range(3):
        cloud = lidar_points(rng, 3000)
        world_from_lidar = pose(0.8 * sweep, 0.1 * sweep, 0.03 * sweep)
        want = runtime_sweep(staged, cloud, set(range(4)), world_from_lidar)
        parts = slice_points(cloud, 4)
        # sector 0 computes the sweep's ego motion (one copy); the first two sweeps compile
        # and capture
        compiled.process_sector(cloud[parts[0].indices], 0, world_from_lidar,
                                indices=parts[0].indices)
        torch.cuda.set_sync_debug_mode("error" if sweep == 2 else "default")
        try:
            for part in parts[1:]:
                compiled.process_sector(cloud[part.indices], part.sector, world_from_lidar,
                                        indices=part.indices)
        finally:
            torch.cuda.set_sync_debug_mode("default")
        got = compiled.end_sweep()
        assert torch.equal(got.box_ids, want.box_ids)
        assert (got.labels == want.labels).float().mean() > 0.999
        torch.testing.assert_close(got.detections.boxes, want.detections.boxes, rtol=1e-9,
                                   atol=1e-9)


def test_a_static_sector_runs_whole_sectors_with_its_nms_and_steps_without(rng, one_thread):
    from polarstream.streaming.static_sector import StaticSector
    network = inference_model(random_eval_model(small_config(4)), torch.float64)
    deferred = StreamingRuntime(network, max_points=100)
    assert deferred.static.nms is deferred.detections.nms
    points = torch.zeros(10, 5, dtype=torch.float64)
    with pytest.raises(RuntimeError, match="run_with_nms"):
        deferred.static(points)
    plain = StaticSector(network, 100, torch.device("cpu"))
    with pytest.raises(RuntimeError, match="needs a StaticSector built with an nms"):
        plain.run_with_nms(points)


@requires_cuda
def test_static_mode_on_cuda_replays_graphs_without_host_synchronisation(rng):
    config = small_config(4, ContextMode.BIDIRECTIONAL)
    # float64: the staged and the graph-mode runs do the same arithmetic up to rounding, with
    # no TF32 convolutions or matrix products that could swap two close scores
    model = random_eval_model(config, torch.float64).cuda()
    network = inference_model(model, torch.float64)
    staged = StreamingRuntime(network)
    static = StreamingRuntime(network, max_points=3000)
    assert static.static.graphs
    for sweep in range(3):  # both parities captured and replayed
        cloud = lidar_points(rng, 3000)
        world_from_lidar = pose(0.8 * sweep, 0.1 * sweep, 0.03 * sweep)
        want = runtime_sweep(staged, cloud, set(range(4)), world_from_lidar)
        got = runtime_sweep(static, cloud, set(range(4)), world_from_lidar)
        assert torch.equal(got.box_ids, want.box_ids)
        assert (got.labels == want.labels).float().mean() > 0.999
        torch.testing.assert_close(got.detections.boxes, want.detections.boxes, rtol=1e-9,
                                   atol=1e-9)
    step = static.static
    # per map parity: sector 0 (NMS buffer set 0), then sectors 1-3 alternating the NMS sets
    assert set(step._graphs) == {(parity, first, side) for parity in (0, 1)
                                 for first, side in ((True, 0), (False, 1), (False, 0))}
    step.begin_sector(0, torch.zeros(1, 3, dtype=torch.float64, device="cuda"))
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        step._run(step.parity)
    finally:
        torch.cuda.set_sync_debug_mode("default")
    torch.cuda.synchronize()


@pytest.mark.parametrize("nms_mode", ["union", "fixed"])
@pytest.mark.parametrize("packed", [False, True])
def test_deferred_sector_results_equal_the_staged_ones_when_read_later(rng, one_thread,
                                                                        nms_mode, packed):
    """Also with the results packed inside the step as on a GPU (``packed``: their host copy
    then comes from the packed buffer)."""
    config = small_config(4, ContextMode.BIDIRECTIONAL)
    config = replace(config, postprocess=replace(config.postprocess, nms_mode=nms_mode))
    network = inference_model(random_eval_model(config), torch.float64)
    staged, static = StreamingRuntime(network), StreamingRuntime(network, max_points=3000)
    assert static.deferred and not staged.deferred and not static.static.pack_results
    static.static.pack_results = packed
    for sweep in range(2):
        cloud = lidar_points(rng, 3000)
        parts = slice_points(cloud, 4)
        world_from_lidar = pose(0.5 * sweep, 0.0, 0.02 * sweep)
        want = [staged.process_sector(cloud[p.indices], p.sector, world_from_lidar)
                for p in parts]
        got = [static.process_sector(cloud[p.indices], p.sector, world_from_lidar)
               for p in parts]
        assert [g.sector for g in got] == [p.sector for p in parts]
        assert all((g._packed is not None) == packed for g in got)  # not read yet
        for g, w in zip(got, want):  # read after every sector of the sweep ran
            assert torch.equal(g.added_ids, w.added_ids)
            assert torch.equal(g.removed_ids, w.removed_ids)
            assert torch.equal(g.labels, w.labels)
            for a, b in zip(g.added, w.added):
                torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
            assert g.timing.runtime > 0
        assert sum(len(w.added_ids) for w in want) > 0
        want_sweep, got_sweep = staged.end_sweep(), static.end_sweep()
        assert torch.equal(got_sweep.box_ids, want_sweep.box_ids)
        assert torch.equal(got_sweep.labels, want_sweep.labels)
        assert torch.equal(got_sweep.panoptic, want_sweep.panoptic)


@requires_cuda
def test_deferred_sectors_on_cuda_never_wait_on_the_host(rng):
    config = small_config(4, ContextMode.BIDIRECTIONAL)
    network = inference_model(random_eval_model(config, torch.float32).cuda(), torch.bfloat16)
    static = StreamingRuntime(network, max_points=3000)
    clouds = [lidar_points(rng, 3000) for _ in range(3)]
    results = []
    for sweep, cloud in enumerate(clouds):
        parts = slice_points(cloud, 4)
        world_from_lidar = pose(0.5 * sweep, 0.0, 0.02 * sweep)
        # the first sector of a sweep computes the ego motion (one copy per sweep); the first two
        # sweeps capture the graphs
        static.process_sector(cloud[parts[0].indices], 0, world_from_lidar)
        torch.cuda.set_sync_debug_mode("error" if sweep == 2 else "default")
        try:
            results += [static.process_sector(cloud[p.indices], p.sector, world_from_lidar)
                        for p in parts[1:]]
        finally:
            torch.cuda.set_sync_debug_mode("default")
        sweep_result = static.end_sweep()
    assert all(r.labels.shape[0] > 0 for r in results) and len(sweep_result.timings) == 4
