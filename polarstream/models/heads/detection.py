"""CenterPoint-style detection head on polar features (DESIGN.md §2.8, §4)."""

import math

import torch
from torch import nn

from polarstream.models.config import DetectionHeadConfig, NormMode
from polarstream.models.heads.detection_inference import InferenceDetectionHead
from polarstream.models.heads.detection_maps import DetectionMaps
from polarstream.models.heads.undistortion import FeatureUndistortion
from polarstream.nn import RangeStratifiedBatchNorm2d, RangeStratifiedConv2d, RangeStratifiedGroupNorm
from polarstream.nn.fold_chain import require_type
from polarstream.ops import Grid

def _stratified_norm(channels: int, config: DetectionHeadConfig, relu: bool) -> nn.Module:
    if config.stratified_norm == NormMode.BATCH:
        return RangeStratifiedBatchNorm2d(channels, config.num_strata, relu=relu)
    return RangeStratifiedGroupNorm(config.stratified_groups, channels, config.num_strata,
                                    relu=relu)


def _conv_branch(in_channels: int, hidden: int, out_channels: int) -> nn.Module:
    return nn.Sequential(nn.Conv2d(in_channels, hidden, 3, padding=1, bias=False),
                         nn.BatchNorm2d(hidden), nn.ReLU(),
                         nn.Conv2d(hidden, out_channels, 3, padding=1))


class DetectionHead(nn.Module):
    """Backbone features ``[B, Cin, h, w]`` -> :class:`DetectionMaps`.

    Shared conv3x3 + range-stratified norm (BN without ``stratified_shared_norm``) + ReLU; heat
    map: feature undistortion (polar) then conv + instance norm + ReLU + conv; offset:
    range-stratified conv + norm + ReLU + range-stratified conv (conv + BN + ReLU + conv without
    ``stratified_offset``); the others conv + BN + ReLU + conv. ``head_grid`` is the canonical
    sector's grid at the head stride.
    """

    def __init__(self, in_channels: int, head_grid: Grid, config: DetectionHeadConfig):
        super().__init__()
        shared, hidden, strata = config.shared_channels, config.head_channels, config.num_strata
        shared_norm = ((_stratified_norm(shared, config, relu=True),)
                       if config.stratified_shared_norm else (nn.BatchNorm2d(shared), nn.ReLU()))
        self.shared = nn.Sequential(nn.Conv2d(in_channels, shared, 3, padding=1, bias=False),
                                    *shared_norm)
        self.undistortion = (FeatureUndistortion(head_grid, shared)
                             if config.feature_undistortion else None)
        self.heatmap = nn.Sequential(nn.Conv2d(shared, hidden, 3, padding=1, bias=False),
                                     nn.InstanceNorm2d(hidden, affine=True), nn.ReLU(),
                                     nn.Conv2d(hidden, config.num_classes, 3, padding=1))
        if config.stratified_offset:
            self.offset = nn.Sequential(RangeStratifiedConv2d(shared, hidden, 3, strata, bias=False),
                                        _stratified_norm(hidden, config, relu=True),
                                        RangeStratifiedConv2d(hidden, 2, 3, strata))
        else:
            self.offset = _conv_branch(shared, hidden, 2)
        self.height = _conv_branch(shared, hidden, 1)
        self.size = _conv_branch(shared, hidden, 3)
        self.rotation = _conv_branch(shared, hidden, 2)
        self.velocity = _conv_branch(shared, hidden, 2)
        prior = config.heatmap_prior
        nn.init.constant_(self.heatmap[-1].bias, -math.log((1 - prior) / prior))

    def forward(self, features: torch.Tensor) -> DetectionMaps:
        shared = self.shared(features)
        undistorted = shared if self.undistortion is None else self.undistortion(shared)
        return DetectionMaps(self.heatmap(undistorted), self.offset(shared), self.height(shared),
                             self.size(shared), self.rotation(shared), self.velocity(shared))

    def inference_form(self, memory_format: torch.memory_format,
                       output_dtype: torch.dtype) -> InferenceDetectionHead:
        """This head (eval mode) with its batch norms folded and the undistortion's g(pe) and
        q(pe) stored, laid out in ``memory_format``, maps in ``output_dtype``; raises
        ``TypeError`` for a subclass, which it does not cover."""
        require_type(self, DetectionHead, "detection_head")
        return InferenceDetectionHead(self, output_dtype, memory_format)
