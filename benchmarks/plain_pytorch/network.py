"""One lidar stream through the plain-op network: sectors in, maps, boxes and labels out."""

from typing import NamedTuple, Optional

import numpy as np
import torch

from plain_pytorch.decode import plain_decode_detections
from plain_pytorch.heads import PlainDetectionHead, plain_segmentation
from plain_pytorch.nms import PlainSweepNMS
from plain_pytorch.padding import PlainStreamContext
from plain_pytorch.pillars import plain_pillarize
from polarstream.data.sectors import rotate_xy, sector_angle
from polarstream.models import PolarStreamModel
from polarstream.models.geometry import grid_at_stride
from polarstream.models.heads import DetectionMaps
from polarstream.models.postprocess import Detections
from polarstream.streaming.runtime import ego_motion
from polarstream.streaming.timing import SectorTiming, StageTimer


class PlainSectorOutput(NamedTuple):
    """One sector: canvas ``[1, C, H, W]``, backbone features ``[1, 3 up, H/4, W/4]``, head maps,
    segmentation logits ``[1, 16, H, W]``, the boxes this sector added (sweep frame, CPU),
    labels ``[N]`` in 1..16 of its points (CPU) and the per-stage timing."""

    canvas: torch.Tensor
    features: torch.Tensor
    detection: DetectionMaps
    segmentation: torch.Tensor
    added: Detections
    labels: torch.Tensor
    timing: SectorTiming


class PlainPolarStream:
    """The sector-by-sector inference of ``model`` (its weights, eval mode) with plain ops.

    The backbone is ``model``'s own module: its convs, norms and ReLUs are plain PyTorch, and
    its context padding comes from :class:`~plain_pytorch.padding.PlainStreamContext`.
    Keeps the same stream state as :class:`~polarstream.streaming.StreamingRuntime`: the context
    padding state, the boxes kept so far in the sweep and the previous sweep's pose.
    """

    def __init__(self, model: PolarStreamModel):
        self.model = model.eval()
        config = self.config = model.config
        self.device = next(model.parameters()).device
        self.dtype = next(model.parameters()).dtype
        self.num_sectors = config.num_sectors
        self.sector_grid = config.sector_grid
        self.head_grid = grid_at_stride(self.sector_grid, config.head_stride)
        self.context = PlainStreamContext(config.context, config.grid, config.num_sectors,
                                          model.backbone.conv_strides)
        self.detection_head = PlainDetectionHead(model.detection_head)
        self.nms = PlainSweepNMS(config.postprocess)
        self.timer = StageTimer(self.device, config.num_sectors)
        self.context.reset()
        self.previous_pose: Optional[np.ndarray] = None
        self.pose: Optional[np.ndarray] = None
        self.ego: Optional[torch.Tensor] = None

    @torch.no_grad()
    def process_sector(self, points, sector: int, ego_pose) -> PlainSectorOutput:
        """``points [N, 5]`` (x, y, z, intensity, time_lag, sweep frame) of sector ``sector``;
        ``ego_pose [4, 4]`` world_from_lidar of the sweep."""
        if self.pose is None:
            self.pose = np.asarray(ego_pose, dtype=np.float64)
            if self.previous_pose is not None:
                self.ego = ego_motion(self.previous_pose, self.pose).to(self.device)
        self.timer.start()
        angle = sector_angle(sector, self.num_sectors)
        points = torch.as_tensor(points).to(self.device, self.dtype)
        canonical = torch.cat((rotate_xy(points[:, :2], -angle), points[:, 2:]), 1)
        pillars = plain_pillarize(canonical, self.sector_grid, self.model.pillar_net)
        self.timer.mark()
        self.context.begin_sector(sector, self.ego)
        features = self.model.backbone(pillars.canvas, self.context)
        self.timer.mark()
        maps = self.detection_head(features)
        seg_logits = plain_segmentation(features, pillars.canvas, self.model.segmentation_head)
        self.timer.mark()
        candidates = plain_decode_detections(maps, self.head_grid, self.config.postprocess,
                                             self.config.detection.rotation_invariant)[0]
        added = self.nms.update(candidates.rotated(angle))
        cells = pillars.cells
        labels = seg_logits[0, :, cells[:, 0], cells[:, 1]].argmax(0) + 1
        labels, added = labels.cpu(), Detections(*(t.cpu() for t in added))
        self.timer.mark()
        return PlainSectorOutput(pillars.canvas, features, maps, seg_logits, added, labels,
                                 self.timer.finish())

    def kept(self) -> Detections:
        """The boxes kept so far in this sweep, in rank order."""
        return self.nms.kept

    def end_sweep(self) -> Detections:
        """The sweep's boxes; the sweep's state becomes the previous sweep's."""
        kept = self.nms.kept
        self.nms.reset()
        self.context.end_sweep()
        self.previous_pose, self.pose, self.ego = self.pose, None, None
        return kept
