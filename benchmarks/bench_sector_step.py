"""Per-sector latency of the runtime's modes against plain PyTorch (det + seg, bidirectional).

For each sector count n, one nuScenes-like cloud (``--points``, default 250k) is streamed sweep
after sweep by each mode, with the same random weights of the registry's network (``--network``)
or the trained network of ``--checkpoint`` (with random weights every candidate passes the score
threshold, which overstates the NMS):

- ``static-bf16`` / ``static-fp32``: ``StreamingRuntime(inference form, max_points=P)``, the
  static mode (one SectorStep over fixed buffers, replayed from CUDA graphs on a GPU);
- ``static-bf16-compiled`` / ``static-fp32-compiled``: the same with ``compile_step=True`` (the
  step's network under ``torch.compile`` before the capture; its compile time falls in the
  warm-up sweeps; the fp32 one only when ``--modes`` names it);
- ``eager-fp32``: ``StreamingRuntime(model)``, the staged eager runtime;
- ``plain-fp32``: the same network with plain PyTorch ops (``plain_pytorch.PlainPolarStream``);
- ``plain-compiled``: the same with its backbone and detection head under ``torch.compile``.

Per mode: the median and p99 of one sector's runtime (CUDA events on a GPU, from the points on the
device to the boxes and labels), the sector's wall time (the sweep's sectors fed back to back and
one wait for the device at its end, divided by n: the period the mode sustains, host time
included), the median sweep (the sum of its sectors), the end-to-end latency
(the sector's capture time 50 / n ms plus its median runtime), the peak GPU memory and the speed-up
over plain-fp32 in the same run; with the goals on an H100 beside the numbers. Usage::

    python benchmarks/bench_sector_step.py --device cuda --sectors 1 4 32 --json out.json
"""

import argparse
import copy
import statistics
import time

import numpy as np
import torch

from common import (add_checkpoint_argument, benchmark_network, device_name, lidar_like_cloud,
                    print_table, synchronize, write_json)
from plain_pytorch import PlainPolarStream
from polarstream.data.sectors import slice_points
from polarstream.models import PolarStreamModel
from polarstream.models.inference import inference_model
from polarstream.models.registry import NETWORKS
from polarstream.streaming import StreamingRuntime
from polarstream.streaming.timing import SWEEP_PERIOD_MS

MODES = ("static-bf16", "static-bf16-compiled", "static-fp32", "static-fp32-compiled",
         "eager-fp32", "plain-fp32", "plain-compiled")
DEFAULT_MODES = [mode for mode in MODES if mode != "static-fp32-compiled"]
# Goals on an H100 (median ms): one sector of n sectors, and the full sweep at n = 1.
SECTOR_GOALS_MS = {1: 1.5, 4: 0.6, 32: 0.25}
SPEEDUP_GOAL = 6.0  # full sweep, static-bf16 against plain-fp32


def streamer(mode: str, model: PolarStreamModel, max_points: int):
    """(process_sector, end_sweep) of ``mode`` over ``model``'s weights."""
    if mode.startswith("static"):
        dtype = torch.bfloat16 if "bf16" in mode else torch.float32
        runtime = StreamingRuntime(inference_model(model, dtype), max_points=max_points,
                                   compile_step=mode.endswith("compiled"))
        return runtime.process_sector, runtime.end_sweep
    if mode == "eager-fp32":
        runtime = StreamingRuntime(model)
        return runtime.process_sector, runtime.end_sweep
    if mode == "plain-fp32":
        plain = PlainPolarStream(model)
        return plain.process_sector, plain.end_sweep
    compiled = copy.deepcopy(model)
    # dynamic=False: one sector shape per n (dynamic shapes add nothing and fail in inductor)
    compiled.backbone = torch.compile(compiled.backbone, dynamic=False)
    compiled.detection_head = torch.compile(compiled.detection_head, dynamic=False)
    plain = PlainPolarStream(compiled)
    return plain.process_sector, plain.end_sweep


def run_mode(mode, model, sectors, sweeps, warmup, device):
    """Per-sector runtimes (ms) of ``sweeps`` timed sweeps after ``warmup`` untimed ones, each
    sweep's wall time (ms: its sectors fed back to back, then one wait for the device; the
    results are read after), and the peak GPU memory (bytes; None on the CPU)."""
    max_points = max(points.shape[0] for _, points in sectors)
    synchronize(device)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    process_sector, end_sweep = streamer(mode, model, max_points)
    times, walls = [], []
    for sweep in range(warmup + sweeps):
        synchronize(device)
        started = time.perf_counter()
        results = [process_sector(points, index, np.eye(4)) for index, points in sectors]
        synchronize(device)
        wall = (time.perf_counter() - started) * 1e3
        timing = [result.timing.runtime for result in results]
        end_sweep()
        if sweep >= warmup:
            times.append(timing)
            walls.append(wall)
    peak = torch.cuda.max_memory_allocated(device) if device.type == "cuda" else None
    return times, walls, peak


