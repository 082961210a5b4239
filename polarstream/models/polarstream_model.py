"""The PolarStream network: pillar net, context-padded backbone, detection and segmentation heads."""

from typing import NamedTuple, Optional

import torch
from torch import nn

from polarstream.models import registry
from polarstream.models.backbone import MemoryState, Padding, ZeroPadding
from polarstream.models.config import ModelConfig
from polarstream.models.heads import DetectionMaps
from polarstream.models.pillars import Pillars


class SectorOutput(NamedTuple):
    """Network outputs for one sector (or a full sweep) of B samples.

    pillars: canvas ``[B, C, H, W]`` and the points' pillar index; features: backbone output
    ``[B, 3 * up, H / 4, W / 4]``; detection: head maps at stride 4; segmentation: class logits
    ``[B, 16, H, W]`` (class k + 1 of the 16 challenge classes in channel k).
    """

    pillars: Pillars
    features: torch.Tensor
    detection: DetectionMaps
    segmentation: torch.Tensor


class SectorNetwork(nn.Module):
    """The sector interface shared by :class:`PolarStreamModel` and its inference form.

    A subclass builds ``config`` (a :class:`ModelConfig`) and the four stages ``pillar_net``
    (points -> :class:`Pillars`), ``backbone(canvas, padding, memory)``, ``detection_head`` and
    ``segmentation_head``; this class runs them in order.
    """

    config: ModelConfig

    def pillarize(self, points: torch.Tensor, batch_size: int = 1,
                  batch: Optional[torch.Tensor] = None) -> Pillars:
        """Canonical-frame points ``[N, 5]`` (x, y, z, intensity, time_lag) -> canvas."""
        return self.pillar_net(points, self.config.sector_grid, batch_size, batch)

    def heads(self, features: torch.Tensor, canvas: torch.Tensor):
        """(detection maps, segmentation logits) from backbone features and the canvas."""
        return self.detection_head(features), self.segmentation_head(features, canvas)

    def forward(self, points: torch.Tensor, batch_size: int = 1,
                batch: Optional[torch.Tensor] = None,
                padding: Optional[Padding] = None,
                memory: Optional[MemoryState] = None) -> SectorOutput:
        """One sector (or a full sweep) of points; ``padding`` defaults to zero padding and
        ``memory`` to none (a sector alone: zero LSTM state, zero sweep memory; a network without
        a memory fusion ignores it)."""
        pillars = self.pillarize(points, batch_size, batch)
        features = self.backbone(pillars.canvas, ZeroPadding() if padding is None else padding,
                                 memory)
        detection, segmentation = self.heads(features, pillars.canvas)
        return SectorOutput(pillars, features, detection, segmentation)


class PolarStreamModel(SectorNetwork):
    """The whole network for ``config.sector_grid`` inputs (the full grid when n = 1).

    Each stage is the part its config names (:mod:`~polarstream.models.registry`:
    ``config.pillars.name``, ``backbone.name``, ``detection.name``, ``segmentation.name``). The
    weights do not depend on ``num_sectors`` or ``context``; only the undistortion's position
    code does (it is a non-persistent buffer built from the sector grid). A streaming baseline's
    memory (``config.memory``) adds its fusion weights to the backbone; its state is passed in
    (``memory``, from :func:`~polarstream.models.registry.memory_state`).
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.pillar_net = registry.build_pillar_net(config)
        canvas_channels = self.pillar_net.out_channels
        self.backbone = registry.build_backbone(canvas_channels, config)
        feature_channels = self.backbone.out_channels
        self.detection_head = registry.build_detection_head(feature_channels, config)
        self.segmentation_head = registry.build_segmentation_head(feature_channels,
                                                                  canvas_channels, config)
