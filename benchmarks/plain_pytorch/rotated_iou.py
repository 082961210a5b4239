"""Exact IoU of rotated BEV boxes in plain torch, vectorised over box pairs.

The overlap of two convex quadrilaterals is the convex polygon whose vertices are the corners of
each box inside the other and the crossings of their edges; its area follows from the vertices
sorted by angle around their mean (shoelace formula).
"""

import torch


def _bev(boxes: torch.Tensor) -> torch.Tensor:
    """``[P, 5]`` (x, y, l, w, yaw) of ``[P, 7]`` (x, y, z, l, w, h, yaw) boxes."""
    return boxes[:, [0, 1, 3, 4, 6]]


def _corners(bev: torch.Tensor) -> torch.Tensor:
    """``[P, 4, 2]`` counter-clockwise corners of (x, y, l, w, yaw) boxes."""
    along = bev.new_tensor([0.5, -0.5, -0.5, 0.5]) * bev[:, 2:3]
    across = bev.new_tensor([0.5, 0.5, -0.5, -0.5]) * bev[:, 3:4]
    c, s = torch.cos(bev[:, 4:5]), torch.sin(bev[:, 4:5])
    return torch.stack((bev[:, 0:1] + c * along - s * across,
                        bev[:, 1:2] + s * along + c * across), -1)


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _inside(points: torch.Tensor, quads: torch.Tensor) -> torch.Tensor:
    """``[P, K]``: points ``[P, K, 2]`` lie in (or on) the CCW quads ``[P, 4, 2]``."""
    edges = torch.roll(quads, -1, 1) - quads                           # [P, 4, 2]
    rel = points.unsqueeze(2) - quads.unsqueeze(1)                      # [P, K, 4, 2]
    tolerance = 1e-6 * edges.norm(dim=-1).unsqueeze(1)
    return (_cross(edges.unsqueeze(1), rel) >= -tolerance).all(-1)


def _intersection_area(qa: torch.Tensor, qb: torch.Tensor) -> torch.Tensor:
    """``[P]`` areas of the intersections of the CCW convex quads ``qa``, ``qb`` ``[P, 4, 2]``."""
    p = qa.shape[0]
    ea, eb = torch.roll(qa, -1, 1) - qa, torch.roll(qb, -1, 1) - qb
    # Edge i of a: qa_i + t ea_i; edge j of b: qb_j + u eb_j.
    ea_, eb_ = ea.unsqueeze(2), eb.unsqueeze(1)                         # [P, 4, 1, 2], [P, 1, 4, 2]
    d = qb.unsqueeze(1) - qa.unsqueeze(2)                               # [P, 4, 4, 2]
    denom = _cross(ea_, eb_)
    parallel = denom.abs() <= 1e-9 * ea_.norm(dim=-1) * eb_.norm(dim=-1)
    safe = torch.where(parallel, torch.ones_like(denom), denom)
    t, u = _cross(d, eb_) / safe, _cross(d, ea_) / safe
    crosses = ~parallel & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    crossings = (qa.unsqueeze(2) + t.unsqueeze(-1) * ea_).reshape(p, 16, 2)
    vertices = torch.cat((qa, qb, crossings), 1)                        # [P, 24, 2]
    valid = torch.cat((_inside(qa, qb), _inside(qb, qa), crosses.reshape(p, 16)), 1)
    count = valid.sum(1)
    weights = valid.to(vertices.dtype) / count.clamp(min=1).unsqueeze(1)
    centre = (vertices * weights.unsqueeze(-1)).sum(1, keepdim=True)
    rel = vertices - centre
    angle = torch.where(valid, torch.atan2(rel[..., 1], rel[..., 0]),
                        torch.full_like(rel[..., 0], float("inf")))
    order = angle.argsort(1)
    ordered = torch.gather(rel, 1, order.unsqueeze(-1).expand(-1, -1, 2))
    last = torch.gather(ordered, 1, (count - 1).clamp(min=0).view(p, 1, 1).expand(-1, 1, 2))
    padding = torch.arange(24, device=qa.device).unsqueeze(0) >= count.unsqueeze(1)
    ordered = torch.where(padding.unsqueeze(-1), last, ordered)
    area = 0.5 * _cross(ordered, torch.roll(ordered, -1, 1)).sum(1)
    return torch.where(count >= 3, area.abs(), torch.zeros_like(area))


def paired_iou(boxes1: torch.Tensor, boxes2: torch.Tensor) -> torch.Tensor:
    """``[P]`` IoU of ``boxes1[i]`` and ``boxes2[i]`` (``[P, 7]`` each); invalid boxes (non-finite
    or non-positive l, w) overlap nothing."""
    a, b = _bev(boxes1), _bev(boxes2)
    origin = a[:, :2].clone()
    a = torch.cat((a[:, :2] - origin, a[:, 2:]), 1)
    b = torch.cat((b[:, :2] - origin, b[:, 2:]), 1)
    valid = (torch.isfinite(a).all(1) & torch.isfinite(b).all(1)
             & (a[:, 2] > 0) & (a[:, 3] > 0) & (b[:, 2] > 0) & (b[:, 3] > 0))
    area_a, area_b = a[:, 2] * a[:, 3], b[:, 2] * b[:, 3]
    inter = torch.minimum(_intersection_area(_corners(a), _corners(b)),
                          torch.minimum(area_a, area_b))
    union = area_a + area_b - inter
    iou = inter / torch.where(union > 0, union, torch.ones_like(union))
    return torch.where(valid & (union > 0), iou.clamp(0, 1), torch.zeros_like(iou))
