"""The PolarStream network: config, pillar net, backbone, heads and post-processing."""

from polarstream.models.config import (ContextMode, ModelConfig, NMSMode, NormMode,
                                       PanopticFusion, cartesian_config, paper_config,
                                       small_config)
from polarstream.models.polarstream_model import PolarStreamModel, SectorOutput

__all__ = ["ContextMode", "ModelConfig", "NMSMode", "NormMode", "PanopticFusion",
           "PolarStreamModel", "SectorOutput", "cartesian_config", "paper_config",
           "small_config"]
