"""Helpers shared by the model and streaming tests: lidar-like sector points, poses, random
eval-mode models, stage recorders and a few training steps."""

import math
import os

import numpy as np
import pytest
import torch

from polarstream.data.sectors import slice_points
from polarstream.models import PolarStreamModel
from polarstream.train.sweep_loss import SweepLoss

STAGES = ("pillar_net", "backbone", "detection_head", "segmentation_head")


def lidar_points(rng, num_points, max_range=48.0):
    """[N, 5] float32 x, y, z, intensity, time_lag of a ring-like cloud around the sensor."""
    r = rng.uniform(1.0, max_range, num_points)
    theta = rng.uniform(-np.pi, np.pi, num_points)
    z = rng.normal(-1.5, 0.5, num_points)
    return np.column_stack([r * np.cos(theta), r * np.sin(theta), z,
                            rng.uniform(0, 255, num_points),
                            rng.choice([0.0, 0.05, 0.1], num_points)]).astype(np.float32)


@pytest.fixture(autouse=False)
def one_thread():
    """Runs a test on one intra-op thread: the tiny test networks are launch-bound, and extra
    threads only contend."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def canonical_sectors(points, num_sectors):
    """Per sector of ``points``, its [N, 5] float32 x, y, z, intensity, time_lag in the
    sector's canonical frame (the model's input)."""
    return [torch.from_numpy(part.features[:, [3, 4, 2, 5, 6]].copy())
            for part in slice_points(points, num_sectors)]


def canonical_sector(points, num_sectors, sector):
    """Sector ``sector`` of :func:`canonical_sectors`."""
    return canonical_sectors(points, num_sectors)[sector]


def pose(dx, dy, yaw):
    """[4, 4] ego pose: a rotation by ``yaw`` about z and a translation by (dx, dy)."""
    out = np.eye(4)
    out[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    out[:2, 3] = dx, dy
    return out


def random_eval_model(config, dtype=torch.float64):
    """A model in eval mode with random weights, random running statistics and random affine
    parameters of every norm; box sizes of about 2 m (log sizes near 0.7) keep the decoded boxes'
    overlaps as local as a trained model's."""
    model = PolarStreamModel(config).to(dtype)
    with torch.no_grad():
        for module in model.modules():
            if getattr(module, "running_mean", None) is not None:
                module.running_mean.normal_(0.0, 0.3)
                module.running_var.uniform_(0.5, 2.0)
            if getattr(module, "weight", None) is not None and "Norm" in type(module).__name__:
                module.weight.uniform_(0.5, 1.5)
                module.bias.normal_(0.0, 0.2)
        size = model.detection_head.size[-1]
        size.weight.mul_(0.1)
        size.bias.fill_(0.7)
    return model.eval()


class StageRecorder:
    """The outputs of a model's four stages for the latest call (forward hooks): ``outputs``
    maps each stage's name to its output."""

    def __init__(self, model):
        self.outputs = {}
        for name in STAGES:
            getattr(model, name).register_forward_hook(self._hook(name))

    def _hook(self, name):
        def hook(module, inputs, output):
            self.outputs[name] = output
        return hook

    def named(self):
        """Name -> tensor: canvas, features, segmentation and every detection map."""
        named = {"canvas": self.outputs["pillar_net"].canvas,
                 "features": self.outputs["backbone"],
                 "segmentation": self.outputs["segmentation_head"]}
        maps = self.outputs["detection_head"]
        named.update(zip(maps._fields, maps))
        return named


def assert_sector_output_shapes(out, config):
    """The shapes of one sample's outputs on ``config.sector_grid`` (small-config channels:
    canvas 16, features 24, 10 classes, 16 segmentation classes; head maps at stride 4)."""
    rows, cols = config.sector_grid.shape
    assert out.pillars.canvas.shape == (1, 16, rows, cols)
    assert out.features.shape == (1, 24, rows // 4, cols // 4)
    assert out.detection.heatmap.shape == (1, 10, rows // 4, cols // 4)
    for name, channels in (("offset", 2), ("height", 1), ("size", 3), ("rotation", 2),
                           ("velocity", 2)):
        assert getattr(out.detection, name).shape == (1, channels, rows // 4, cols // 4)
    assert out.detection.regression().shape == (1, 10, rows // 4, cols // 4)
    assert out.segmentation.shape == (1, 16, rows, cols)


# A trained small network (tests/fixtures/README.md): real detections at a CPU's cost.
TRAINED_SMALL_WEIGHTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "fixtures",
                                     "small_n4_trained.pt")


def train_steps(model, batch, steps, lr=0.01):
    """``steps`` AdamW steps of ``model`` (train mode) on the sweep loss of one ``batch``; the
    losses of every step as a list of name -> float."""
    loss = SweepLoss(model.train())
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr)
    history = []
    for _ in range(steps):
        optimizer.zero_grad()
        losses = loss(batch)
        losses["total"].backward()
        optimizer.step()
        history.append({k: float(v.detach()) for k, v in losses.items()})
    return history
