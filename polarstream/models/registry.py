"""The networks and their parts by name: plain tables of factories.

:data:`NETWORKS` (read by ``polarstream train --preset`` and its ``--help``, the experiments and
the benchmarks): ``build(num_sectors, context) -> ModelConfig`` with its default context mode,
the name of its narrow version on a coarse grid (smoke tests) and a line for ``--help``.

The parts a config names: :data:`PILLAR_NETS` (``config.pillars.name``), :data:`BACKBONES`
(``config.backbone.name``), :data:`DETECTION_HEADS` (``config.detection.name``),
:data:`SEGMENTATION_HEADS` (``config.segmentation.name``) and :data:`MEMORIES`
(``config.memory``). Adding a network or a part is one line here (and, for a part, its module).
Every part module may declare ``inference_form(memory_format, output_dtype)``, the module
:func:`~polarstream.models.inference.inference_model` puts in its place (folded norms, one dtype).
"""

from typing import Callable, Dict, NamedTuple, Optional

from torch import nn

from polarstream.models.backbone import (MemoryState, RPNBackbone, SectorLSTM, SectorLSTMState,
                                         SweepMemoryFusion, SweepMemoryState)
from polarstream.models.choices import (DEFAULT_NSWEEPS, PRESET_SUMMARIES,
                                        SWEEP_MEMORY_NSWEEPS)
from polarstream.models.config import (ContextMode, MemoryMode, ModelConfig, cartesian_config,
                                       han_config, narrow_config, paper_config,
                                       small_cartesian_config, small_config, strobe_config)
from polarstream.models.geometry import grid_at_stride
from polarstream.models.heads import DetectionHead, SegmentationHead
from polarstream.models.pillars import PillarFeatureNet

# build(config) -> the pillar net: ``forward(points [N, 5], grid, batch_size, batch)`` ->
# :class:`~polarstream.models.pillars.Pillars` and ``out_channels`` (the canvas channels).
PILLAR_NETS: Dict[str, Callable[[ModelConfig], nn.Module]] = {
    "pfn": lambda config: PillarFeatureNet(config.pillars),
}

# build(in_channels, config) -> the backbone: ``forward(canvas [B, Cin, H, W], padding, memory
# state)`` -> features ``[B, out_channels, H / s, W / s]`` (s = ``config.head_stride``),
# ``out_channels`` and ``conv_strides`` (the canvas stride of each 3x3 conv's input, for its
# context padding).
BACKBONES: Dict[str, Callable[[int, ModelConfig], nn.Module]] = {
    "rpn": lambda in_channels, config: RPNBackbone(in_channels, config.backbone,
                                                   memory_fusion(config)),
}

# build(feature_channels, config) -> the detection head: ``forward(features)`` ->
# :class:`~polarstream.models.heads.DetectionMaps` on the sector grid at the head stride.
DETECTION_HEADS: Dict[str, Callable[[int, ModelConfig], nn.Module]] = {
    "centerpoint": lambda channels, config: DetectionHead(
        channels, grid_at_stride(config.sector_grid, config.head_stride), config.detection),
}

# build(feature_channels, canvas_channels, config) -> the segmentation head:
# ``forward(features, canvas)`` -> logits ``[B, num_classes, H, W]`` on the canvas grid.
SEGMENTATION_HEADS: Dict[str, Callable[[int, int, ModelConfig], nn.Module]] = {
    "linear": lambda channels, canvas_channels, config: SegmentationHead(
        channels, canvas_channels, config.head_stride, config.segmentation),
}


class Memory(NamedTuple):
    """A streaming baseline's memory: ``fusion(config)``, the module the backbone calls on every
    block output; ``state(config)``, a fresh :class:`~polarstream.models.backbone.MemoryState`
    for a stream (or one training sweep)."""

    fusion: Callable[[ModelConfig], nn.Module]
    state: Callable[[ModelConfig], MemoryState]


MEMORIES: Dict[MemoryMode, Memory] = {
    MemoryMode.SECTOR_LSTM: Memory(lambda config: SectorLSTM(config.backbone, config.sector_lstm),
                                   lambda config: SectorLSTMState()),
    MemoryMode.SWEEP_MEMORY: Memory(
        lambda config: SweepMemoryFusion(config.backbone, config.sweep_memory),
        SweepMemoryState.for_config),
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
    "narrow": (narrow_config, POLAR, "small"),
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


def part_factory(table: Dict[str, Callable], part: str, name: str) -> Callable:
    """``table[name]``; an unknown name raises ``ValueError`` naming the ``part`` and the choices."""
    if name not in table:
        raise ValueError(f"{part} must be one of {tuple(table)}, got {name!r}")
    return table[name]


def build_pillar_net(config: ModelConfig) -> nn.Module:
    """The pillar net ``config.pillars.name``."""
    return part_factory(PILLAR_NETS, "pillar net", config.pillars.name)(config)


def build_backbone(canvas_channels: int, config: ModelConfig) -> nn.Module:
    """The backbone ``config.backbone.name`` for a canvas of ``canvas_channels``."""
    return part_factory(BACKBONES, "backbone", config.backbone.name)(canvas_channels, config)


def build_detection_head(feature_channels: int, config: ModelConfig) -> nn.Module:
    """The detection head ``config.detection.name`` on backbone features of ``feature_channels``."""
    return part_factory(DETECTION_HEADS, "detection head", config.detection.name)(
        feature_channels, config)


def build_segmentation_head(feature_channels: int, canvas_channels: int,
                            config: ModelConfig) -> nn.Module:
    """The segmentation head ``config.segmentation.name`` on the features and the canvas."""
    return part_factory(SEGMENTATION_HEADS, "segmentation head", config.segmentation.name)(
        feature_channels, canvas_channels, config)


def memory_fusion(config: ModelConfig) -> Optional[nn.Module]:
    """The backbone's fusion module for ``config.memory`` (None without a memory)."""
    memory = MEMORIES.get(config.memory)
    return None if memory is None else memory.fusion(config)


def memory_state(config: ModelConfig) -> Optional[MemoryState]:
    """A fresh memory state for a stream (or one training sweep) of ``config``'s network (None
    without a memory)."""
    memory = MEMORIES.get(config.memory)
    return None if memory is None else memory.state(config)
