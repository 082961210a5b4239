"""Panoptic fusion (DESIGN.md §2.12): thing points take the id of the nearest same-class box."""

from typing import NamedTuple

import torch

from polarstream.data.classes import DETECTION_CLASSES, category_mapper, seg_class_names
from polarstream.models.postprocess.decode import Detections

CHUNK = 65536  # points per distance block


class PanopticFusionTable(NamedTuple):
    """seg class (0..16) -> detection class (-1 for stuff and ignore), ``[17]`` int64."""

    seg_to_detection: torch.Tensor

    @staticmethod
    def from_devkit() -> "PanopticFusionTable":
        """Things are the challenge classes whose devkit name is a detection class name."""
        names = seg_class_names(category_mapper())
        table = torch.full((max(names) + 1,), -1, dtype=torch.long)
        for index, name in names.items():
            if name in DETECTION_CLASSES:
                table[index] = DETECTION_CLASSES.index(name)
        return PanopticFusionTable(table)


def panoptic_ids(xy: torch.Tensor, semantic: torch.Tensor, boxes: Detections,
                 box_ids: torch.Tensor, table: PanopticFusionTable,
                 score_threshold: float) -> torch.Tensor:
    """Panoptic labels ``[N]`` int64 = semantic * 1000 + instance of points ``xy [N, 2]``.

    ``semantic [N]`` holds 0..16. A thing point gets ``box_ids[k]`` (1..999) of the nearest box
    (BEV centre distance) of its class with score > ``score_threshold``; instance 0 when there is
    none, and for stuff points.
    """
    seg_to_det = table.seg_to_detection.to(semantic.device)
    point_class = seg_to_det[semantic]
    usable = boxes.scores > score_threshold
    centres, labels, ids = boxes.boxes[usable, :2], boxes.labels[usable], box_ids[usable]
    instance = torch.zeros_like(semantic)
    # Class by class: only the points of a class with boxes, against that class's boxes (in
    # their order, so ties go to the same box as over all boxes with the others masked).
    # (On a GPU this reads back the classes present and each one's point and box indices.)
    for label in labels.unique().tolist():
        points = (point_class == label).nonzero().squeeze(1)
        of_class = (labels == label).nonzero().squeeze(1)
        class_centres, class_ids = centres[of_class], ids[of_class]
        for start in range(0, points.shape[0], CHUNK):
            part = points[start:start + CHUNK]
            nearest, which = torch.cdist(xy[part].to(centres.dtype), class_centres).min(dim=1)
            instance[part] = torch.where(torch.isfinite(nearest), class_ids[which],
                                         torch.zeros_like(which))
    return semantic * 1000 + instance
