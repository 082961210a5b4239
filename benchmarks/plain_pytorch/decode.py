"""Decoding of the head maps with plain ops: sigmoid, top-k, threshold and the box arithmetic in
torch operations (what polarstream's ``decode_detections`` does with its native ops)."""

import torch

from polarstream.models.config import PostprocessConfig
from polarstream.models.heads import DetectionMaps
from polarstream.models.postprocess import Detections
from polarstream.models.postprocess.decode import centre_table
from polarstream.ops import Grid


def plain_top_cells(heatmap: torch.Tensor, k: int):
    """(scores [B, k], flat index [B, k]): the k best sigmoid scores of each sample."""
    return torch.sigmoid(heatmap).reshape(heatmap.shape[0], -1).topk(k, dim=1)


def plain_decode_cells(maps: DetectionMaps, b: int, flat: torch.Tensor, centres: torch.Tensor,
                       rotation_invariant: bool):
    """(boxes [K, 7], velocities [K, 2], labels [K]) of sample ``b``'s cells ``flat [K]``
    (``maps``: the regression maps are read, the heat map is not)."""
    _, _, rows, cols = maps.offset.shape
    labels, cell = flat // (rows * cols), flat % (rows * cols)

    def at(t: torch.Tensor) -> torch.Tensor:
        return t[b].reshape(t.shape[1], -1)[:, cell].transpose(0, 1)

    offset, height, size = at(maps.offset), at(maps.height), at(maps.size)
    rotation, velocity = at(maps.rotation), at(maps.velocity)
    centre = centres[cell].to(offset.dtype)
    x, y = centre[:, 0] + offset[:, 0], centre[:, 1] + offset[:, 1]
    yaw = torch.atan2(rotation[:, 0], rotation[:, 1])
    if rotation_invariant:
        azimuth = torch.atan2(y, x)
        yaw = yaw + azimuth
        cos, sin = torch.cos(azimuth), torch.sin(azimuth)
        velocity = torch.stack((cos * velocity[:, 0] - sin * velocity[:, 1],
                                sin * velocity[:, 0] + cos * velocity[:, 1]), 1)
    yaw = torch.remainder(yaw + torch.pi, 2 * torch.pi) - torch.pi
    dims = torch.exp(size.clamp(max=6.0))
    boxes = torch.stack((x, y, height[:, 0], dims[:, 1], dims[:, 0], dims[:, 2], yaw), 1)
    return boxes, velocity, labels


def plain_decode_detections(maps: DetectionMaps, head_grid: Grid, config: PostprocessConfig,
                            rotation_invariant: bool):
    """Per sample, the top ``config.top_k`` cells with score > ``score_threshold``, decoded."""
    centres = centre_table(head_grid, maps.offset.device)
    scores, index = plain_top_cells(maps.heatmap, min(config.top_k, maps.heatmap[0].numel()))
    out = []
    for b in range(maps.heatmap.shape[0]):
        keep = scores[b] > config.score_threshold
        boxes, velocities, labels = plain_decode_cells(maps, b, index[b][keep], centres,
                                                       rotation_invariant)
        out.append(Detections(boxes, velocities, scores[b][keep], labels))
    return out
