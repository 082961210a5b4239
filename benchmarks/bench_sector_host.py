"""Host time of the static mode's sector outside its step: what the Python runtime costs per sector
around the network (det + seg, bidirectional context, union NMS, random weights).

For each sector count n, one lidar-like cloud (``--points``) is cut into n sectors and streamed by
``StreamingRuntime(inference form, max_points=P)``. The step (``StaticSector._run``: a CUDA graph
replay on a GPU, the eager step on a CPU) is timed by wrapping it, so that per sector

- ``call_us``: the wall time of ``process_sector`` until it returns (results not read);
- ``step_us``: the part inside the step (on a GPU only the replay's launch);
- ``outside_us``: the rest: argument checks, the rollback snapshot, the upload, the staging of
  the inputs, the result's queued copies and the bookkeeping;

and ``end_sweep_us`` per sweep (all results of the sweep read and merged). Medians after
``--warmup`` sweeps. On a GPU, ``outside_us`` is host time the device may idle through when it
exceeds the step's device time; on a CPU it is the same host work, measured the same way (the
CPU copies of the inputs included). Usage::

    python benchmarks/bench_sector_host.py --device cpu --network small --points 8000 --json
"""

import argparse
import statistics
import time

import numpy as np
import torch

from common import device_name, print_table, synchronize, write_json
from profile_sector_step import static_setup
from polarstream.models.registry import NETWORKS
from polarstream.streaming import StreamingRuntime


def host_times(device, network, num_points, num_sectors, sweeps, warmup):
    """The row of one sector count: median microseconds per sector (call, step, outside) and per
    sweep (end_sweep)."""
    model, sectors, max_points = static_setup(device, network, num_points, num_sectors, "fp32")
    runtime = StreamingRuntime(model, max_points=max_points)
    step = runtime.static._run
    inside = [0.0]

    def timed_step(parity):
        started = time.perf_counter()
        out = step(parity)
        inside[0] += time.perf_counter() - started
        return out

    runtime.static._run = timed_step
    calls, steps, ends = [], [], []
    for sweep in range(warmup + sweeps):
        synchronize(device)
        for index, points in sectors:
            inside[0] = 0.0
            started = time.perf_counter()
            runtime.process_sector(points, index, np.eye(4))
            if sweep >= warmup:
                calls.append(time.perf_counter() - started)
                steps.append(inside[0])
        synchronize(device)
        started = time.perf_counter()
        runtime.end_sweep()
        if sweep >= warmup:
            ends.append(time.perf_counter() - started)
    call, inner = statistics.median(calls) * 1e6, statistics.median(steps) * 1e6
    outside = statistics.median(c - s for c, s in zip(calls, steps)) * 1e6
    return {"sectors": num_sectors, "call_us": round(call, 1), "step_us": round(inner, 1),
            "outside_us": round(outside, 1),
            "end_sweep_us": round(statistics.median(ends) * 1e6, 1)}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--network", default="paper", choices=tuple(NETWORKS))
    parser.add_argument("--points", type=int, default=250_000)
    parser.add_argument("--sectors", type=int, nargs="+", default=[1, 4, 32])
    parser.add_argument("--sweeps", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--json", action="store_true",
                        help="write benchmarks/results/sector_host_<device>.json")
    args = parser.parse_args()
    device = torch.device(args.device)
    print(f"device: {device_name(device)}, {args.network} network (fp32, random weights), "
          f"{args.points} points, bidirectional context, union NMS")
    rows = [host_times(device, args.network, args.points, n, args.sweeps, args.warmup)
            for n in args.sectors]
    print_table(rows, ["sectors", "call_us", "step_us", "outside_us", "end_sweep_us"])
    if args.json:
        write_json("sector_host", device, rows, {"network": args.network, "points": args.points,
                                                 "sweeps": args.sweeps, "weights": "random"})
    return rows


if __name__ == "__main__":
    main()
