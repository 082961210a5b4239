"""Decoding of the head maps into boxes, sweep-level NMS and panoptic fusion."""

from polarstream.models.postprocess.decode import Detections, decode_detections
from polarstream.models.postprocess.panoptic import PanopticFusionTable, panoptic_ids
from polarstream.models.postprocess.sweep_nms import BoundedSweepDetections, SweepDetections

__all__ = ["BoundedSweepDetections", "Detections", "PanopticFusionTable", "SweepDetections", "decode_detections",
           "panoptic_ids"]
