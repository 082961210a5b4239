"""The training losses against values computed by hand, and the loss-side helpers of training."""

import math

import numpy as np
import pytest
import torch

from polarstream.models.config import LossConfig
from polarstream.models.heads.detection_maps import DetectionMaps
from polarstream.models.heads.targets import DetectionTargets
from polarstream.models.losses import (focal_loss, lovasz_softmax, regression_loss,
                                       segmentation_loss, total_loss)
from polarstream.train.batches import stack_sector_targets
from polarstream.train.class_weights import inverse_sqrt_frequency_weights

CODE_WEIGHTS = torch.tensor(LossConfig().code_weights)


def test_focal_loss_matches_the_hand_computed_value():
    # p = 0.5 at the peak (target 1), 0.75 where the target is 0.5, 0.25 where it is 0.
    logits = torch.tensor([0.0, math.log(3.0), -math.log(3.0)]).view(1, 1, 1, 3)
    target = torch.tensor([1.0, 0.5, 0.0]).view(1, 1, 1, 3)
    positive = math.log(0.5) * 0.5 ** 2
    negatives = math.log(0.25) * 0.75 ** 2 * 0.5 ** 4 + math.log(0.75) * 0.25 ** 2 * 1.0
    expected = -(positive + negatives) / 1  # one positive cell
    assert focal_loss(logits, target).item() == pytest.approx(expected, rel=1e-5)
    # Twice the map with two peaks: same value (normalised by the number of positives).
    doubled = focal_loss(logits.repeat(2, 1, 1, 1), target.repeat(2, 1, 1, 1))
    assert doubled.item() == pytest.approx(expected, rel=1e-5)


def _maps(regression: torch.Tensor) -> DetectionMaps:
    """Maps whose 10 regression channels are ``regression [B, 10, h, w]``."""
    r = regression
    heatmap = torch.zeros(r.shape[0], 10, *r.shape[2:])
    return DetectionMaps(heatmap, r[:, 0:2], r[:, 2:3], r[:, 3:6], r[:, 8:10], r[:, 6:8])


def test_regression_loss_is_code_weighted_l1_per_valid_box(rng):
    regression = torch.from_numpy(rng.normal(size=(1, 10, 2, 3))).float()
    target_values = torch.from_numpy(rng.normal(size=(1, 3, 10))).float()
    cells = torch.tensor([[4, 1, 2]])  # flat cells (row * 3 + col)
    mask = torch.tensor([[True, True, False]])
    targets = DetectionTargets(torch.zeros(1, 10, 2, 3), target_values, cells, mask)
    flat = regression.view(10, 6)
    expected = sum(float((CODE_WEIGHTS * (flat[:, c] - target_values[0, j]).abs()).sum())
                   for j, c in ((0, 4), (1, 1))) / 2
    got = regression_loss(_maps(regression), targets, CODE_WEIGHTS)
    assert got.item() == pytest.approx(expected, rel=1e-5)
    # The channel order of the targets is (dx, dy, z, log w, log l, log h, vx, vy, sin, cos).
    only_velocity = torch.zeros(1, 10, 2, 3)
    only_velocity[0, 6, 0, 1] = 1.0  # vx channel at cell 1
    single = DetectionTargets(targets.heatmap, torch.zeros(1, 1, 10), cells[:, 1:2], mask[:, :1])
    assert regression_loss(_maps(only_velocity), single, CODE_WEIGHTS).item() == pytest.approx(0.5)


def _segmentation_case():
    """Three labelled points of two classes (p(class 1) = 0.5, 0.8, 0.3) plus ignored points."""
    logits = torch.zeros(5, 16)
    logits[:, 2:] = -1e4  # classes 3..16 have no probability mass
    logits[1, 0] = math.log(4.0)
    logits[2, 1] = math.log(7.0 / 3.0)
    labels = torch.tensor([1, 1, 2, 0, -1])
    return logits, labels


