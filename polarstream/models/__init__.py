"""The PolarStream network: config, pillar net, backbone, heads and post-processing.

The names below load on first use, so that ``polarstream.models.choices`` (the command line's
options) imports without torch."""

import importlib

_MODULE_OF = {
    **dict.fromkeys(("ContextMode", "MemoryMode", "ModelConfig", "NMSMode", "NormMode",
                     "PanopticFusion", "cartesian_config", "han_config", "narrow_config",
                     "paper_config", "small_cartesian_config", "small_config", "strobe_config"),
                    "polarstream.models.config"),
    **dict.fromkeys(("PolarStreamModel", "SectorOutput"), "polarstream.models.polarstream_model"),
}
__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    if name not in _MODULE_OF:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(_MODULE_OF[name]), name)
