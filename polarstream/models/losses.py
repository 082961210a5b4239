"""Losses (DESIGN.md §2.8, §2.10): focal + weighted L1 for detection, CE + Lovasz for segmentation."""

from typing import Dict, Optional, Tuple

import torch
import torch.nn.functional as F

from polarstream.models.config import LossConfig
from polarstream.models.heads.detection_maps import DetectionMaps
from polarstream.models.heads.targets import DetectionTargets


def focal_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """CenterNet focal loss of heat-map ``logits`` against gaussian ``target`` (same shape)."""
    p = torch.sigmoid(logits.float()).clamp(1e-4, 1 - 1e-4)
    positive = target.eq(1).float()
    pos = (torch.log(p) * (1 - p) ** 2 * positive).sum()
    neg = (torch.log(1 - p) * p ** 2 * (1 - target) ** 4 * (1 - positive)).sum()
    return -(pos + neg) / positive.sum().clamp(min=1)


# The channels of each part of the box regression (the order of DetectionTargets.regression).
REGRESSION_PARTS: Tuple[Tuple[str, slice], ...] = (
    ("offset", slice(0, 2)), ("height", slice(2, 3)), ("size", slice(3, 6)),
    ("velocity", slice(6, 8)), ("rotation", slice(8, 10)))


def regression_channel_losses(maps: DetectionMaps, targets: DetectionTargets,
                              code_weights: torch.Tensor) -> torch.Tensor:
    """``[10]``: the weighted L1 of each regression channel at the box-centre cells, per box
    (their sum is :func:`regression_loss`)."""
    regression = maps.regression()
    batch, channels = regression.shape[:2]
    flat = regression.reshape(batch, channels, -1)
    predicted = flat.gather(2, targets.cells.unsqueeze(1).expand(-1, channels, -1)).transpose(1, 2)
    mask = targets.mask.unsqueeze(2).to(predicted.dtype)
    error = (predicted - targets.regression).abs() * mask * code_weights.to(predicted)
    return error.sum((0, 1)) / mask.sum().clamp(min=1)


def regression_loss(maps: DetectionMaps, targets: DetectionTargets,
                    code_weights: torch.Tensor) -> torch.Tensor:
    """Weighted L1 of the 10 regression channels at the box-centre cells, per box."""
    return regression_channel_losses(maps, targets, code_weights).sum()


def lovasz_softmax(probabilities: torch.Tensor, labels: torch.Tensor,
                   valid: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Lovasz-softmax of ``probabilities [N, K]`` for ``labels [N]`` in 0..K-1, averaged over the
    classes present; ``valid [N]`` bool (None: all) leaves the other points out.

    All classes in one segmented sort and no read-back: a point left out gets error 0 and no
    foreground, so it sorts last and adds nothing; a class without foreground gets weight 0.
    Tied errors may sort in any order: a tie's share of the sum telescopes to the same value.
    """
    # a comparison, not F.one_hot, which reads the labels' range back to check it
    classes = torch.arange(probabilities.shape[1], device=labels.device)
    foreground = (labels.unsqueeze(1) == classes).to(probabilities.dtype)
    errors = (foreground - probabilities).abs()
    if valid is not None:
        keep = valid.unsqueeze(1).to(probabilities.dtype)
        foreground, errors = foreground * keep, errors * keep
    errors, order = errors.t().sort(dim=1, descending=True)  # [K, N], per class
    sorted_fg = foreground.t().gather(1, order)
    total_fg = sorted_fg.sum(1, keepdim=True)
    intersection = total_fg - sorted_fg.cumsum(1)
    union = total_fg + (1 - sorted_fg).cumsum(1)
    jaccard = 1 - intersection / union  # union >= 1 from the first point on
    jaccard = torch.cat((jaccard[:, :1], jaccard[:, 1:] - jaccard[:, :-1]), 1)
    per_class = (errors * jaccard).sum(1)
    present = (total_fg.squeeze(1) > 0).to(per_class.dtype)
    return (per_class * present).sum() / present.sum().clamp(min=1)


def segmentation_loss(point_logits: torch.Tensor, labels: torch.Tensor,
                      class_weights: Optional[torch.Tensor] = None) -> torch.Tensor:
    """CE + Lovasz of ``point_logits [N, 16]`` for ``labels [N]`` (1..16; 0 / -1 ignored); 0
    when no point counts. No read-back: the ignored points are masked, not removed."""
    valid = labels > 0
    logits, target = point_logits.float(), (labels - 1).clamp(min=0)
    weight = (torch.ones_like(logits[0]) if class_weights is None
              else class_weights.to(logits))[target] * valid.to(logits.dtype)
    cross_entropy = F.cross_entropy(logits, target, reduction='none')
    cross_entropy = (cross_entropy * weight).sum() / weight.sum().clamp(min=torch.finfo(
        logits.dtype).tiny)
    return cross_entropy + lovasz_softmax(torch.softmax(logits, 1), target, valid)


def total_loss(maps: DetectionMaps, targets: DetectionTargets, point_logits: torch.Tensor,
               point_labels: torch.Tensor, config: LossConfig,
               class_weights: Optional[torch.Tensor] = None,
               code_weights: Optional[torch.Tensor] = None) -> Dict[str, torch.Tensor]:
    """``{'heatmap', 'regression', 'segmentation', 'total'}`` with the configured weights, and
    ``'regression_<part>'`` for each of :data:`REGRESSION_PARTS` (unweighted by ``box_weight``;
    the parts sum to ``'regression'``). ``code_weights [10]``: ``config.code_weights`` as a
    tensor, best on the maps' device (None: made here, and on a GPU copied over each call)."""
    heatmap = focal_loss(maps.heatmap, targets.heatmap)
    if code_weights is None:
        code_weights = torch.tensor(config.code_weights)
    channels = regression_channel_losses(maps, targets, code_weights)
    regression = channels.sum()
    segmentation = segmentation_loss(point_logits, point_labels, class_weights)
    total = (config.heatmap_weight * heatmap + config.box_weight * regression
             + config.segmentation_weight * segmentation)
    parts = {f"regression_{name}": channels[part].sum() for name, part in REGRESSION_PARTS}
    return {"heatmap": heatmap, "regression": regression, "segmentation": segmentation,
            "total": total, **parts}
