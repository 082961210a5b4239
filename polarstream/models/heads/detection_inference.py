"""Inference form of the CenterPoint-style detection head: folded norms, precomputed
undistortion, merged sibling branches, float32 maps."""

from typing import Optional, Tuple

import torch
from torch import nn

from polarstream.models.heads.detection_maps import DetectionMaps
from polarstream.models.heads.undistortion import FeatureUndistortion
from polarstream.nn.fold_chain import fold_chain, parameter_dtype, require_children, require_type
from polarstream.nn.merged_branches import MergedConvBranches, mergeable
from polarstream.nn.separate_bias import bias_in_relu_pass, conv_output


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
        return torch.addcmul(self.shift, x, self.gain)  # one pass, not a product and a sum


class InferenceDetectionHead(nn.Module):
    """Backbone features ``[B, Cin, h, w]`` -> :class:`DetectionMaps` as
    :class:`~polarstream.models.heads.DetectionHead` ``head`` in eval mode computes them, in
    ``output_dtype`` and NCHW order. The branches after the heat map that are plain conv, ReLU,
    conv (all but a range-stratified offset branch in the paper's head) run as one
    :class:`~polarstream.nn.merged_branches.MergedConvBranches`; their maps are channel slices of
    its one output (contiguous for a batch of one)."""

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
        folded = {name: fold_chain(getattr(head, name), f"detection_head.{name}")
                  for name in branches}
        merged = [name for name in branches[1:] if mergeable(folded[name])]
        self.merged_names: Tuple[str, ...] = tuple(merged) if len(merged) > 1 else ()
        self.merged = (MergedConvBranches([folded[name] for name in self.merged_names])
                       if self.merged_names else None)
        for name in branches:
            if name not in self.merged_names:
                setattr(self, name, folded[name])
        self.output_dtype = output_dtype
        self.memory_format = memory_format
        # the heat map's last conv adds its bias in the pass that converts the map
        # (polarstream.nn.separate_bias): None on a GPU only, True / False always / never
        self.separate_bias: Optional[bool] = None

    def _output(self, map_: torch.Tensor) -> torch.Tensor:
        return map_.to(self.output_dtype, memory_format=torch.contiguous_format)

    def _heatmap(self, x: torch.Tensor) -> torch.Tensor:
        """The heat map branch, its last conv (when a plain conv) written by ``conv_output``."""
        *body, last = self.heatmap
        for module in body:
            x = module(x)
        if type(last) is not nn.Conv2d:
            return self._output(last(x))
        return conv_output(last, x, self.output_dtype, bias_in_relu_pass(x, self.separate_bias))

    def forward(self, features: torch.Tensor) -> DetectionMaps:
        x = features.to(parameter_dtype(self.shared), memory_format=self.memory_format)
        shared = self.shared(x)
        undistorted = shared if self.undistortion is None else self.undistortion(shared)
        maps = {"heatmap": self._heatmap(undistorted)}
        if self.merged is not None:
            maps.update(zip(self.merged_names,
                            self.merged.split(self.merged(shared, self.output_dtype))))
        for name in DetectionMaps._fields[1:]:
            if name not in maps:
                maps[name] = self._output(getattr(self, name)(shared))
        return DetectionMaps(**maps)
