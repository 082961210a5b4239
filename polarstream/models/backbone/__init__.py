"""PointPillars RPN backbone with context padding of every 3x3 conv, and the recurrent memory
of the streaming baselines (Han et al.'s sector LSTM, STROBE's sweep memory)."""

from polarstream.models.backbone.memory import MemoryState
from polarstream.models.backbone.padding import (CircularPadding, ConvInputs, Padding,
                                                 ZeroPadding)
from polarstream.models.backbone.rpn import RPNBackbone
from polarstream.models.backbone.sector_lstm import SectorLSTM, SectorLSTMState
from polarstream.models.backbone.sweep_memory import SweepMemoryFusion, SweepMemoryState

__all__ = ["CircularPadding", "ConvInputs", "MemoryState", "Padding", "RPNBackbone",
           "SectorLSTM", "SectorLSTMState", "SweepMemoryFusion", "SweepMemoryState",
           "ZeroPadding"]
