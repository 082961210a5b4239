"""PointPillars RPN backbone with context padding of every 3x3 conv."""

from polarstream.models.backbone.padding import (CircularPadding, ConvInputs, Padding,
                                                 ZeroPadding)
from polarstream.models.backbone.rpn import RPNBackbone

__all__ = ["CircularPadding", "ConvInputs", "Padding", "RPNBackbone", "ZeroPadding"]
