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


def lovasz_softmax(probabilities: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Lovasz-softmax of ``probabilities [N, K]`` for ``labels [N]`` in 0..K-1, over the classes
    present."""
    losses = []
    for c in range(probabilities.shape[1]):
        foreground = (labels == c).to(probabilities.dtype)
        if foreground.sum() == 0:
            continue
        errors = (foreground - probabilities[:, c]).abs()
        errors, order = errors.sort(descending=True)
        sorted_fg = foreground[order]
        intersection = sorted_fg.sum() - sorted_fg.cumsum(0)
        union = sorted_fg.sum() + (1 - sorted_fg).cumsum(0)
        jaccard = 1 - intersection / union
        jaccard = torch.cat((jaccard[:1], jaccard[1:] - jaccard[:-1]))
        losses.append((errors * jaccard).sum())
    return torch.stack(losses).mean() if losses else probabilities.sum() * 0


def segmentation_loss(point_logits: torch.Tensor, labels: torch.Tensor,
                      class_weights: Optional[torch.Tensor] = None) -> torch.Tensor:
    """CE + Lovasz of ``point_logits [N, 16]`` for ``labels [N]`` (1..16; 0 / -1 ignored)."""
    keep = labels > 0
    logits, target = point_logits[keep].float(), labels[keep] - 1
    if target.numel() == 0:
        return point_logits.sum() * 0
    weight = None if class_weights is None else class_weights.to(logits)
    return (F.cross_entropy(logits, target, weight=weight)
            + lovasz_softmax(torch.softmax(logits, 1), target))


def total_loss(maps: DetectionMaps, targets: DetectionTargets, point_logits: torch.Tensor,
               point_labels: torch.Tensor, config: LossConfig,
               class_weights: Optional[torch.Tensor] = None) -> Dict[str, torch.Tensor]:
    """``{'heatmap', 'regression', 'segmentation', 'total'}`` with the configured weights, and
    ``'regression_<part>'`` for each of :data:`REGRESSION_PARTS` (unweighted by ``box_weight``;
    the parts sum to ``'regression'``)."""
    heatmap = focal_loss(maps.heatmap, targets.heatmap)
    channels = regression_channel_losses(maps, targets, torch.tensor(config.code_weights))
    regression = channels.sum()
    segmentation = segmentation_loss(point_logits, point_labels, class_weights)
    total = (config.heatmap_weight * heatmap + config.box_weight * regression
             + config.segmentation_weight * segmentation)
    parts = {f"regression_{name}": channels[part].sum() for name, part in REGRESSION_PARTS}
    return {"heatmap": heatmap, "regression": regression, "segmentation": segmentation,
            "total": total, **parts}
