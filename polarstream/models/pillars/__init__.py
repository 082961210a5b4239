"""Pillar nets: points -> pillar features -> dense canvas."""

from polarstream.models.pillars.pillar_canvas import Pillars
from polarstream.models.pillars.pillar_net import PillarFeatureNet

__all__ = ["PillarFeatureNet", "Pillars"]
