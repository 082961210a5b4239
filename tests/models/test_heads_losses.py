"""Detection targets decode back to their boxes; gradients reach every parameter; undistortion cache."""

import math

import numpy as np
import pytest
import torch

from polarstream.models import PolarStreamModel, small_config
from polarstream.models.geometry import grid_at_stride
from polarstream.models.heads.detection_maps import DetectionMaps
from polarstream.models.heads.segmentation import point_cells, point_logits
from polarstream.models.heads.targets import detection_targets
from polarstream.models.losses import total_loss
from polarstream.models.postprocess import decode_detections
from model_fixtures import lidar_points

pytestmark = pytest.mark.usefixtures("one_thread")


def random_boxes(rng, count, grid):
    """Boxes [count, 7] with centres inside the canonical sector ``grid``."""
    theta = rng.uniform(grid.azimuth_bounds[0] + 0.02, grid.azimuth_bounds[1] - 0.02, count)
    r = rng.uniform(5.0, 45.0, count)
    sizes = rng.uniform([1.0, 0.5, 1.0], [6.0, 2.5, 3.0], (count, 3))
    yaw = rng.uniform(-math.pi, math.pi, count)
    boxes = torch.tensor([[r[i] * math.cos(theta[i]), r[i] * math.sin(theta[i]),
                           rng.uniform(-2, 1), *sizes[i], yaw[i]] for i in range(count)])
    return boxes.float()


def maps_from_targets(targets, shape):
    """Head maps whose heat map peaks at the targets' cells and carry their regression."""
    batch, classes, rows, cols = shape
    heatmap = torch.full(shape, -20.0)
    regression = torch.zeros(batch, 10, rows * cols)
    for b in range(batch):
        for j in torch.nonzero(targets.mask[b]).flatten():
            cell = targets.cells[b, j]
            label = targets.heatmap[b].reshape(classes, -1)[:, cell].argmax()
            heatmap[b].view(classes, -1)[label, cell] = 5.0
            regression[b, :, cell] = targets.regression[b, j]
    r = regression.view(batch, 10, rows, cols)
    return DetectionMaps(heatmap, r[:, 0:2], r[:, 2:3], r[:, 3:6], r[:, 8:10], r[:, 6:8])


def test_targets_decode_back_to_the_boxes(rng):
    config = small_config(4)
    head_grid = grid_at_stride(config.sector_grid, config.head_stride)
    velocities = torch.from_numpy(rng.normal(0, 3, (3, 2))).float()
    labels = torch.tensor([0, 4, 8])
    while True:  # one object per head cell: a shared cell keeps only one regression target
        boxes = random_boxes(rng, 3, config.sector_grid)
        targets = detection_targets(boxes[None], velocities[None], labels[None],
                                    torch.ones(1, 3, dtype=torch.bool), head_grid, 10, True,
                                    config.loss)
        if len(set(targets.cells[0].tolist())) == 3:
            break
    rows, cols = head_grid.shape
    maps = maps_from_targets(targets, (1, 10, rows, cols))
    decoded = decode_detections(maps, head_grid, config.postprocess, True)[0]
    order = torch.argsort(decoded.labels)
    kept = targets.mask[0]
    assert int(kept.sum()) == len(decoded.labels)
    torch.testing.assert_close(decoded.labels[order], labels[kept])
    expected = boxes[kept]
    got = decoded.boxes[order]
    torch.testing.assert_close(got[:, :6], expected[:, :6], rtol=1e-4, atol=1e-4)
    yaw_error = torch.remainder(got[:, 6] - expected[:, 6] + math.pi, 2 * math.pi) - math.pi
    assert yaw_error.abs().max() < 1e-4
    torch.testing.assert_close(decoded.velocities[order], velocities[kept], rtol=1e-4, atol=1e-4)


def test_gradient_reaches_every_parameter(rng):
    config = small_config(4)
    model = PolarStreamModel(config).train()
    points = torch.from_numpy(lidar_points(rng, 3000))
    points = points[(torch.atan2(points[:, 1], points[:, 0]) < config.sector_grid.azimuth_bounds[1])]
    batch = torch.randint(0, 2, (points.shape[0],))
    out = model(points, batch_size=2, batch=batch)
    head_grid = grid_at_stride(config.sector_grid, config.head_stride)
    boxes = torch.stack([random_boxes(rng, 4, config.sector_grid) for _ in range(2)])
    targets = detection_targets(boxes, torch.randn(2, 4, 2), torch.randint(0, 10, (2, 4)),
                                torch.ones(2, 4, dtype=torch.bool), head_grid, 10, True,
                                config.loss)
    cells = point_cells(points, out.pillars.index, config.sector_grid)
    # the cells of a subset (the training loss's labelled points) are those rows of the whole
    subset = torch.from_numpy(np.flatnonzero(rng.random(points.shape[0]) < 0.3))
    assert torch.equal(point_cells(points, out.pillars.index, config.sector_grid, subset),
                       cells[subset])
    logits = point_logits(out.segmentation, cells, batch)
    labels = torch.randint(0, 17, (points.shape[0],))
    losses = total_loss(out.detection, targets, logits, labels, config.loss)
    assert all(torch.isfinite(v) for v in losses.values())
    losses["total"].backward()
    missing = [name for name, p in model.named_parameters() if p.grad is None]
    assert not missing, f"no gradient for {missing}"
    # A bias before an L1 loss gets a sum of +-1 terms, which can cancel exactly; weights cannot.
    zero = [name for name, p in model.named_parameters()
            if not name.endswith(".bias") and not torch.any(p.grad != 0)]
    assert not zero, f"zero gradient for {zero}"


def test_undistortion_is_cached_in_eval_and_follows_weight_changes(rng):
    model = PolarStreamModel(small_config(2)).eval()
    undistortion = model.detection_head.undistortion
    gain, shift = undistortion.gain_and_shift()
    again, _ = undistortion.gain_and_shift()
    assert again is gain
    with torch.no_grad():
        undistortion.shift[-1].bias.add_(1.0)
    _, new_shift = undistortion.gain_and_shift()
    torch.testing.assert_close(new_shift, shift + 1.0)
    model.train()
    trained_gain, _ = undistortion.gain_and_shift()
    assert trained_gain.requires_grad
