"""Per-sector and per-sweep runtime of the streaming runtime (det + seg, fp32).

For n in 1..32 and each context mode, streams a nuScenes-like 250k-point cloud through
:class:`StreamingRuntime` with a randomly initialised network of the registry (``--network``,
default the paper's) and reports the median
per-stage milliseconds (CUDA events on GPU). In the same run the same network (same weights) is
streamed through :class:`plain_pytorch.PlainPolarStream`, written with plain PyTorch ops
(``torch.unique`` + ``scatter_reduce``, ``torch.cat`` padding, per-stratum norm loops, Python
NMS); its per-sector and per-sweep medians and the ratio plain / ours are reported alongside.
Usage::

    python benchmarks/bench_model.py --device cuda --points 250000 --sweeps 20 --json out.json
"""

import argparse
import json
import statistics

import numpy as np
import torch

from common import device_name, lidar_like_cloud
from plain_pytorch import PlainPolarStream
from polarstream.data.sectors import SECTOR_COUNTS, slice_points
from polarstream.models import ContextMode, PolarStreamModel
from polarstream.models.registry import NETWORKS, network_config
from polarstream.streaming import StreamingRuntime
from polarstream.streaming.timing import STAGES


def _medians(timings, num_sectors):
    """Median per-stage, per-sector and end-to-end ms of ``timings``, plus the sweep's runtime."""
    row = {k: statistics.median(getattr(t, k) for t in timings)
           for k in STAGES + ("runtime", "end_to_end")}
    row["sweep_runtime"] = row["runtime"] * num_sectors
    return row


def _stream(process_sector, end_sweep, sectors, sweeps, warmup):
    """Per-sector timings of ``sweeps`` sweeps after ``warmup`` untimed ones."""
    timings = []
    for sweep in range(warmup + sweeps):
        times = [process_sector(points, index, np.eye(4)).timing for index, points in sectors]
        end_sweep()
        if sweep >= warmup:
            timings += times
    return timings


def bench(network, num_sectors, context, cloud, device, sweeps, warmup, plain_sweeps):
    """(ours, plain) rows of median milliseconds for one network, sector count and context."""
    torch.manual_seed(0)
    model = PolarStreamModel(network_config(network, num_sectors, context)).to(device).eval()
    sectors = [(s.sector, torch.from_numpy(cloud[s.indices]).to(device))
               for s in slice_points(cloud, num_sectors)]
    runtime = StreamingRuntime(model, device)
    ours = _stream(runtime.process_sector, runtime.end_sweep, sectors, sweeps, warmup)
    plain = PlainPolarStream(model)
    baseline = _stream(plain.process_sector, plain.end_sweep, sectors, plain_sweeps, warmup)
    return _medians(ours, num_sectors), _medians(baseline, num_sectors)


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--network", default="paper", choices=tuple(NETWORKS))
    parser.add_argument("--points", type=int, default=250_000)
    parser.add_argument("--sweeps", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--plain-sweeps", type=int, default=None,
                        help="timed sweeps of the plain-PyTorch network (default: --sweeps)")
    parser.add_argument("--sectors", type=int, nargs="+", default=list(SECTOR_COUNTS))
    parser.add_argument("--json", help="write the rows to this file")
    args = parser.parse_args()
    device = torch.device(args.device)
    cloud = lidar_like_cloud(args.points, num_extra=2).numpy()
    cloud[:, 4] = np.random.default_rng(0).choice(np.arange(10) * 0.05, len(cloud))
    print(f"device: {device_name(device)}, {args.points} points, fp32, det + seg")
    plain_sweeps = args.sweeps if args.plain_sweeps is None else args.plain_sweeps
    print(f"{'n':>3} {'context':>13} " + " ".join(f"{k:>13}" for k in STAGES)
          + f" {'sector':>9} {'end2end':>9} {'sweep':>9} {'plain sec':>9} {'plain swp':>9}"
          + f" {'ratio':>6}  (median ms; ratio = plain / ours per sector)")
    rows = []
    padded = NETWORKS[args.network].context != ContextMode.NONE
    for n in args.sectors:
        for context in ContextMode if padded else (ContextMode.NONE,):
            row, plain = bench(args.network, n, context, cloud, device, args.sweeps, args.warmup,
                               plain_sweeps)
            ratio = plain["runtime"] / row["runtime"]
            rows.append({"sectors": n, "context": context.value, **row, "plain": plain,
                         "plain_over_ours": ratio})
            print(f"{n:>3} {context.value:>13} " + " ".join(f"{row[k]:13.3f}" for k in STAGES)
                  + f" {row['runtime']:9.3f} {row['end_to_end']:9.3f} {row['sweep_runtime']:9.3f}"
                  + f" {plain['runtime']:9.3f} {plain['sweep_runtime']:9.3f} {ratio:6.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"device": device_name(device), "network": args.network,
                       "points": args.points,
                       "sweeps": args.sweeps, "plain_sweeps": plain_sweeps, "rows": rows}, f,
                      indent=1)


if __name__ == "__main__":
    main()
