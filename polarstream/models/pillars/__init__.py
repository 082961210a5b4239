"""Pillar feature net: points -> pillar features -> dense canvas."""

from polarstream.models.pillars.pillar_net import PillarFeatureNet, Pillars

__all__ = ["PillarFeatureNet", "Pillars"]
