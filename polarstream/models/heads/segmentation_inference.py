"""Inference form of the linear segmentation head: float32 logits, channels_last convs."""

import copy
from typing import Optional

import torch
import torch.nn.functional as F
from torch import nn

from polarstream.nn.fold_chain import parameter_dtype, require_children
from polarstream.nn.separate_bias import bias_in_relu_pass, conv_output


class InferenceSegmentationHead(nn.Module):
    """Logits ``[B, K, H, W]`` (contiguous, ``output_dtype``) as
    :class:`~polarstream.models.heads.SegmentationHead` ``head`` computes them: 1x1 conv of the stride-4 features, bilinear upsampling of its K channels in
    ``output_dtype``, plus the 1x1 conv of the canvas.

    The order conv-then-upsample is exact: both are linear, and the bilinear weights of every
    output cell sum to 1 (with ``align_corners=False`` the source position is clamped at the
    borders, which keeps the sum), so the conv's bias passes through the upsampling unchanged.
    """

    def __init__(self, head: nn.Module, output_dtype: torch.dtype,
                 memory_format: torch.memory_format):
        super().__init__()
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
        # each conv's bias added in the pass that converts its output to output_dtype
        # (polarstream.nn.separate_bias): None on a GPU only, True / False always / never
        self.separate_bias: Optional[bool] = None

    def forward(self, features: torch.Tensor, canvas: torch.Tensor) -> torch.Tensor:
        dtype = parameter_dtype(self)
        x = features.to(dtype, memory_format=self.memory_format)
        separate = bias_in_relu_pass(x, self.separate_bias)
        coarse = conv_output(self.from_features, x, self.output_dtype, separate)
        upsampled = F.interpolate(coarse, size=canvas.shape[2:], mode="bilinear",
                                  align_corners=False)
        fine = conv_output(self.from_canvas, canvas.to(dtype, memory_format=self.memory_format),
                           self.output_dtype, separate)
        return upsampled + fine  # both contiguous
