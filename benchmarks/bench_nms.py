"""Benchmark of one stateful NMS update: N new candidates against K kept boxes (union mode).

Candidates mimic a detection head's top-N: clusters of 10 jittered boxes around N / 10 objects in
one sector; the K kept boxes lie in the previous sector and overlap its boundary. Paths:
  ours_update  StatefulNMS.update (the op plus the state gathers)
  ours_op      the stateful_nms op alone
  ours_bounded BoundedStatefulNMS.step_into, the static mode's update (fixed buffers of
               --capacity rows holding the K kept boxes, nothing read back): its cost should
               follow K and N, not the capacity
  ours_bounded_graph  the same update replayed from a CUDA graph (CUDA only): its device time,
               what the captured sector step pays for it
  torch        vectorised pure-PyTorch IoU (hull of corners-inside + edge crossings, on the
               device, pairs pre-filtered by circumscribed circles) + greedy scan of the boolean
               suppression matrix copied to the host once
  authors      the released code's protocol: concatenate kept + new, loop over classes in Python
               and run NMS (ours) on each class of the union
  reference    the NumPy reference of the tests (float64 IoU + greedy loop); only up to 1500 boxes
Every path's kept set is checked against ours. Goals on an H100: one update <= 0.1 ms for
N = 1000, K = 500, and >= 10x faster than the best pure-PyTorch path.

Usage: python benchmarks/bench_nms.py [--device cuda] [--candidates 1000 5000] [--kept 0 500]
       [--classes 1 10] [--threshold 0.1] [--capacity 2656] [--repeats 50]
"""

import argparse
import math
import os
import sys

import numpy as np
import torch

from common import cuda_graph, device_name, measure, print_table, write_json
from polarstream.ops import BoundedStatefulNMS, StatefulNMS, nms_bev, stateful_nms

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
import box_reference  # noqa: E402

SECTOR = 2 * math.pi / 8


