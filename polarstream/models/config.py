"""Typed configuration of the PolarStream network: one dataclass per stage, plus presets.

``paper_config(num_sectors, context)`` is the network of the paper (DESIGN.md §2) for any sector
count and context mode. The streaming baselines of the paper's §5.2 run on Cartesian pillars with
the same backbone: ``cartesian_config(n)`` (sectors alone), ``han_config(n)`` (an LSTM carried
from sector to sector, Han et al.) and ``strobe_config(n)`` (a multi-scale memory of the previous
sweep, STROBE); ``small_config`` / ``small_cartesian_config`` are narrow versions for tests, and
``narrow_config`` the paper's grid with narrow layers (a network a CPU trains).
Checkpoints store ``ModelConfig.to_dict()``; ``ModelConfig.from_dict`` rebuilds it.
"""

import enum
from dataclasses import asdict, dataclass, field, replace
from typing import Dict, Optional, Tuple

from polarstream.data.sectors import SECTOR_COUNTS
from polarstream.models.cartesian_sectors import cartesian_sector_grid
from polarstream.models.choices import ContextMode
from polarstream.ops.grids import CartesianGrid, Grid, PolarGrid


class NormMode(str, enum.Enum):
    """Statistics of the range-stratified norms of the detection head (DESIGN.md §4)."""

    BATCH = "batch"  # per (stratum, channel) over the batch, with running statistics
    GROUP = "group"  # per sample and (stratum, channel group)


class NMSMode(str, enum.Enum):
    """How the stateful NMS treats the boxes kept by earlier sectors (DESIGN.md §5)."""

    UNION = "union"    # NMS over kept + new: a kept box can lose to a better new one
    FIXED = "fixed"    # kept boxes are final and suppress new ones
    SECTOR = "sector"  # no stateful NMS: each sector's NMS alone, earlier boxes play no part


class MemoryMode(str, enum.Enum):
    """Recurrent feature memory of the streaming baselines (paper §5.2, docs/model.md)."""

    NONE = "none"                  # a sector sees only itself (and its context padding)
    SECTOR_LSTM = "sector_lstm"    # Han et al.: LSTM over pooled block-3 features, per sweep
    SWEEP_MEMORY = "sweep_memory"  # STROBE: multi-scale scene memory, previous sweep included


class PanopticFusion(str, enum.Enum):
    """Which boxes give instance ids to thing points (DESIGN.md §2.12)."""

    GLOBAL = "global"      # every box of the sweep, at the end of the sweep
    STATEFUL = "stateful"  # the boxes kept so far, sector by sector


@dataclass(frozen=True)
class PillarConfig:
    """The pillar net: ``name`` picks its factory (:data:`polarstream.models.registry.PILLAR_NETS`);
    the pillar feature net is Linear(16->c0)+BN+ReLU, max, concat, Linear(2*c0->c1)+BN+ReLU, max.

    ``max_pillars``: the most pillars the inference form keeps per call (sector or batch); the
    pillars after them in (batch, row, col) order are dropped with their points, and the
    streaming runtime reports how many. None keeps every occupied cell. Training keeps all."""

    name: str = "pfn"
    channels: Tuple[int, int] = (32, 128)
    norm_eps: float = 1e-3
    norm_momentum: float = 0.01
    max_pillars: Optional[int] = None

    def __post_init__(self):
        if self.max_pillars is not None and (isinstance(self.max_pillars, bool)
                                             or not isinstance(self.max_pillars, int)
                                             or self.max_pillars < 1):
            raise ValueError(f"pillars.max_pillars must be a positive integer or None, got "
                             f"{self.max_pillars!r}")


@dataclass(frozen=True)
class BackboneConfig:
    """The backbone: ``name`` picks its factory (:data:`polarstream.models.registry.BACKBONES`);
    the PointPillars RPN has blocks of ``layers[b]`` 3x3 convs (the first with stride 2)."""

    name: str = "rpn"
    layers: Tuple[int, ...] = (4, 6, 6)
    channels: Tuple[int, ...] = (128, 128, 256)
    upsample_channels: int = 128  # per block, concatenated at stride 4
    norm_eps: float = 1e-3
    norm_momentum: float = 0.01


