"""The PolarStream network: config, pillar net, backbone, heads and post-processing."""

from polarstream.models.config import (ContextMode, MemoryMode, ModelConfig, NMSMode, NormMode,
                                       PanopticFusion, cartesian_config, han_config,
                                       paper_config, small_cartesian_config, small_config,
                                       strobe_config)
from polarstream.models.polarstream_model import PolarStreamModel, SectorOutput

__all__ = ["ContextMode", "MemoryMode", "ModelConfig", "NMSMode", "NormMode", "PanopticFusion",
           "PolarStreamModel", "SectorOutput", "cartesian_config", "han_config", "paper_config",
           "small_cartesian_config", "small_config", "strobe_config"]
