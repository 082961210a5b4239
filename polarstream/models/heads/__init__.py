"""Detection and segmentation heads, their targets and losses."""

from polarstream.models.heads.detection import DetectionHead
from polarstream.models.heads.detection_maps import DetectionMaps
from polarstream.models.heads.segmentation import SegmentationHead, point_cells

__all__ = ["DetectionHead", "DetectionMaps", "SegmentationHead", "point_cells"]