def test_lovasz_softmax_matches_the_hand_computed_value():
    logits, labels = _segmentation_case()
    probabilities = torch.softmax(logits[:3], 1)
    # Class 0: errors 0.5 (fg), 0.3 (bg), 0.2 (fg) -> Jaccard steps 0.5, 1/6, 1/3.
    class0 = 0.5 * 0.5 + 0.3 * (2 / 3 - 0.5) + 0.2 * (1 - 2 / 3)
    # Class 1: errors 0.5 (bg), 0.3 (fg), 0.2 (bg) -> Jaccard steps 0.5, 0.5, 0.
    class1 = 0.5 * 0.5 + 0.3 * 0.5
    got = lovasz_softmax(probabilities, labels[:3] - 1)
    assert got.item() == pytest.approx((class0 + class1) / 2, rel=1e-5)


def test_segmentation_loss_is_weighted_cross_entropy_plus_lovasz_and_ignores_label_0():
    logits, labels = _segmentation_case()
    weights = torch.ones(16)
    weights[0] = 2.0
    cross_entropy = (2 * -math.log(0.5) + 2 * -math.log(0.8) + 1 * -math.log(0.7)) / 5
    lovasz = (0.25 + 0.05 + 0.2 / 3 + 0.4) / 2
    got = segmentation_loss(logits, labels, weights)
    assert got.item() == pytest.approx(cross_entropy + lovasz, rel=1e-5)


def test_total_loss_uses_the_paper_weights(rng):
    logits, labels = _segmentation_case()
    regression = torch.from_numpy(rng.normal(size=(1, 10, 2, 3))).float()
    heat_target = torch.zeros(1, 10, 2, 3)
    heat_target[0, 3, 1, 1] = 1.0
    maps = _maps(regression)._replace(heatmap=torch.from_numpy(rng.normal(size=(1, 10, 2, 3))).float())
    targets = DetectionTargets(heat_target, torch.ones(1, 1, 10), torch.tensor([[4]]),
                               torch.tensor([[True]]))
    losses = total_loss(maps, targets, logits, labels, LossConfig())
    expected = (1.0 * focal_loss(maps.heatmap, heat_target)
                + 0.5 * regression_loss(maps, targets, CODE_WEIGHTS)
                + 2.0 * segmentation_loss(logits, labels))
    assert losses['total'].item() == pytest.approx(expected.item(), rel=1e-6)


def test_class_weights_are_inverse_sqrt_frequency_with_mean_one():
    counts = np.zeros(16, np.int64)
    counts[0], counts[1] = 100, 25
    weights = inverse_sqrt_frequency_weights(counts)
    torch.testing.assert_close(weights[:2], torch.tensor([2 / 3, 4 / 3]))
    assert torch.all(weights[2:] == weights[1])  # absent classes take the largest weight
    assert torch.equal(inverse_sqrt_frequency_weights(np.zeros(16)), torch.ones(16))
    with pytest.raises(ValueError, match='16 non-negative'):
        inverse_sqrt_frequency_weights(np.ones(15))


def test_sector_targets_stack_sector_major_and_pad_the_boxes(rng):
    def targets(k, value):
        return DetectionTargets(torch.full((2, 10, 3, 4), value), torch.full((2, k, 10), value),
                                torch.full((2, k), int(value)), torch.ones(2, k, dtype=torch.bool))

    stacked = stack_sector_targets([targets(1, 1.0), targets(3, 2.0)])
    assert stacked.heatmap.shape == (4, 10, 3, 4) and stacked.regression.shape == (4, 3, 10)
    assert torch.equal(stacked.heatmap[:2], torch.ones(2, 10, 3, 4))
    assert torch.equal(stacked.mask, torch.tensor([[True, False, False]] * 2 + [[True] * 3] * 2))
    assert torch.all(stacked.regression[:2, 1:] == 0)