def cluster_boxes(rng, n, theta_low, theta_high, classes):
    """n boxes (x, y, l, w, yaw), scores and labels in clusters of 10 around n / 10 objects."""
    objects = max(n // 10, 1)
    r = rng.uniform(3, 50, objects)
    theta = rng.uniform(theta_low, theta_high, objects)
    size = np.exp(rng.uniform(np.log(0.5), np.log(8), (objects, 2)))
    yaw = rng.uniform(-math.pi, math.pi, objects)
    pick = rng.integers(0, objects, n)
    boxes = np.stack([r[pick] * np.cos(theta[pick]) + rng.normal(0, 0.3, n),
                      r[pick] * np.sin(theta[pick]) + rng.normal(0, 0.3, n),
                      size[pick, 0] * rng.uniform(0.9, 1.1, n), size[pick, 1] * rng.uniform(0.9, 1.1, n),
                      yaw[pick] + rng.normal(0, 0.1, n)], axis=1)
    labels = rng.integers(0, classes, objects)[pick]
    return (torch.from_numpy(boxes).float(), torch.from_numpy(rng.uniform(0.1, 1, n)).float(),
            torch.from_numpy(labels))


def torch_iou_pairs(a, b):
    """IoU of aligned pairs of [P, 5] boxes, vectorised pure PyTorch (fp32)."""
    def corners(x):
        c, s = torch.cos(x[:, 4]), torch.sin(x[:, 4])
        u = torch.tensor([1.0, -1, -1, 1], device=x.device) * x[:, 2:3] / 2
        v = torch.tensor([1.0, 1, -1, -1], device=x.device) * x[:, 3:4] / 2
        return torch.stack([x[:, :1] + c[:, None] * u - s[:, None] * v,
                            x[:, 1:2] + s[:, None] * u + c[:, None] * v], -1)

    origin = torch.cat((a[:, :2], torch.zeros_like(a[:, 2:])), 1)
    qa, qb = corners(a - origin), corners(b - origin)

    def inside(points, quads):
        edge = quads.roll(-1, 1) - quads
        rel = points[:, :, None] - quads[:, None]
        cross = edge[:, None, :, 0] * rel[..., 1] - edge[:, None, :, 1] * rel[..., 0]
        return (cross >= -1e-6).all(-1)

    ra, rb = qa.roll(-1, 1) - qa, qb.roll(-1, 1) - qb
    denom = ra[:, :, None, 0] * rb[:, None, :, 1] - ra[:, :, None, 1] * rb[:, None, :, 0]
    d = qb[:, None] - qa[:, :, None]
    safe = torch.where(denom.abs() > 1e-12, denom, torch.ones_like(denom))
    t = (d[..., 0] * rb[:, None, :, 1] - d[..., 1] * rb[:, None, :, 0]) / safe
    u = (d[..., 0] * ra[:, :, None, 1] - d[..., 1] * ra[:, :, None, 0]) / safe
    hit = (denom.abs() > 1e-12) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    crossings = (qa[:, :, None] + t[..., None] * ra[:, :, None]).flatten(1, 2)
    points = torch.cat((qa, qb, crossings), 1)
    valid = torch.cat((inside(qa, qb), inside(qb, qa), hit.flatten(1)), 1)
    count = valid.sum(1)
    centre = (points * valid[..., None]).sum(1, keepdim=True) / count.clamp(min=1)[:, None, None]
    angle = torch.atan2(points[..., 1] - centre[..., 1], points[..., 0] - centre[..., 0])
    order = torch.where(valid, angle, torch.full_like(angle, 10.0)).argsort(1)
    ordered = points.gather(1, order[..., None].expand(-1, -1, 2))
    last = ordered.gather(1, (count - 1).clamp(min=0)[:, None, None].expand(-1, 1, 2))
    ordered = torch.where((torch.arange(points.shape[1], device=a.device) >= count[:, None])[..., None],
                          last, ordered)
    nxt = ordered.roll(-1, 1)
    inter = 0.5 * (ordered[..., 0] * nxt[..., 1] - nxt[..., 0] * ordered[..., 1]).sum(1).abs()
    inter = torch.where(count >= 3, inter, torch.zeros_like(inter))
    union = a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - inter
    return torch.where(union > 0, inter / union, torch.zeros_like(inter))


def torch_nms(boxes, scores, threshold, labels=None):
    """Greedy NMS in pure PyTorch: stable sort, device IoU of the near pairs, host greedy scan."""
    order = torch.sort(scores, descending=True, stable=True).indices
    b = boxes[order]
    reach = torch.hypot(b[:, 2], b[:, 3]) / 2
    near = torch.cdist(b[:, :2], b[:, :2]) <= reach[:, None] + reach[None]
    near = torch.triu(near, diagonal=1)
    if labels is not None:
        lab = labels[order]
        near &= lab[:, None] == lab[None]
    i, j = torch.nonzero(near, as_tuple=True)
    suppress = torch.zeros_like(near)
    suppress[i, j] = torch_iou_pairs(b[i], b[j]) > threshold
    rows = suppress.cpu().numpy()
    removed = np.zeros(len(order), dtype=bool)
    keep = []
    for r in range(len(order)):
        if not removed[r]:
            keep.append(r)
            removed |= rows[r]
    return order[torch.tensor(keep, dtype=torch.long, device=boxes.device)]


def union_paths(kept, new, threshold, per_class, cap):
    (kb, ks, kl), (nb, ns, nl) = kept, new
    nms = StatefulNMS(threshold, per_class=per_class, mode="union", max_boxes_per_sector=None)

    def ours_update():
        nms.boxes, nms.scores, nms.labels = kb, ks, kl
        nms.ids = torch.arange(len(kb), device=kb.device)
        nms.num_sectors, nms.num_candidates = 0, len(kb)
        nms.max_boxes_per_sector = cap
        nms.update(nb, ns, nl)
        return nms.ids  # state ids are 0..K-1 and new ids K + index: positions in the union

    def ours_op():
        return stateful_nms(kb, ks, kl if per_class else None, nb, ns, nl if per_class else None,
                            threshold, "union", cap).keep

    def union():
        return torch.cat((kb, nb)), torch.cat((ks, ns)), torch.cat((kl, nl))

    def torch_path():
        b, s, l = union()
        return torch_nms(b, s, threshold, l if per_class else None)[:cap]

    def authors():
        b, s, l = union()
        if not per_class:
            return nms_bev(b, s, threshold)[:cap]
        keep = [torch.nonzero(l == c).flatten() for c in torch.unique(l).tolist()]
        keep = torch.cat([idx[nms_bev(b[idx], s[idx], threshold)] for idx in keep])
        return keep[torch.sort(s[keep], descending=True, stable=True).indices][:cap]

    def reference():
        b, s, l = union()
        iou = box_reference.iou_matrix(b.double(), b.double())
        keep = box_reference.greedy_nms(iou, s.cpu().numpy(), threshold,
                                        l.cpu().numpy() if per_class else None)
        return torch.tensor(keep[:cap], dtype=torch.long)

    return {"ours_update": ours_update, "ours_op": ours_op, "torch": torch_path,
            "authors": authors, "reference": reference}


def bounded_path(kept, new, threshold, per_class, cap, capacity):
    """(update, kept_of): the bounded update of the candidates against the kept boxes loaded into
    its state (ids 0..K-1; it reads one buffer set and writes the other, so every call repeats
    the same work), and the union positions it keeps (state id i, new candidate K + j)."""
    (kb, ks, kl), (nb, ns, nl) = kept, new
    k = kb.shape[0]
    nms = BoundedStatefulNMS(max(capacity, k), kb.shape[1], 2, kb.dtype, kb.device, -1.0,
                             threshold, per_class=per_class, mode="union",
                             max_boxes_per_sector=None)
    state = nms.state
    state.boxes[:k], state.scores[:k], state.labels[:k] = kb, ks, kl
    state.ids[:k] = torch.arange(k, device=kb.device)
    state.count.fill_(k)
    state.num_candidates.fill_(k)
    extra = torch.zeros(nb.shape[0], 2, dtype=nb.dtype, device=nb.device)
    cap = torch.tensor(cap, device=kb.device)

    def update():
        return nms.step_into(nms.side, nb, extra, ns, nl, cap)

    def kept_of(result):
        _, removed, added = result.counts.tolist()
        gone = set(result.removed_ids[:removed].tolist())
        return (set(range(k)) - gone) | {k + a for a in result.added[:added].tolist()}

    return update, kept_of


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--candidates", type=int, nargs="+", default=[1000, 5000])
    parser.add_argument("--kept", type=int, nargs="+", default=[0, 500])
    parser.add_argument("--classes", type=int, nargs="+", default=[1, 10])
    parser.add_argument("--threshold", type=float, default=0.1)
    parser.add_argument("--capacity", type=int, default=83 * 32,
                        help="rows of the bounded update's state buffers (default: the runtime's "
                             "at n = 32)")
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    device = torch.device(args.device)
    rng = np.random.default_rng(0)
    rows = []
    for n in args.candidates:
        for k in args.kept:
            for classes in args.classes:
                per_class = classes > 1
                new = [x.to(device) for x in cluster_boxes(rng, n, SECTOR, 2 * SECTOR, classes)]
                kept = [x.to(device) for x in cluster_boxes(rng, k, 0.2 * SECTOR, 1.1 * SECTOR, classes)]
                cap = 83 * 2
                paths = union_paths(kept, new, args.threshold, per_class, cap)
                expected = set(paths["ours_op"]().tolist())
                row = {"N": n, "K": k, "classes": classes}
                for name, fn in paths.items():
                    if name == "reference" and n + k > 1500:
                        row[f"{name}_ms"] = "-"
                        continue
                    got = set(fn().tolist())
                    assert got == expected, f"{name} disagrees with ours ({len(got)} vs {len(expected)})"
                    slow = name in ("torch", "reference")
                    repeats = max(3, args.repeats // 10) if slow else args.repeats
                    row[f"{name}_ms"] = round(measure(fn, device, warmup=2 if slow else 10,
                                                      repeats=repeats)[0], 4)
                update, kept_of = bounded_path(kept, new, args.threshold, per_class, cap,
                                               args.capacity)
                assert kept_of(update()) == expected, "ours_bounded disagrees with ours"
                row["ours_bounded_ms"] = round(measure(update, device, repeats=args.repeats)[0], 4)
                if device.type == "cuda":
                    replay, result = cuda_graph(update)
                    replay()
                    assert kept_of(result) == expected, "the replayed bounded update disagrees"
                    row["ours_bounded_graph_ms"] = round(
                        measure(replay, device, repeats=args.repeats)[0], 4)
                row["torch/ours"] = round(row["torch_ms"] / row["ours_update_ms"], 1)
                rows.append(row)
                print(row, flush=True)
    print(f"device: {device_name(device)}  threshold: {args.threshold}  union mode, cap 166, "
          f"bounded capacity {args.capacity} (times in ms, median)")
    print_table(rows, list(rows[0].keys()))
    write_json("bench_nms", device, rows, {"args": vars(args)})


if __name__ == "__main__":
    main()
