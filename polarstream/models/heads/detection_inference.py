"""Inference form of the CenterPoint-style detection head: folded norms, precomputed
undistortion, float32 maps."""

from typing import Optional

import torch
from torch import nn

from polarstream.models.heads.detection_maps import DetectionMaps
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
    """Backbone features ``[B, Cin, h, w]`` -> :class:`DetectionMaps` as
    :class:`~polarstream.models.heads.DetectionHead` ``head`` in eval mode computes them; the maps
    come out contiguous in ``output_dtype``."""

    def __init__(self, head: nn.Module, output_dtype: torch.dtype,
                 memory_format: torch.memory_format):
        super().__init__()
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
