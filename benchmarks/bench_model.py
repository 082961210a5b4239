"""Per-sector and per-sweep runtime of the streaming runtime (det + seg, fp32).

For n in 1..32 and each context mode, streams a nuScenes-like 250k-point cloud through
:class:`StreamingRuntime` with a randomly initialised paper network and reports the median
per-stage milliseconds (CUDA events on GPU). Usage::

    python benchmarks/bench_model.py --device cuda --points 250000 --sweeps 20 --json out.json
"""

import argparse
import json
import statistics

import numpy as np
import torch

from common import device_name, lidar_like_cloud
from polarstream.data.sectors import SECTOR_COUNTS, slice_points
from polarstream.models import ContextMode, PolarStreamModel, paper_config
from polarstream.streaming import StreamingRuntime
from polarstream.streaming.timing import STAGES


def bench(num_sectors, context, cloud, device, sweeps, warmup):
    torch.manual_seed(0)
    model = PolarStreamModel(paper_config(num_sectors, context)).to(device).eval()
    runtime = StreamingRuntime(model, device)
    sectors = [(s.sector, torch.from_numpy(cloud[s.indices]).to(device))
               for s in slice_points(cloud, num_sectors)]
    timings = []
    for sweep in range(warmup + sweeps):
        for index, points in sectors:
            runtime.process_sector(points, index, np.eye(4))
        result = runtime.end_sweep()
        if sweep >= warmup:
            timings += result.timings
    row = {k: statistics.median(getattr(t, k) for t in timings)
           for k in STAGES + ("runtime", "end_to_end")}
    row["sweep_runtime"] = row["runtime"] * num_sectors
    return row


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--points", type=int, default=250_000)
    parser.add_argument("--sweeps", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--sectors", type=int, nargs="+", default=list(SECTOR_COUNTS))
    parser.add_argument("--json", help="write the rows to this file")
    args = parser.parse_args()
    device = torch.device(args.device)
    cloud = lidar_like_cloud(args.points, num_extra=2).numpy()
    cloud[:, 4] = np.random.default_rng(0).choice(np.arange(10) * 0.05, len(cloud))
    print(f"device: {device_name(device)}, {args.points} points, fp32, det + seg")
    print(f"{'n':>3} {'context':>13} " + " ".join(f"{k:>13}" for k in STAGES)
          + f" {'sector':>9} {'end2end':>9} {'sweep':>9}  (median ms)")
    rows = []
    for n in args.sectors:
        for context in ContextMode:
            row = bench(n, context, cloud, device, args.sweeps, args.warmup)
            rows.append({"sectors": n, "context": context.value, **row})
            print(f"{n:>3} {context.value:>13} " + " ".join(f"{row[k]:13.3f}" for k in STAGES)
                  + f" {row['runtime']:9.3f} {row['end_to_end']:9.3f} {row['sweep_runtime']:9.3f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"device": device_name(device), "points": args.points, "rows": rows}, f,
                      indent=1)


if __name__ == "__main__":
    main()
