"""Head maps -> scored candidate boxes in the canonical sector frame, then the sweep frame."""

import math
from typing import List, NamedTuple, Optional

import torch

from polarstream import ops
from polarstream.data.sectors import rotate_xy_by
from polarstream.models.config import PostprocessConfig
from polarstream.models.geometry import cell_centres
from polarstream.models.heads.detection_maps import DetectionMaps
from polarstream.ops import Grid


class Detections(NamedTuple):
    """K boxes of one sample: boxes [K, 7] (x, y, z, l, w, h, yaw), velocities [K, 2],
    scores [K], labels [K] int64 (indices into DETECTION_CLASSES)."""

    boxes: torch.Tensor
    velocities: torch.Tensor
    scores: torch.Tensor
    labels: torch.Tensor

    def rotated(self, angle: float) -> "Detections":
        """The same boxes in a frame rotated by ``-angle`` (boxes turn by ``+angle``)."""
        return self.rotated_by(math.cos(angle), math.sin(angle), angle)

    def rotated_by(self, cos, sin, angle) -> "Detections":
        """:meth:`rotated` with the angle, its cosine and sine given: Python floats, or, for
        float32 / float64 boxes, 0-dim tensors of their dtype (from a device table: nothing is
        read back), which give the same bits as the floats they hold."""
        boxes = self.boxes.clone()
        boxes[:, :2] = rotate_xy_by(self.boxes[:, :2], cos, sin)
        boxes[:, 6] = torch.remainder(self.boxes[:, 6] + angle + torch.pi, 2 * torch.pi) - torch.pi
        return Detections(boxes, rotate_xy_by(self.velocities, cos, sin), self.scores,
                          self.labels)

    def select(self, index: torch.Tensor) -> "Detections":
        return Detections(*(t.index_select(0, index) for t in self))


def decode_detections(maps: DetectionMaps, head_grid: Grid, config: PostprocessConfig,
                      rotation_invariant: bool) -> List[Detections]:
    """Per sample, the top ``config.top_k`` cells with sigmoid score > ``score_threshold``.

    Centre = cell centre + offset; yaw = atan2(sin, cos) (+ azimuth of the centre when
    ``rotation_invariant``), velocity likewise rotated; sizes from (log w, log l, log h). The
    cells come from :func:`~polarstream.ops.heatmap_top_k`, the boxes from
    :func:`~polarstream.ops.decode_boxes`.
    """
    top_scores, top_index = _top_cells(maps, config)
    out = []
    for b in range(maps.heatmap.shape[0]):
        keep = top_scores[b] > config.score_threshold
        out.append(_decode_cells(maps, b, top_scores[b][keep], top_index[b][keep], head_grid,
                                 rotation_invariant))
    return out


def decode_top_k(maps: DetectionMaps, head_grid: Grid, config: PostprocessConfig,
                 rotation_invariant: bool, centres: Optional[torch.Tensor] = None,
                 frame: Optional[torch.Tensor] = None) -> Detections:
    """The top ``min(config.top_k, cells)`` cells of a batch of one, decoded as
    :func:`decode_detections` decodes them but without the score threshold: a fixed number of
    candidates (what an exported sector returns; the caller applies the threshold).
    ``centres`` is ``centre_table(head_grid)`` on the maps' device, to reuse it (else computed).
    ``frame [3]`` (cos, sin, angle) on the maps' device turns the boxes as
    ``Detections.rotated_by(cos, sin, angle)`` does, in the same launch."""
    top_scores, top_index = _top_cells(maps, config)
    return _decode_cells(maps, 0, top_scores[0], top_index[0], head_grid, rotation_invariant,
                         centres, frame)


def centre_table(grid: Grid, device=None) -> torch.Tensor:
    """``[rows * cols, 2]`` float64: the (x, y) cell centres of ``grid`` by flat cell index (what
    the decoding adds the offsets to, rounded to the maps' dtype)."""
    centres = cell_centres(grid, torch.float64, device)
    return torch.stack((centres.x.reshape(-1), centres.y.reshape(-1)), 1)


def _top_cells(maps: DetectionMaps, config: PostprocessConfig):
    """``(scores [B, k], flat index [B, k])`` of the k best (class, cell) pairs per sample."""
    entries = maps.heatmap[0].numel()
    return ops.heatmap_top_k(maps.heatmap, min(config.top_k, entries))


def _decode_cells(maps: DetectionMaps, b: int, scores: torch.Tensor, flat: torch.Tensor,
                  head_grid: Grid, rotation_invariant: bool,
                  centres: Optional[torch.Tensor] = None,
                  frame: Optional[torch.Tensor] = None) -> Detections:
    """Boxes of sample ``b`` at the flat (class, cell) indices ``flat [K]`` with ``scores [K]``
    (:func:`~polarstream.ops.decode_boxes`, turned into the frame ``frame`` when given)."""
    if centres is None:
        centres = centre_table(head_grid, maps.offset.device)
    decoded = ops.decode_boxes(flat, maps.offset, maps.height, maps.size, maps.rotation,
                               maps.velocity, centres, num_classes=maps.heatmap.shape[1],
                               sample=b, rotation_invariant=rotation_invariant, frame=frame,
                               check=False)
    return Detections(decoded.boxes, decoded.velocities, scores, decoded.labels)
