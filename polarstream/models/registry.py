"""The networks and backbones by name: plain tables of factories.

:data:`NETWORKS` (read by ``polarstream train --preset`` and its ``--help``, the experiments and
the benchmarks): ``build(num_sectors, context) -> ModelConfig`` with its default context mode,
the name of its narrow version on a coarse grid (smoke tests) and a line for ``--help``.
:data:`BACKBONES`: the backbone a config names (``config.backbone.name``). Adding either is one
line here (and, for a backbone, its module).
"""

from typing import Callable, Dict, NamedTuple, Optional

from torch import nn

from polarstream.models.backbone import RPNBackbone, memory_fusion
from polarstream.models.choices import (DEFAULT_NSWEEPS, PRESET_SUMMARIES,
                                        SWEEP_MEMORY_NSWEEPS)
from polarstream.models.config import (ContextMode, MemoryMode, ModelConfig, cartesian_config,
                                       han_config, paper_config, small_cartesian_config,
                                       small_config, strobe_config)

# build(in_channels, config) -> the backbone: ``forward(canvas [B, Cin, H, W], padding, memory
# state)`` -> features ``[B, out_channels, H / 4, W / 4]``, ``out_channels``, ``conv_strides``
# (the canvas stride of each 3x3 conv's input, for its context padding) and, to be folded by
# :func:`~polarstream.models.inference.inference_model`, ``inference_form(memory_format)``.
BACKBONES: Dict[str, Callable[[int, ModelConfig], nn.Module]] = {
    "rpn": lambda in_channels, config: RPNBackbone(in_channels, config.backbone,
                                                   memory_fusion(config)),
}

class Network(NamedTuple):
    """``build(num_sectors, context)``: the config; ``context``: the default context mode (none:
    the network has no context padding); ``small``: the name of its narrow version."""

    build: Callable[[int, ContextMode], ModelConfig]
    context: ContextMode
    small: str
    summary: str


POLAR, NONE = ContextMode.BIDIRECTIONAL, ContextMode.NONE
NETWORKS: Dict[str, Network] = {name: Network(build, context, small, PRESET_SUMMARIES[name])
                                 for name, (build, context, small) in {
    "paper": (paper_config, POLAR, "small"),
    "small": (small_config, POLAR, "small"),
    "cartesian": (lambda n, context: cartesian_config(n), NONE, "small-cartesian"),
    "han": (lambda n, context: han_config(n), NONE, "small-han"),
    "strobe": (lambda n, context: strobe_config(n), NONE, "small-strobe"),
    "small-cartesian": (lambda n, context: small_cartesian_config(n), NONE, "small-cartesian"),
    "small-han": (lambda n, context: small_cartesian_config(n, MemoryMode.SECTOR_LSTM), NONE,
                  "small-han"),
    "small-strobe": (lambda n, context: small_cartesian_config(n, MemoryMode.SWEEP_MEMORY),
                     NONE, "small-strobe"),
}.items()}


def network(name: str) -> Network:
    if name not in NETWORKS:
        raise ValueError(f"preset must be one of {tuple(NETWORKS)}, got {name!r}")
    return NETWORKS[name]


def network_config(name: str, num_sectors: int,
                   context: Optional[ContextMode] = None) -> ModelConfig:
    """The network ``name`` streamed with ``num_sectors`` sectors and ``context`` (default: its
    own); a network without context padding accepts only ``none``."""
    entry = network(name)
    context = entry.context if context is None else ContextMode(context)
    if entry.context == NONE and context != NONE:
        raise ValueError(f"preset {name!r} has no context padding: use --context none, got "
                         f"{context.value!r}")
    return entry.build(num_sectors, context)


def default_nsweeps(config: ModelConfig) -> int:
    """Sweeps per cloud of ``config``'s network: 1 for STROBE's sweep memory, else 10."""
    return SWEEP_MEMORY_NSWEEPS if config.memory == MemoryMode.SWEEP_MEMORY else DEFAULT_NSWEEPS


def preset_defaults(name: str) -> Dict:
    """``context`` and ``nsweeps`` of the network ``name`` when a run leaves them open."""
    context = network(name).context
    return {"context": context.value, "nsweeps": default_nsweeps(network_config(name, 1, context))}


def build_backbone(in_channels: int, config: ModelConfig) -> nn.Module:
    """The backbone ``config.backbone.name`` for a canvas of ``in_channels``."""
    name = config.backbone.name
    if name not in BACKBONES:
        raise ValueError(f"backbone must be one of {tuple(BACKBONES)}, got {name!r}")
    return BACKBONES[name](in_channels, config)
