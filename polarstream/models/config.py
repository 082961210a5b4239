"""Typed configuration of the PolarStream network: one dataclass per stage, plus presets.

``paper_config(num_sectors, context)`` is the network of the paper (DESIGN.md §2) for any sector
count and context mode; ``cartesian_config()`` is the Cartesian-pillar full-sweep baseline.
Checkpoints store ``ModelConfig.to_dict()``; ``ModelConfig.from_dict`` rebuilds it.
"""

import enum
from dataclasses import asdict, dataclass, field, replace
from typing import Dict, Tuple

from polarstream.data.sectors import SECTOR_COUNTS
from polarstream.ops.grids import CartesianGrid, Grid, PolarGrid


class ContextMode(str, enum.Enum):
    """Azimuth padding of every backbone 3x3 conv of a sector (DESIGN.md §3)."""

    NONE = "none"                    # zero padding
    TRAILING = "trailing"            # CPx1: preceding sector of the current sweep
    BIDIRECTIONAL = "bidirectional"  # CPx2: CPx1 + following sector of the previous sweep


class NormMode(str, enum.Enum):
    """Statistics of the range-stratified norms of the detection head (DESIGN.md §4)."""

    BATCH = "batch"  # per (stratum, channel) over the batch, with running statistics
    GROUP = "group"  # per sample and (stratum, channel group)


class NMSMode(str, enum.Enum):
    """How the stateful NMS treats the boxes kept by earlier sectors (DESIGN.md §5)."""

    UNION = "union"
    FIXED = "fixed"


class PanopticFusion(str, enum.Enum):
    """Which boxes give instance ids to thing points (DESIGN.md §2.12)."""

    GLOBAL = "global"      # every box of the sweep, at the end of the sweep
    STATEFUL = "stateful"  # the boxes kept so far, sector by sector


@dataclass(frozen=True)
class PillarConfig:
    """Pillar feature net: Linear(16->c0)+BN+ReLU, max, concat, Linear(2*c0->c1)+BN+ReLU, max."""

    channels: Tuple[int, int] = (32, 128)
    norm_eps: float = 1e-3
    norm_momentum: float = 0.01


@dataclass(frozen=True)
class BackboneConfig:
    """PointPillars RPN: blocks of ``layers[b]`` 3x3 convs (the first with stride 2)."""

    layers: Tuple[int, ...] = (4, 6, 6)
    channels: Tuple[int, ...] = (128, 128, 256)
    upsample_channels: int = 128  # per block, concatenated at stride 4
    norm_eps: float = 1e-3
    norm_momentum: float = 0.01


@dataclass(frozen=True)
class DetectionHeadConfig:
    """CenterPoint-style single-group head at stride 4 (DESIGN.md §2.8, §4)."""

    num_classes: int = 10
    shared_channels: int = 64
    head_channels: int = 64
    num_strata: int = 8
    stratified_norm: NormMode = NormMode.BATCH
    stratified_groups: int = 32          # channel groups of NormMode.GROUP
    feature_undistortion: bool = True
    stratified_offset: bool = True       # range-stratified conv + norm on the offset branch
    rotation_invariant: bool = True      # yaw and velocity relative to the centre's azimuth
    heatmap_prior: float = 0.1           # initial sigmoid of the heat map

    def __post_init__(self):
        object.__setattr__(self, "stratified_norm", NormMode(self.stratified_norm))


@dataclass(frozen=True)
class SegmentationHeadConfig:
    """1x1 conv over [upsampled backbone, canvas] -> 16 challenge classes (labels 1..16)."""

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
    """The whole network. ``grid`` is the full-sweep grid; a sector uses ``grid.sector(n)``."""

    grid: Grid = field(default_factory=PolarGrid)
    num_sectors: int = 1
    context: ContextMode = ContextMode.BIDIRECTIONAL
    pillars: PillarConfig = field(default_factory=PillarConfig)
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    detection: DetectionHeadConfig = field(default_factory=DetectionHeadConfig)
    segmentation: SegmentationHeadConfig = field(default_factory=SegmentationHeadConfig)
    postprocess: PostprocessConfig = field(default_factory=PostprocessConfig)
    loss: LossConfig = field(default_factory=LossConfig)

    def __post_init__(self):
        object.__setattr__(self, "context", ContextMode(self.context))
        if self.num_sectors not in SECTOR_COUNTS:
            raise ValueError(f"num_sectors must be one of {SECTOR_COUNTS}, got {self.num_sectors}")
        rows, cols = self.grid.shape
        stride = self.head_stride * 2  # the deepest block (stride 8) must split evenly
        if rows % (self.num_sectors * stride) or cols % stride:
            raise ValueError(f"grid {self.grid.shape} must be divisible by 8 * num_sectors rows and "
                             f"8 columns for {self.num_sectors} sectors")
        if (cols // self.head_stride) % self.detection.num_strata:
            raise ValueError(f"{cols // self.head_stride} head columns are not divisible by "
                             f"num_strata={self.detection.num_strata}")
        if not self.grid.polar and (self.num_sectors != 1 or self.context != ContextMode.NONE):
            raise ValueError("Cartesian grids are full-sweep only: num_sectors=1, context='none'")
        if len(self.backbone.layers) != 3 or len(self.backbone.channels) != 3:
            raise ValueError("the backbone has exactly three blocks")

    @property
    def head_stride(self) -> int:
        """Stride of the backbone output and of the head maps."""
        return 4

    @property
    def sector_grid(self) -> Grid:
        """Grid of one sector in the canonical frame (the full grid when n = 1)."""
        return self.grid.sector(self.num_sectors) if self.grid.polar else self.grid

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
            loss=LossConfig(**_tuples(data["loss"])))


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


def cartesian_config() -> ModelConfig:
    """Cartesian-pillar full-sweep baseline: same network, no polar head parts."""
    return ModelConfig(grid=CartesianGrid(), num_sectors=1, context=ContextMode.NONE,
                       detection=DetectionHeadConfig(feature_undistortion=False,
                                                     stratified_offset=False,
                                                     rotation_invariant=False))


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
