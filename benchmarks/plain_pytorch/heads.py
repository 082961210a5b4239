"""Detection and segmentation heads with plain ops, reading the model's head weights (eval)."""

import torch
import torch.nn.functional as F
from torch import nn

from plain_pytorch.layers import batch_norm, conv, stratified_conv, stratified_norm
from polarstream.models.heads import DetectionHead, DetectionMaps, SegmentationHead
from polarstream.nn import RangeStratifiedConv2d


def _branch(x: torch.Tensor, branch: nn.Sequential) -> torch.Tensor:
    """conv + BN + ReLU + conv."""
    return conv(torch.relu(batch_norm(conv(x, branch[0]), branch[1])), branch[3])


def _offset_branch(x: torch.Tensor, branch: nn.Sequential) -> torch.Tensor:
    """Range-stratified conv + norm (+ ReLU) + range-stratified conv, or a plain branch."""
    if not isinstance(branch[0], RangeStratifiedConv2d):
        return _branch(x, branch)
    return stratified_conv(stratified_norm(stratified_conv(x, branch[0]), branch[1]), branch[2])


class PlainDetectionHead:
    """Features ``[B, Cin, h, w]`` -> :class:`DetectionMaps` with ``head``'s weights.

    The undistortion's gain and shift depend only on the constant position code, so they are
    evaluated once here with plain convs, like the model does in eval mode.
    """

    def __init__(self, head: DetectionHead):
        self.head = head
        self.gain = self.shift = None
        if head.undistortion is not None:
            u = head.undistortion
            with torch.no_grad():
                self.gain = torch.tanh(conv(torch.tanh(conv(u.pe, u.gain[0])), u.gain[2]))
                self.shift = conv(torch.tanh(conv(u.pe, u.shift[0])), u.shift[2])

    def __call__(self, features: torch.Tensor) -> DetectionMaps:
        head = self.head
        shared = stratified_norm(conv(features, head.shared[0]), head.shared[1])
        undistorted = shared if self.gain is None else shared * self.gain + self.shift
        instance = head.heatmap[1]
        hidden = F.instance_norm(conv(undistorted, head.heatmap[0]), weight=instance.weight,
                                 bias=instance.bias, eps=instance.eps)
        heatmap = conv(torch.relu(hidden), head.heatmap[3])
        return DetectionMaps(heatmap, _offset_branch(shared, head.offset),
                             _branch(shared, head.height), _branch(shared, head.size),
                             _branch(shared, head.rotation), _branch(shared, head.velocity))


def plain_segmentation(features: torch.Tensor, canvas: torch.Tensor,
                       head: SegmentationHead) -> torch.Tensor:
    """Logits ``[B, K, H, W]``: 1x1 conv of the features, bilinear upsampling, plus the canvas's
    1x1 conv (the model's order of the same linear maps)."""
    coarse = conv(features, head.from_features)
    upsampled = F.interpolate(coarse, size=canvas.shape[2:], mode="bilinear", align_corners=False)
    return upsampled + conv(canvas, head.from_canvas)
