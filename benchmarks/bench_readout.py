"""Benchmark of the heads' read-out ops of one sector against the torch operations they replace.

For one sector of n on the paper network's grids (heat map [1, 10, 128 / n, 128] at stride 4,
segmentation logits [1, 16, 512 / n, 512], 250k / n lidar-like points), times:
  top_k        ops.heatmap_top_k(heatmap, 1000) against torch.sigmoid + torch.topk
  decode       ops.decode_boxes of those 1000 cells (rotation-invariant) against the box
               arithmetic in torch operations (benchmarks/plain_pytorch/decode.py)
  point_labels ops.point_labels against point_cells + point_logits + argmax
checked equal first, each timed eagerly and, on CUDA, replayed from a CUDA graph (the static
mode's form). The ratios are torch / ours.

Usage: python benchmarks/bench_readout.py [--device cuda] [--sectors 1 4 8 16 32] [--repeats 50]
"""

import argparse

import torch

from common import device_name, lidar_like_cloud, measure, print_table, timing_modes, write_json
from plain_pytorch.decode import plain_decode_cells, plain_top_cells
from polarstream import ops
from polarstream.models.geometry import grid_at_stride
from polarstream.models.heads import DetectionMaps
from polarstream.models.heads.segmentation import point_cells, point_logits
from polarstream.models.postprocess.decode import centre_table

CLASSES, SEG_CLASSES, TOP_K, HEAD_STRIDE, POINTS = 10, 16, 1000, 4, 250_000
CHANNELS = {"offset": 2, "height": 1, "size": 3, "rotation": 2, "velocity": 2}


def sector_inputs(n, device):
    """(maps, centres, points, index, logits, grid) of one sector of n."""
    grid = ops.PAPER_POLAR_GRID.sector(n)
    head_grid = grid_at_stride(grid, HEAD_STRIDE)
    rows, cols = head_grid.shape
    merged = torch.randn(1, sum(CHANNELS.values()), rows, cols, device=device)
    parts = dict(zip(CHANNELS, merged.split(list(CHANNELS.values()), dim=1)))
    maps = DetectionMaps(heatmap=torch.randn(1, CLASSES, rows, cols, device=device) * 3, **parts)
    cloud = lidar_like_cloud(POINTS, num_extra=2)
    angle = torch.atan2(cloud[:, 1], cloud[:, 0])
    low, high = grid.azimuth_bounds
    points = cloud[(angle >= low) & (angle < high)].to(device)
    index = ops.pillar_index_bounded(points, grid, 1, points.shape[0])
    logits = torch.randn(1, SEG_CLASSES, *grid.shape, device=device)
    return maps, centre_table(head_grid, device), points, index, logits, grid


def paths(maps, centres, points, index, logits, grid, flat):
    """{name: (ours, torch)} of the three read-outs."""
    k = min(TOP_K, maps.heatmap[0].numel())
    return {
        "top_k": (lambda: ops.heatmap_top_k(maps.heatmap, k),
                  lambda: plain_top_cells(maps.heatmap, k)),
        "decode": (lambda: ops.decode_boxes(flat, maps.offset, maps.height, maps.size,
                                            maps.rotation, maps.velocity, centres,
                                            num_classes=CLASSES, rotation_invariant=True,
                                            check=False),
                   lambda: plain_decode_cells(maps, 0, flat, centres, True)),
        "point_labels": (lambda: ops.point_labels(points, index, logits, grid),
                         lambda: point_logits(logits, point_cells(points, index, grid)).argmax(1)
                         + 1),
    }


def check(name, ours, theirs):
    """The two paths agree: scores (top-k), boxes, velocities and labels, labels."""
    if name == "top_k":
        torch.testing.assert_close(ours.scores, theirs.values, rtol=0, atol=0)
    elif name == "decode":
        for a, b in zip(ours, theirs):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    else:
        torch.testing.assert_close(ours, theirs, rtol=0, atol=0)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--sectors", type=int, nargs="+", default=[1, 4, 8, 16, 32])
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    device = torch.device(args.device)
    torch.manual_seed(0)
    rows = []
    for n in args.sectors:
        inputs = sector_inputs(n, device)
        flat = ops.heatmap_top_k(inputs[0].heatmap, min(TOP_K, inputs[0].heatmap[0].numel()))
        for name, (ours, theirs) in paths(*inputs, flat.index[0]).items():
            check(name, ours(), theirs())
            row = {"sectors": n, "op": name}
            for mode, wrap in timing_modes(device):
                for label, fn in (("ours", ours), ("torch", theirs)):
                    row[f"{label}_{mode}_ms"] = round(measure(wrap(fn), device,
                                                              repeats=args.repeats)[0], 4)
                row[f"torch/ours_{mode}"] = round(row[f"torch_{mode}_ms"] / row[f"ours_{mode}_ms"],
                                                  2)
            rows.append(row)
    print(f"device: {device_name(device)}  (one sector of n, top {TOP_K}, {POINTS} points a "
          "sweep, times in ms)")
    print_table(rows, list(rows[0].keys()))
    write_json("bench_readout", device, rows, {"args": vars(args)})


if __name__ == "__main__":
    main()
