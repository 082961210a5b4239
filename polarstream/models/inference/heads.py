"""Inference forms of the heads: folded norms, precomputed undistortion, float32 outputs."""

import copy
from typing import Optional

import torch
import torch.nn.functional as F
from torch import nn

from polarstream.models.heads import DetectionHead, DetectionMaps, SegmentationHead
from polarstream.models.heads.undistortion import FeatureUndistortion
from polarstream.nn.fold_chain import fold_chain, parameter_dtype, require_children, require_type


class PrecomputedUndistortion(nn.Module):
    """``x * gain + shift`` with ``gain = g(pe)``, ``shift = q(pe)`` ``[1, C, h, w]`` stored as
    buffers: the position code is constant, so the two small nets never run at inference."""

    def __init__(self, undistortion: FeatureUndistortion):
        super().__init__()
        require_type(undistortion, FeatureUndistortion, "detection_head.undistortion")
        require_children(undistortion, {"gain", "shift"}, "detection_head.undistortion")
        with torch.no_grad():  # the nets themselves: the module's cache is left untouched
            self.register_buffer("gain", undistortion.gain(undistortion.pe).detach().clone())
            self.register_buffer("shift", undistortion.shift(undistortion.pe).detach().clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if tuple(self.gain.shape[2:]) != tuple(x.shape[2:]):
            raise ValueError(f"features {tuple(x.shape)} do not match the head grid "
                             f"{tuple(self.gain.shape[2:])}")
        return x * self.gain + self.shift


class InferenceDetectionHead(nn.Module):
    """Backbone features ``[B, Cin, h, w]`` -> :class:`DetectionMaps` as :class:`DetectionHead`
    in eval mode computes them; the maps come out contiguous in ``output_dtype``."""

    def __init__(self, head: DetectionHead, output_dtype: torch.dtype,
                 memory_format: torch.memory_format):
        super().__init__()
        require_type(head, DetectionHead, "detection_head")
        branches = DetectionMaps._fields
        expected = {"shared", *branches} | ({"undistortion"} if head.undistortion is not None
                                             else set())
        require_children(head, expected, "detection_head")
        self.shared = fold_chain(head.shared, "detection_head.shared")
        self.undistortion: Optional[PrecomputedUndistortion] = (
            None if head.undistortion is None else PrecomputedUndistortion(head.undistortion))
        for name in branches:
            setattr(self, name, fold_chain(getattr(head, name), f"detection_head.{name}"))
        self.output_dtype = output_dtype
        self.memory_format = memory_format

    def forward(self, features: torch.Tensor) -> DetectionMaps:
        x = features.to(parameter_dtype(self.shared), memory_format=self.memory_format)
        shared = self.shared(x)
        undistorted = shared if self.undistortion is None else self.undistortion(shared)
        maps = [self.heatmap(undistorted)]
        maps += [getattr(self, name)(shared) for name in DetectionMaps._fields[1:]]
        return DetectionMaps(*(m.to(self.output_dtype, memory_format=torch.contiguous_format)
                               for m in maps))


class InferenceSegmentationHead(nn.Module):
    """Logits ``[B, K, H, W]`` (contiguous, ``output_dtype``) as :class:`SegmentationHead`
    computes them: 1x1 conv of the stride-4 features, bilinear upsampling of its K channels in
    ``output_dtype``, plus the 1x1 conv of the canvas.

    The order conv-then-upsample is exact: both are linear, and the bilinear weights of every
    output cell sum to 1 (with ``align_corners=False`` the source position is clamped at the
    borders, which keeps the sum), so the conv's bias passes through the upsampling unchanged.
    """

    def __init__(self, head: SegmentationHead, output_dtype: torch.dtype,
                 memory_format: torch.memory_format):
        super().__init__()
        require_type(head, SegmentationHead, "segmentation_head")
        require_children(head, {"from_features", "from_canvas"}, "segmentation_head")
        for name in ("from_features", "from_canvas"):
            conv = getattr(head, name)
            if type(conv) is not nn.Conv2d or conv.kernel_size != (1, 1) or conv.stride != (1, 1):
                raise TypeError(f"segmentation_head.{name} must be a 1x1 nn.Conv2d, got {conv}")
        self.from_features = copy.deepcopy(head.from_features)
        self.from_canvas = copy.deepcopy(head.from_canvas)
        self.num_classes = head.num_classes
        self.stride = head.stride
        self.output_dtype = output_dtype
        self.memory_format = memory_format

    def forward(self, features: torch.Tensor, canvas: torch.Tensor) -> torch.Tensor:
        dtype = parameter_dtype(self)
        coarse = self.from_features(features.to(dtype, memory_format=self.memory_format))
        upsampled = F.interpolate(coarse.to(self.output_dtype), size=canvas.shape[2:],
                                  mode="bilinear", align_corners=False)
        fine = self.from_canvas(canvas.to(dtype, memory_format=self.memory_format))
        return (upsampled + fine.to(self.output_dtype)).contiguous()
