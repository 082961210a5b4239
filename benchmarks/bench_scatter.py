"""Benchmark of the polar dynamic scatter ops against the pure-PyTorch paths a user would write.

Paths, forward only, for a polar grid (paper config):
  ours        pillar_index + dynamic_scatter(max) with the index's segments
  ours_inference  the inference form: pillar_index_bounded (nothing read back) + the max
              without its argmax (dynamic_scatter(..., argmax=False))
  torch_key   linearised int64 key + torch.unique(sorted, inverse, counts) + scatter_reduce(amax)
  torch_rows  integer (batch, row, col) rows + torch.unique(dim=0) + scatter_reduce(amax), the
              approach of the released research code
plus each of our ops alone, the max + canvas write as two ops (max_canvas) against
segment_max_to_canvas (fused_canvas), each kept point's row beside its pillar's max for rows in
pillar order as the pillar net's first layer needs it: the max, a gather and a cat
(max_gather_cat; torch_gather_cat with scatter_reduce for the max) against segment_max_concat
(concat), and the memory-bandwidth floors of index + max with and without the argmax (bytes that
must be read and written / measured copy bandwidth).

Usage: python benchmarks/bench_scatter.py [--device cuda] [--points 30000 250000 500000]
       [--channels 64 128] [--repeats 50]
"""

import argparse

import torch

from common import copy_bandwidth, device_name, lidar_like_cloud, measure, print_table, write_json
from polarstream import ops

GRID = ops.PAPER_POLAR_GRID


def torch_cells(points):
    """(valid mask, row, col) of the paper polar grid in plain PyTorch."""
    polar, low, high, (rows, cols), _ = GRID.schema_args()
    x, y, z = points[:, 0].double(), points[:, 1].double(), points[:, 2].double()
    r, theta = torch.sqrt(x * x + y * y), torch.atan2(y, x)
    valid = ((r >= low[0]) & (r < high[0]) & (theta >= low[1]) & (theta < high[1])
             & (z >= low[2]) & (z < high[2]))
    col = ((r - low[0]) / ((high[0] - low[0]) / cols)).floor().long().clamp(max=cols - 1)
    row = ((theta - low[1]) / ((high[1] - low[1]) / rows)).floor().long().clamp(max=rows - 1)
    return valid, row, col


def torch_key_path(points, feats):
    valid, row, col = torch_cells(points)
    key = row[valid] * GRID.shape[1] + col[valid]
    unique, inverse, counts = torch.unique(key, sorted=True, return_inverse=True, return_counts=True)
    kept = feats[valid]
    out = kept.new_zeros((unique.shape[0], feats.shape[1]))
    index = inverse.unsqueeze(1).expand_as(kept)
    return out.scatter_reduce(0, index, kept, "amax", include_self=False)


def torch_rows_path(points, feats):
    valid, row, col = torch_cells(points)
    coords = torch.stack([torch.zeros_like(row), row, col], dim=1)[valid].int()
    unique, inverse, counts = torch.unique(coords, dim=0, return_inverse=True, return_counts=True)
    kept = feats[valid]
    out = kept.new_zeros((unique.shape[0], feats.shape[1]))
    index = inverse.long().unsqueeze(1).expand_as(kept)
    return out.scatter_reduce(0, index, kept, "amax", include_self=False)


def ours(points, feats):
    index = ops.pillar_index(points, GRID)
    return ops.dynamic_scatter(feats, index.inverse, index.num_pillars,
                               segments=ops.PillarSegments(index.order, index.offsets))


def ours_inference(points, feats, capacity):
    index = ops.pillar_index_bounded(points, GRID, 1, capacity)
    return ops.dynamic_scatter(feats, index.inverse, capacity, "max",
                               ops.PillarSegments(index.order, index.offsets), check=False,
                               argmax=False)