def test_the_regression_parts_split_the_regression_loss_by_channel_group(rng):
    regression = torch.from_numpy(rng.normal(size=(2, 10, 2, 3))).float()
    targets = DetectionTargets(torch.zeros(2, 10, 2, 3),
                               torch.from_numpy(rng.normal(size=(2, 2, 10))).float(),
                               torch.from_numpy(rng.integers(0, 6, size=(2, 2))),
                               torch.tensor([[True, True], [True, False]]))
    logits, labels = _segmentation_case()
    losses = total_loss(_maps(regression), targets, logits, labels, LossConfig())
    flat = regression.view(2, 10, 6)
    errors = torch.stack([CODE_WEIGHTS * (flat[b, :, targets.cells[b, j]]
                                          - targets.regression[b, j]).abs()
                          for b, j in ((0, 0), (0, 1), (1, 0))]).sum(0) / 3
    groups = {'offset': [0, 1], 'height': [2], 'size': [3, 4, 5], 'velocity': [6, 7],
              'rotation': [8, 9]}
    for name, channels in groups.items():
        assert losses[f'regression_{name}'].item() == pytest.approx(
            float(errors[channels].sum()), rel=1e-5), name
    assert sum(losses[f'regression_{name}'] for name in groups).item() == pytest.approx(
        losses['regression'].item(), rel=1e-6)


def _lovasz_per_class(probabilities, labels):
    """The textbook Lovasz-softmax (Berman et al.): one sort per class present, then the mean."""
    losses = []
    for c in range(probabilities.shape[1]):
        foreground = (labels == c).to(probabilities.dtype)
        if foreground.sum() == 0:
            continue
        errors, order = (foreground - probabilities[:, c]).abs().sort(descending=True)
        fg = foreground[order]
        jaccard = 1 - (fg.sum() - fg.cumsum(0)) / (fg.sum() + (1 - fg).cumsum(0))
        losses.append((errors * torch.cat((jaccard[:1], jaccard[1:] - jaccard[:-1]))).sum())
    return torch.stack(losses).mean() if losses else probabilities.sum() * 0


def _segmentation_reference(logits, labels, weights):
    keep = labels > 0
    kept, target = logits[keep].double(), labels[keep] - 1
    if target.numel() == 0:
        return logits.sum() * 0
    return (torch.nn.functional.cross_entropy(kept, target, weight=weights.double())
            + _lovasz_per_class(torch.softmax(kept, 1), target))


@pytest.mark.parametrize("num_points", [0, 1, 7, 300])
@pytest.mark.parametrize("ties", [False, True])
def test_segmentation_loss_matches_the_per_class_reference(rng, num_points, ties):
    # Few classes present and ignored points (0 and -1); with ``ties``, repeated rows: the loss
    # is the same whatever order tied errors sort in, its (sub)gradient is not, so only the
    # value is compared then.
    logits = torch.from_numpy(rng.normal(0, 3, (num_points, 16)))
    if ties and num_points > 2:
        logits[num_points // 2:] = logits[0]
    labels = torch.from_numpy(rng.choice([-1, 0, 1, 4, 5, 16], num_points))
    weights = torch.from_numpy(rng.uniform(0.5, 2.0, 16))
    got_input = logits.clone().requires_grad_()
    want_input = logits.clone().requires_grad_()
    got = segmentation_loss(got_input, labels, weights)
    want = _segmentation_reference(want_input, labels, weights)
    torch.testing.assert_close(got.double(), want.double(), rtol=1e-5, atol=1e-6)
    if not ties:
        got.backward()
        want.backward()
        torch.testing.assert_close(got_input.grad, want_input.grad, rtol=1e-4, atol=1e-6)


def test_lovasz_softmax_leaves_out_the_invalid_points(rng):
    probabilities = torch.softmax(torch.from_numpy(rng.normal(size=(50, 6))), 1)
    labels = torch.from_numpy(rng.integers(0, 6, 50))
    valid = torch.from_numpy(rng.random(50) < 0.6)
    torch.testing.assert_close(lovasz_softmax(probabilities, labels, valid),
                               _lovasz_per_class(probabilities[valid], labels[valid]))
    assert lovasz_softmax(probabilities, labels, torch.zeros(50, dtype=torch.bool)).item() == 0