@dataclass(frozen=True)
class DetectionHeadConfig:
    """The detection head: ``name`` picks its factory
    (:data:`polarstream.models.registry.DETECTION_HEADS`); the CenterPoint-style head is a
    single-group head at stride 4 (DESIGN.md §2.8, §4)."""

    name: str = "centerpoint"
    num_classes: int = 10
    shared_channels: int = 64
    head_channels: int = 64
    num_strata: int = 8
    stratified_shared_norm: bool = True  # range-stratified norm after the shared conv (else BN)
    stratified_norm: NormMode = NormMode.BATCH
    stratified_groups: int = 32          # channel groups of NormMode.GROUP
    feature_undistortion: bool = True
    stratified_offset: bool = True       # range-stratified conv + norm on the offset branch
    rotation_invariant: bool = True      # yaw and velocity relative to the centre's azimuth
    heatmap_prior: float = 0.1           # initial sigmoid of the heat map

    def __post_init__(self):
        object.__setattr__(self, "stratified_norm", NormMode(self.stratified_norm))

    @property
    def uses_strata(self) -> bool:
        """Whether any layer of the head splits the columns into range strata."""
        return self.stratified_shared_norm or self.stratified_offset


@dataclass(frozen=True)
class SectorLSTMConfig:
    """Han et al.'s stateful RNN: LSTMCell over the spatial max of block 3's output; its hidden
    state, tiled, is fused back with 1x1 conv + BN + ReLU (MemoryMode.SECTOR_LSTM)."""

    hidden_channels: int = 256


@dataclass(frozen=True)
class SweepMemoryConfig:
    """STROBE's multi-scale memory (MemoryMode.SWEEP_MEMORY): the outputs of ``blocks``
    (0-based) are fused with the memory read at the sector (concat + 1x1 conv + BN + ReLU) and
    written back. The default fuses before blocks 2 and 3."""

    blocks: Tuple[int, ...] = (0, 1)


@dataclass(frozen=True)
class SegmentationHeadConfig:
    """The segmentation head: ``name`` picks its factory
    (:data:`polarstream.models.registry.SEGMENTATION_HEADS`); the linear head is a 1x1 conv over
    [upsampled backbone, canvas] -> 16 challenge classes (labels 1..16)."""

    name: str = "linear"
    num_classes: int = 16


@dataclass(frozen=True)
class PostprocessConfig:
    """Decoding, stateful NMS and panoptic fusion (DESIGN.md §2.11, §2.12)."""

    score_threshold: float = 0.1
    top_k: int = 1000
    nms_iou: float = 0.1
    per_class_nms: bool = True
    nms_mode: NMSMode = NMSMode.UNION
    max_boxes_per_sector: int = 83
    panoptic_score: float = 0.3
    panoptic_fusion: PanopticFusion = PanopticFusion.GLOBAL

    def __post_init__(self):
        object.__setattr__(self, "nms_mode", NMSMode(self.nms_mode))
        object.__setattr__(self, "panoptic_fusion", PanopticFusion(self.panoptic_fusion))


@dataclass(frozen=True)
class LossConfig:
    """Loss weights (DESIGN.md §2.8, §2.10)."""

    code_weights: Tuple[float, ...] = (1.5, 1.5, 1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 1.0, 1.0)
    box_weight: float = 0.5
    heatmap_weight: float = 1.0
    segmentation_weight: float = 2.0
    min_radius: int = 2
    gaussian_overlap: float = 0.1