def floor_bytes(n, m, c, valid, argmax=True):
    """Bytes index + max must move: xyz and feats in; inverse, coords, counts, out (and argmax)
    out."""
    return n * 12 + valid * c * 4 + n * 8 + m * 16 + m * c * (4 + (8 if argmax else 0))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--points", type=int, nargs="+", default=[30_000, 250_000, 500_000])
    parser.add_argument("--channels", type=int, nargs="+", default=[64, 128])
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    device = torch.device(args.device)
    bandwidth = copy_bandwidth(device)
    print(f"device: {device_name(device)}; copy bandwidth {bandwidth / 1e9:.0f} GB/s")
    rows = []
    for n in args.points:
        points = lidar_like_cloud(n).to(device)
        index = ops.pillar_index(points, GRID)
        m, valid = index.num_pillars, int(index.order.shape[0])
        segments = ops.PillarSegments(index.order, index.offsets)
        for c in args.channels:
            feats = torch.randn(n, c, device=device)
            expected = torch_key_path(points, feats)
            torch.testing.assert_close(ours(points, feats)[0], expected)
            torch.testing.assert_close(torch_rows_path(points, feats), expected)
            torch.testing.assert_close(ours_inference(points, feats, n)[:m], expected)
            height, width = GRID.shape

            def max_canvas():
                pooled = ops.dynamic_scatter(feats, index.inverse, m, "max", segments,
                                             check=False, argmax=False)
                return ops.scatter_to_canvas(pooled, index.coords, 1, height, width, check=False)

            def fused_canvas():
                return ops.segment_max_to_canvas(feats, segments, index.coords, 1, height, width,
                                                 check=False)

            torch.testing.assert_close(fused_canvas(), max_canvas(), rtol=0, atol=0)
            # the kept points' rows in pillar order, as the pillar net's first layer has them
            sorted_feats = feats.index_select(0, index.order)
            row_segments = ops.PillarSegments(torch.arange(valid, device=device), index.offsets)
            pillar_of_row = index.inverse.index_select(0, index.order)

            def max_gather_cat():
                pooled = ops.dynamic_scatter(sorted_feats, pillar_of_row, m, "max", row_segments,
                                             check=False, argmax=False)
                return torch.cat((sorted_feats, pooled.index_select(0, pillar_of_row)), 1)

            def torch_gather_cat():
                pooled = sorted_feats.new_zeros((m, c)).scatter_reduce(
                    0, pillar_of_row.unsqueeze(1).expand_as(sorted_feats), sorted_feats, "amax",
                    include_self=False)
                return torch.cat((sorted_feats, pooled.index_select(0, pillar_of_row)), 1)

            def concat():
                return ops.segment_max_concat(sorted_feats, index.offsets, check=False)

            torch.testing.assert_close(concat(), max_gather_cat(), rtol=0, atol=0)
            torch.testing.assert_close(torch_gather_cat(), max_gather_cat(), rtol=0, atol=0)
            pillar_feats = torch.randn(m, c, device=device)
            timings = {
                "ours": measure(lambda: ours(points, feats), device, repeats=args.repeats),
                "ours_inference": measure(lambda: ours_inference(points, feats, n), device,
                                          repeats=args.repeats),
                "torch_key": measure(lambda: torch_key_path(points, feats), device, repeats=args.repeats),
                "torch_rows": measure(lambda: torch_rows_path(points, feats), device, repeats=args.repeats),
                "index": measure(lambda: ops.pillar_index(points, GRID), device, repeats=args.repeats),
                "max": measure(lambda: ops.dynamic_scatter(feats, index.inverse, m, segments=segments),
                               device, repeats=args.repeats),
                "mean": measure(lambda: ops.dynamic_scatter(feats, index.inverse, m, "mean", segments=segments),
                                device, repeats=args.repeats),
                "decorations": measure(lambda: ops.pillar_decorations(points, index, GRID), device,
                                       repeats=args.repeats),
                "canvas": measure(lambda: ops.scatter_to_canvas(pillar_feats, index.coords, 1, 512, 512),
                                  device, repeats=args.repeats),
                "max_canvas": measure(max_canvas, device, repeats=args.repeats),
                "fused_canvas": measure(fused_canvas, device, repeats=args.repeats),
                "max_gather_cat": measure(max_gather_cat, device, repeats=args.repeats),
                "torch_gather_cat": measure(torch_gather_cat, device, repeats=args.repeats),
                "concat": measure(concat, device, repeats=args.repeats),
            }
            floor_ms = floor_bytes(n, m, c, valid) / bandwidth * 1e3
            inference_floor_ms = floor_bytes(n, m, c, valid, argmax=False) / bandwidth * 1e3
            best_torch = min(timings["torch_key"][0], timings["torch_rows"][0])
            row = {"points": n, "pillars": m, "C": c,
                   **{f"{k}_ms": round(v[0], 4) for k, v in timings.items()},
                   "ours_p90_ms": round(timings["ours"][1], 4),
                   "floor_ms": round(floor_ms, 4),
                   "speedup_vs_best_torch": round(best_torch / timings["ours"][0], 2),
                   "ratio_to_floor": round(timings["ours"][0] / floor_ms, 2),
                   "inference_speedup_vs_best_torch": round(
                       best_torch / timings["ours_inference"][0], 2),
                   "inference_ratio_to_floor": round(
                       timings["ours_inference"][0] / inference_floor_ms, 2),
                   "fused_speedup": round(timings["max_canvas"][0] / timings["fused_canvas"][0],
                                          2),
                   "concat_speedup": round(timings["max_gather_cat"][0] / timings["concat"][0], 2),
                   "concat_speedup_vs_torch": round(
                       timings["torch_gather_cat"][0] / timings["concat"][0], 2)}
            rows.append(row)
    columns = ["points", "pillars", "C", "ours_ms", "torch_key_ms", "torch_rows_ms",
               "speedup_vs_best_torch", "floor_ms", "ratio_to_floor", "ours_inference_ms",
               "inference_speedup_vs_best_torch", "inference_ratio_to_floor", "index_ms",
               "max_ms", "mean_ms", "decorations_ms", "canvas_ms", "max_canvas_ms",
               "fused_canvas_ms", "fused_speedup", "max_gather_cat_ms", "torch_gather_cat_ms",
               "concat_ms", "concat_speedup", "concat_speedup_vs_torch"]
    print_table(rows, columns)
    write_json("scatter", device, rows, {"copy_bandwidth_GBps": round(bandwidth / 1e9, 1),
                                         "command": "python benchmarks/bench_scatter.py " +
                                         " ".join(f"--{k} {v}" for k, v in vars(args).items())})


if __name__ == "__main__":
    main()
