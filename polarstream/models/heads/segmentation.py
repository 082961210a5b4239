"""Segmentation head (DESIGN.md §2.10): one 1x1 conv over [upsampled backbone, canvas]."""

from typing import Optional

import torch
import torch.nn.functional as F
from torch import nn

from polarstream.models.config import SegmentationHeadConfig
from polarstream.models.heads.segmentation_inference import InferenceSegmentationHead
from polarstream.nn.fold_chain import require_type
from polarstream.ops import Grid, PillarIndex


class SegmentationHead(nn.Module):
    """Logits ``[B, K, H, W]`` on the canvas grid from features at ``stride`` and the canvas.

    Equal to a 1x1 conv of ``cat(bilinear_upsample(features), canvas)``: the conv is applied to
    the backbone features before the upsampling (both are linear, so this is exact and upsamples
    K channels instead of Cin).
    """

    def __init__(self, feature_channels: int, canvas_channels: int, stride: int,
                 config: SegmentationHeadConfig):
        super().__init__()
        self.stride = stride
        self.num_classes = config.num_classes
        self.from_features = nn.Conv2d(feature_channels, config.num_classes, 1)
        self.from_canvas = nn.Conv2d(canvas_channels, config.num_classes, 1, bias=False)

    def forward(self, features: torch.Tensor, canvas: torch.Tensor) -> torch.Tensor:
        coarse = self.from_features(features)
        upsampled = F.interpolate(coarse, size=canvas.shape[2:], mode="bilinear",
                                  align_corners=False)
        return upsampled + self.from_canvas(canvas)

    def inference_form(self, memory_format: torch.memory_format,
                       output_dtype: torch.dtype) -> InferenceSegmentationHead:
        """This head with its convs laid out in ``memory_format`` and logits in
        ``output_dtype``; raises ``TypeError`` for a subclass, which it does not cover."""
        require_type(self, SegmentationHead, "segmentation_head")
        return InferenceSegmentationHead(self, output_dtype, memory_format)


def point_cells(points: torch.Tensor, index: PillarIndex, grid: Grid,
                subset: Optional[torch.Tensor] = None) -> torch.Tensor:
    """``[N, 2]`` int64 (row, col) of each point's pillar; points outside take the clamped cell.
    ``subset [M]`` int64 (rows of ``points``): the cells of those points only, ``[M, 2]``.

    Non-finite coordinates are read as 0 (the cell nearest the sensor origin's position).
    """
    inverse = index.inverse
    if subset is not None:
        points, inverse = points.index_select(0, subset), inverse.index_select(0, subset)
    rows, cols = grid.shape
    xy = torch.nan_to_num(points[:, :2].double(), nan=0.0, posinf=0.0, neginf=0.0)
    if grid.polar:
        dr, dtheta = grid.cell_size
        u = (torch.atan2(xy[:, 1], xy[:, 0]) - grid.azimuth_offset - grid.azimuth_bounds[0]) / dtheta
        v = (torch.hypot(xy[:, 0], xy[:, 1]) - grid.range_bounds[0]) / dr
    else:
        dx, dy = grid.cell_size
        u = (xy[:, 1] - grid.y_bounds[0]) / dy
        v = (xy[:, 0] - grid.x_bounds[0]) / dx
    cells = torch.stack((u.floor().clamp(0, rows - 1), v.floor().clamp(0, cols - 1)), 1).long()
    if index.coords.shape[0] == 0:  # no point inside the grid: every point takes its clamped cell
        return cells
    pillar_cells = index.coords.index_select(0, inverse.clamp(min=0))[:, 1:].long()
    return torch.where((inverse >= 0).unsqueeze(1), pillar_cells, cells)


def point_logits(seg_logits: torch.Tensor, cells: torch.Tensor,
                 batch: torch.Tensor = None) -> torch.Tensor:
    """``[N, K]`` logits of each point's cell from ``seg_logits [B, K, H, W]``."""
    b = torch.zeros_like(cells[:, 0]) if batch is None else batch.long()
    return seg_logits[b, :, cells[:, 0], cells[:, 1]]