@dataclass(frozen=True)
class ModelConfig:
    """The whole network. ``grid`` is the full-sweep grid; a sector uses ``sector_grid``.
    Each part is chosen by name (``pillars.name``, ``backbone.name``, ``detection.name``,
    ``segmentation.name``; :mod:`polarstream.models.registry`); ``memory`` adds a streaming
    baseline's recurrent memory (``sector_lstm`` / ``sweep_memory`` configure it)."""

    grid: Grid = field(default_factory=PolarGrid)
    num_sectors: int = 1
    context: ContextMode = ContextMode.BIDIRECTIONAL
    pillars: PillarConfig = field(default_factory=PillarConfig)
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    detection: DetectionHeadConfig = field(default_factory=DetectionHeadConfig)
    segmentation: SegmentationHeadConfig = field(default_factory=SegmentationHeadConfig)
    postprocess: PostprocessConfig = field(default_factory=PostprocessConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    memory: MemoryMode = MemoryMode.NONE
    sector_lstm: SectorLSTMConfig = field(default_factory=SectorLSTMConfig)
    sweep_memory: SweepMemoryConfig = field(default_factory=SweepMemoryConfig)

    def __post_init__(self):
        object.__setattr__(self, "context", ContextMode(self.context))
        object.__setattr__(self, "memory", MemoryMode(self.memory))
        if self.num_sectors not in SECTOR_COUNTS:
            raise ValueError(f"num_sectors must be one of {SECTOR_COUNTS}, got {self.num_sectors}")
        if len(self.backbone.layers) != 3 or len(self.backbone.channels) != 3:
            raise ValueError("the backbone has exactly three blocks")
        stride = self.deepest_stride
        if self.grid.polar:
            rows, cols = self.grid.shape
            if rows % (self.num_sectors * stride) or cols % stride:
                raise ValueError(f"grid {self.grid.shape} must be divisible by 8 * num_sectors rows "
                                 f"and 8 columns for {self.num_sectors} sectors")
        else:
            if self.context != ContextMode.NONE:
                raise ValueError("Cartesian sector rectangles have no context padding: "
                                 "context must be 'none'")
            if any(size % stride for size in self.grid.shape):
                raise ValueError(f"Cartesian grid {self.grid.shape} must be divisible by {stride}")
        cols = self.sector_grid.shape[1]
        if self.detection.uses_strata and (cols // self.head_stride) % self.detection.num_strata:
            raise ValueError(f"{cols // self.head_stride} head columns are not divisible by "
                             f"num_strata={self.detection.num_strata}")
        if self.memory == MemoryMode.SWEEP_MEMORY:
            if self.grid.polar:
                raise ValueError("the sweep memory (STROBE) is built for Cartesian sector "
                                 "rectangles, as in the paper")
            blocks = self.sweep_memory.blocks
            if not blocks or len(set(blocks)) != len(blocks) or not set(blocks) <= {0, 1, 2}:
                raise ValueError(f"sweep_memory.blocks must be distinct blocks among 0, 1, 2, "
                                 f"got {blocks}")

    @property
    def head_stride(self) -> int:
        """Stride of the backbone output and of the head maps."""
        return 4

    @property
    def deepest_stride(self) -> int:
        """Stride of the last backbone block: every sector grid side is a multiple of it."""
        return 2 ** len(self.backbone.layers)

    @property
    def sector_grid(self) -> Grid:
        """Grid of one sector in the canonical frame (the full grid when n = 1); for Cartesian
        grids the rectangle around sector 0's wedge (:mod:`polarstream.models.cartesian_sectors`)."""
        if self.grid.polar:
            return self.grid.sector(self.num_sectors)
        return cartesian_sector_grid(self.grid, self.num_sectors, self.deepest_stride)

    @property
    def uses_previous_sweep(self) -> bool:
        """Whether a sweep reads the previous sweep (CPx2 context, or the STROBE memory)."""
        return (self.context == ContextMode.BIDIRECTIONAL
                or self.memory == MemoryMode.SWEEP_MEMORY)

    def with_streaming(self, num_sectors: int, context: ContextMode) -> "ModelConfig":
        """The same network run with another sector count and context mode."""
        return replace(self, num_sectors=num_sectors, context=ContextMode(context))

    def to_dict(self) -> Dict:
        """Plain-data form (for checkpoints); the inverse of :meth:`from_dict`."""
        out = _plain(asdict(self))
        out["grid_type"] = "polar" if self.grid.polar else "cartesian"
        return out

    @staticmethod
    def from_dict(data: Dict) -> "ModelConfig":
        grid_type = {"polar": PolarGrid, "cartesian": CartesianGrid}[data["grid_type"]]
        return ModelConfig(
            grid=grid_type(**_tuples(data["grid"])),
            num_sectors=data["num_sectors"],
            context=ContextMode(data["context"]),
            pillars=PillarConfig(**_tuples(data["pillars"])),
            backbone=BackboneConfig(**_tuples(data["backbone"])),
            detection=DetectionHeadConfig(**_tuples(data["detection"])),
            segmentation=SegmentationHeadConfig(**_tuples(data["segmentation"])),
            postprocess=PostprocessConfig(**_tuples(data["postprocess"])),
            loss=LossConfig(**_tuples(data["loss"])),
            memory=MemoryMode(data.get("memory", MemoryMode.NONE.value)),
            sector_lstm=SectorLSTMConfig(**_tuples(data.get("sector_lstm", {}))),
            sweep_memory=SweepMemoryConfig(**_tuples(data.get("sweep_memory", {}))))


def _plain(value):
    """Enums -> their values, recursively (checkpoints load with ``weights_only=True``)."""
    if isinstance(value, dict):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, enum.Enum):
        return value.value
    return value


def _tuples(section: Dict) -> Dict:
    return {key: tuple(value) if isinstance(value, list) else value for key, value in section.items()}


def paper_config(num_sectors: int = 1,
                 context: ContextMode = ContextMode.BIDIRECTIONAL) -> ModelConfig:
    """The paper's PolarStream network for ``num_sectors`` in 1..32 and a context mode."""
    return ModelConfig(grid=PolarGrid(), num_sectors=num_sectors, context=ContextMode(context))


CARTESIAN_DETECTION = DetectionHeadConfig(stratified_shared_norm=False, feature_undistortion=False,
                                          stratified_offset=False, rotation_invariant=False)
CARTESIAN_LOSS = LossConfig(box_weight=0.25)  # the paper's box weight for Cartesian pillars


def _cartesian(num_sectors: int, memory: MemoryMode) -> ModelConfig:
    return ModelConfig(grid=CartesianGrid(), num_sectors=num_sectors, context=ContextMode.NONE,
                       detection=CARTESIAN_DETECTION, loss=CARTESIAN_LOSS, memory=memory)


def cartesian_config(num_sectors: int = 1) -> ModelConfig:
    """Cartesian pillars (0.2 m, 512 x 512 for the full sweep, a wedge rectangle per sector):
    the same network without the polar head parts (plain conv + BN, no undistortion, CenterPoint
    targets), box weight 0.25."""
    return _cartesian(num_sectors, MemoryMode.NONE)


def han_config(num_sectors: int = 1) -> ModelConfig:
    """Han et al. on Cartesian pillars: an LSTM carried across the sectors of a sweep."""
    return _cartesian(num_sectors, MemoryMode.SECTOR_LSTM)


def strobe_config(num_sectors: int = 1) -> ModelConfig:
    """STROBE on Cartesian pillars: memory of the scene (previous sweep and the preceding
    sectors) fused before blocks 2 and 3. The paper feeds it one lidar sweep per cloud."""
    return _cartesian(num_sectors, MemoryMode.SWEEP_MEMORY)


def small_config(num_sectors: int = 1, context: ContextMode = ContextMode.BIDIRECTIONAL,
                 rows: int = 256, cols: int = 32) -> ModelConfig:
    """A narrow network on a coarse polar grid with the paper's structure, for tests and demos.

    ``rows`` must be divisible by 8 * 32 for every sector count; ``cols`` by 8 and by 4 * strata.
    """
    grid = PolarGrid(range_bounds=(0.3, 50.476), shape=(rows, cols))
    return ModelConfig(
        grid=grid, num_sectors=num_sectors, context=ContextMode(context),
        pillars=PillarConfig(channels=(8, 16)),
        backbone=BackboneConfig(layers=(2, 2, 2), channels=(16, 16, 24), upsample_channels=8),
        detection=DetectionHeadConfig(shared_channels=16, head_channels=8, num_strata=2,
                                      stratified_groups=4))


def narrow_config(num_sectors: int = 1,
                  context: ContextMode = ContextMode.BIDIRECTIONAL) -> ModelConfig:
    """The paper's polar grid (512 x 512 pillars) and structure with narrow layers: a network
    that two CPU cores train in about half an hour on the synthetic ``train`` preset and stream
    at about 50 ms a sector."""
    return replace(small_config(num_sectors, context, rows=512, cols=512),
                   pillars=PillarConfig(channels=(16, 32)),
                   backbone=BackboneConfig(layers=(2, 2, 2), channels=(32, 32, 64),
                                           upsample_channels=16),
                   detection=DetectionHeadConfig(shared_channels=32, head_channels=16,
                                                 num_strata=8, stratified_groups=8))


def small_cartesian_config(num_sectors: int = 1, memory: MemoryMode = MemoryMode.NONE,
                           cells: int = 64) -> ModelConfig:
    """The narrow network of :func:`small_config` on a coarse Cartesian grid (x, y in
    [-51.2, 51.2) with ``cells`` x ``cells`` pillars) with the Cartesian baselines' head, loss
    and ``memory``: the tests' versions of cartesian / han / strobe configs."""
    small = small_config()
    return ModelConfig(
        grid=CartesianGrid(shape=(cells, cells)), num_sectors=num_sectors,
        context=ContextMode.NONE, pillars=small.pillars, backbone=small.backbone,
        detection=replace(CARTESIAN_DETECTION, shared_channels=16, head_channels=8),
        loss=CARTESIAN_LOSS, memory=MemoryMode(memory),
        sector_lstm=SectorLSTMConfig(hidden_channels=12))