def summary(times, walls, num_sectors, peak):
    """The row of one mode from its per-sweep lists of per-sector milliseconds and its sweeps'
    wall times: ``sector_wall_ms`` is the sector period the mode sustains (host time included,
    which the device-timed runtime leaves out where the host is the slower side)."""
    flat = sorted(t for sweep in times for t in sweep)
    median = statistics.median(flat)
    return {"sector_median_ms": round(median, 4),
            "sector_wall_ms": round(statistics.median(walls) / num_sectors, 4),
            "sector_p99_ms": round(flat[min(len(flat) - 1, int(0.99 * len(flat)))], 4),
            "sweep_ms": round(statistics.median(sum(sweep) for sweep in times), 4),
            "end_to_end_ms": round(SWEEP_PERIOD_MS / num_sectors + median, 4),
            "peak_mib": None if peak is None else round(peak / 2**20, 1)}


def bench(network, num_sectors, cloud, device, modes, sweeps, warmup, checkpoint=None):
    """Rows of every mode for one sector count, with speed-ups over plain-fp32."""
    model = benchmark_network(network, num_sectors, checkpoint).to(device)
    sectors = [(s.sector, torch.from_numpy(cloud[s.indices]).to(device))
               for s in slice_points(cloud, num_sectors)]
    rows = []
    for mode in modes:
        times, walls, peak = run_mode(mode, model, sectors, sweeps, warmup, device)
        rows.append({"sectors": num_sectors, "mode": mode,
                     **summary(times, walls, num_sectors, peak)})
        print(rows[-1], flush=True)  # as it comes, in case a time limit stops the run
    plain = next((r for r in rows if r["mode"] == "plain-fp32"), None)
    for row in rows:
        row["speedup_vs_plain"] = (None if plain is None
                                   else round(plain["sweep_ms"] / row["sweep_ms"], 2))
        goal = SECTOR_GOALS_MS.get(num_sectors)
        row["goal_sector_ms"] = goal
        # the goals are an H100's: judged on a GPU only
        row["meets_goal"] = (None if goal is None or device.type != "cuda"
                             else row["sector_median_ms"] <= goal)
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--network", default="paper", choices=tuple(NETWORKS))
    parser.add_argument("--points", type=int, default=250_000)
    parser.add_argument("--sectors", type=int, nargs="+", default=[1, 4, 32])
    parser.add_argument("--modes", nargs="+", default=DEFAULT_MODES, choices=MODES)
    parser.add_argument("--sweeps", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--cudnn-benchmark", action="store_true",
                        help="torch.backends.cudnn.benchmark on: cuDNN times its algorithms for "
                             "each conv shape in the warm-up (the graphs capture the fastest)")
    add_checkpoint_argument(parser)
    parser.add_argument("--json", action="store_true",
                        help="write benchmarks/results/sector_step_<device>.json")
    args = parser.parse_args()
    torch.backends.cudnn.benchmark = args.cudnn_benchmark
    device = torch.device(args.device)
    cloud = lidar_like_cloud(args.points, num_extra=2).numpy()
    cloud[:, 4] = np.random.default_rng(0).choice(np.arange(10) * 0.05, len(cloud))
    weights = ("random weights" if args.checkpoint is None
               else f"the weights of {args.checkpoint}")
    network = args.network if args.checkpoint is None else "the checkpoint's"
    print(f"device: {device_name(device)}, {network} network with {weights}, "
          f"{args.points} points, bidirectional context, det + seg, cudnn benchmark "
          f"{'on' if args.cudnn_benchmark else 'off'}")
    rows = []
    for n in args.sectors:
        rows += bench(args.network, n, cloud, device, args.modes, args.sweeps, args.warmup,
                      args.checkpoint)
    print_table(rows, ["sectors", "mode", "sector_median_ms", "sector_p99_ms", "sector_wall_ms",
                       "sweep_ms", "end_to_end_ms", "peak_mib", "speedup_vs_plain",
                       "goal_sector_ms", "meets_goal"])
    full = next((r for r in rows if r["sectors"] == 1 and r["mode"] == "static-bf16"), None)
    if full is not None and full["speedup_vs_plain"] is not None:
        print(f"full sweep static-bf16: {full['sweep_ms']} ms, {full['speedup_vs_plain']}x "
              f"plain-fp32 (goals on an H100: <= {SECTOR_GOALS_MS[1]} ms and >= {SPEEDUP_GOAL}x)")
    if args.json:
        write_json("sector_step", device, rows, {"network": network, "points": args.points,
                                                 "sweeps": args.sweeps,
                                                 "weights": args.checkpoint or "random",
                                                 "cudnn_benchmark": args.cudnn_benchmark})
    return rows


if __name__ == "__main__":
    main()
