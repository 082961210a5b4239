"""The plain-PyTorch network of the model benchmark computes what the streaming runtime computes.

Same weights, same stream: per sector the canvas, head maps, segmentation logits, point labels
and the boxes kept by the stateful NMS must agree within fp32 tolerance, so that
``benchmarks/bench_model.py`` compares like with like.
"""

import os
import sys
from dataclasses import replace

import numpy as np
import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

from model_fixtures import StageRecorder, lidar_points, pose, random_eval_model  # noqa: E402
from plain_pytorch import PlainPolarStream  # noqa: E402
from plain_pytorch.nms import greedy_nms  # noqa: E402
from plain_pytorch.padding import plain_warped_row  # noqa: E402
from polarstream import ops  # noqa: E402
from polarstream.data.sectors import slice_points  # noqa: E402
from polarstream.models import ContextMode  # noqa: E402
from polarstream.models.config import NMSMode, small_config  # noqa: E402
from polarstream.streaming import StreamingRuntime  # noqa: E402

TOL = dict(rtol=1e-4, atol=1e-4)


def assert_detections_close(actual, expected):
    """Same boxes, labels and scores; boxes whose scores tie within fp32 rounding may come in
    either order, so each box is matched to its counterpart (same label, close values)."""
    assert actual.labels.shape == expected.labels.shape
    rows = [torch.cat([d.boxes, d.velocities, d.scores[:, None]], dim=1) for d in (actual, expected)]
    close = (rows[0][:, None] - rows[1][None]).abs() <= TOL["atol"] + TOL["rtol"] * rows[1][None].abs()
    match = close.all(dim=2) & (actual.labels[:, None] == expected.labels[None])
    assert (match.sum(dim=1) == 1).all() and (match.sum(dim=0) == 1).all(), "unmatched boxes"
    partner = match.int().argmax(dim=1)
    moved = partner != torch.arange(len(partner))
    assert ((expected.scores[moved] - actual.scores[moved]).abs() <= 2 * TOL["atol"]).all(), \
        "boxes out of order beyond a score tie"


def assert_streams_agree(config, rng):
    """Streams two sweeps (the second moved) through the runtime and the plain network."""
    num_sectors = config.num_sectors
    model = random_eval_model(config, torch.float32)
    runtime, plain = StreamingRuntime(model), PlainPolarStream(model)
    recorder = StageRecorder(model)
    boxes_seen = 0
    for sweep_pose in (pose(0.0, 0.0, 0.0), pose(*rng.uniform(-1.5, 1.5, 2), rng.uniform(-0.1, 0.1))):
        cloud = lidar_points(rng, 3000)
        for part in slice_points(cloud, num_sectors):
            points = cloud[part.indices]
            result = runtime.process_sector(points, part.sector, sweep_pose)
            out = plain.process_sector(points, part.sector, sweep_pose)
            ours = recorder.outputs
            torch.testing.assert_close(out.canvas, ours["pillar_net"].canvas, **TOL)
            torch.testing.assert_close(out.features, ours["backbone"], **TOL)
            for name, a, e in zip(out.detection._fields, out.detection, ours["detection_head"]):
                torch.testing.assert_close(a, e, **TOL, msg=lambda m: f"{name}: {m}")
            torch.testing.assert_close(out.segmentation, ours["segmentation_head"], **TOL)
            assert out.labels.tolist() == result.labels.tolist()
            assert_detections_close(out.added, result.added)
            assert_detections_close(plain.kept(), runtime.detections.kept())
            boxes_seen += out.added.boxes.shape[0]
        sweep = runtime.end_sweep()
        assert_detections_close(plain.end_sweep(), sweep.detections)
    assert boxes_seen > 0


@pytest.mark.parametrize("num_sectors", [1, 4])
@pytest.mark.parametrize("context", list(ContextMode))
def test_plain_network_matches_runtime(num_sectors, context, rng, one_thread):
    assert_streams_agree(small_config(num_sectors, context), rng)


@pytest.mark.parametrize("mode", [NMSMode.FIXED, NMSMode.SECTOR])
def test_plain_network_matches_runtime_in_other_nms_modes(mode, rng, one_thread):
    config = small_config(4, ContextMode.BIDIRECTIONAL)
    config = replace(config, postprocess=replace(config.postprocess, nms_mode=mode))
    assert_streams_agree(config, rng)


def test_plain_nms_matches_native(rng):
    n = 400
    boxes = torch.tensor(np.column_stack([
        rng.uniform(-10, 10, (n, 2)), rng.uniform(-1, 1, n), rng.uniform(0.5, 6.0, (n, 3)),
        rng.uniform(-np.pi, np.pi, n)]), dtype=torch.float32)
    scores = torch.rand(n)
    labels = torch.from_numpy(rng.integers(0, 3, n))
    order = torch.sort(scores, descending=True, stable=True)[1]
    for threshold in (0.1, 0.5):
        expected = ops.nms_bev(boxes, scores, threshold, labels)
        assert greedy_nms(boxes, order, labels, threshold).tolist() == expected.tolist()
    expected = ops.nms_bev(boxes, scores, 0.1)
    assert greedy_nms(boxes, order, None, 0.1).tolist() == expected.tolist()


def test_plain_warped_row_matches_native(rng):
    grid = small_config().grid.downsampled(2)
    prev = torch.randn(2, 3, *grid.shape)
    ego = torch.tensor(np.column_stack([rng.uniform(-3, 3, (2, 2)), rng.uniform(-0.5, 0.5, 2)]),
                       dtype=torch.float32)
    for row in (0, 5, grid.shape[0] - 1, grid.shape[0], -1):
        expected = ops.warped_rows(prev, [row], ego, grid)
        torch.testing.assert_close(plain_warped_row(prev, row, ego, grid), expected, **TOL)


class _OpNames(TorchDispatchMode):
    """The namespaces of the operators dispatched while it is active."""

    def __init__(self):
        super().__init__()
        self.namespaces = set()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.namespaces.add(func.namespace)
        return func(*args, **(kwargs or {}))


def test_plain_network_runs_no_native_op(rng, one_thread):
    """The baseline is plain PyTorch: no polarstream operator in a whole stream of sectors."""
    config = small_config(4, ContextMode.BIDIRECTIONAL)
    plain = PlainPolarStream(random_eval_model(config, torch.float32))
    cloud = lidar_points(rng, 2000)
    with _OpNames() as dispatched, torch.no_grad():
        for part in slice_points(cloud, 4):
            plain.process_sector(cloud[part.indices], part.sector, pose(0.0, 0.0, 0.0))
        plain.end_sweep()
    assert "aten" in dispatched.namespaces and "polarstream" not in dispatched.namespaces
