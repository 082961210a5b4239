"""Kernel profile of one sector of the static mode: which kernels a sector runs, their times, and
what dominates (det + seg, bidirectional context, random weights of the registry's network, or
``--checkpoint``'s trained network: with random weights every candidate passes the score
threshold, which overstates the NMS).

One nuScenes-like cloud (``--points``, default 250k) is cut into ``--sectors`` sectors (default
32) and streamed by ``StreamingRuntime(inference form, max_points=P)`` in ``--precision``. After
``--warmup`` sweeps, ``--sweeps`` sweeps run under ``torch.profiler`` with the step eager
(``graphs=False``: the same kernels as the graph, one by one), and the kernels are summed per
sector: calls, mean microseconds and share of the sector's kernel time, largest first. The same
sectors are then timed replayed from CUDA graphs (CUDA events), so the table shows how much of a
graph-mode sector is kernel time. A second table sums the kernels by stage of the step (points,
pillarize, backbone, heads, decode, point labels, store rows, NMS, pack: the step's profiler
ranges). On CUDA a third table lists the operators that launched the kernels, by operator and
input shapes (which conv a layout transform or a slow kernel belongs to): their kernels' time
and the kernels' names. ``--compile-step`` profiles the step compiled by
``torch.compile`` (``StreamingRuntime(..., compile_step=True)``: its fused kernels). On a CPU the
rows are the CPU operators (self time). Usage::

    python benchmarks/profile_sector_step.py --device cuda --sectors 32 --precision bf16 --json
    python benchmarks/profile_sector_step.py --device cuda --sectors 4 \
        --checkpoint polarstream/weights/polarstream_paper_n4.pt
"""

import argparse
import collections
import statistics

import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile

from common import (add_checkpoint_argument, benchmark_network, device_name, lidar_like_cloud,
                    print_table, synchronize, write_json)
from polarstream.data.sectors import slice_points
from polarstream.models.inference import PRECISIONS, inference_model
from polarstream.models.inference.stages import STAGE_PREFIX, STAGES
from polarstream.models.registry import NETWORKS
from polarstream.streaming import StreamingRuntime

NAME_WIDTH = 80


def stream(runtime, sectors, sweeps):
    """Streams ``sweeps`` sweeps of ``sectors``; per-sector runtimes (ms)."""
    times = []
    for _ in range(sweeps):
        for index, points in sectors:
            times.append(runtime.process_sector(points, index, np.eye(4)).timing.runtime)
        runtime.end_sweep()
    return times


def self_time_us(event, device: torch.device) -> float:
    if device.type == "cuda":
        return event.self_device_time_total
    return event.self_cpu_time_total


def name_column(device: torch.device) -> str:
    return "kernel" if device.type == "cuda" else "operator"


def kernel_rows(prof, device, num_sectors_run):
    """Per-sector rows of the profile's kernels (CUDA) or operators (CPU), largest first."""
    events = [e for e in prof.key_averages()
              if self_time_us(e, device) > 0 and not e.key.startswith(STAGE_PREFIX)]
    if device.type == "cuda":  # kernels and memsets / copies, not the CPU-side operators
        events = [e for e in events if e.device_type == torch.autograd.DeviceType.CUDA]
    total = sum(self_time_us(e, device) for e in events)
    rows = []
    for e in sorted(events, key=lambda e: -self_time_us(e, device)):
        us = self_time_us(e, device)
        rows.append({name_column(device): e.key[:NAME_WIDTH],
                     "calls_per_sector": round(e.count / num_sectors_run, 2),
                     "us_per_sector": round(us / num_sectors_run, 2),
                     "share": round(us / total, 4) if total else 0.0})
    return rows, total / num_sectors_run


def stage_rows(prof, device, num_sectors_run, total_us):
    """Per-sector rows of the step's stages (``stage/<name>`` ranges,
    :mod:`polarstream.models.inference.stages`), in the order a sector runs them: the kernels
    (CUDA) or top-level operators (CPU) inside each range and their time, then what ran outside
    every range."""
    calls = {name: 0 for name in STAGES}
    times = {name: 0.0 for name in STAGES}
    for event in prof.events():
        if not event.name.startswith(STAGE_PREFIX):
            continue
        name = event.name[len(STAGE_PREFIX):]
        if device.type == "cuda":  # the kernels' own durations (a range's device total
            # counts a kernel again at every level above it)
            kernels = [k for e in _subtree(event) for k in e.kernels]
            calls[name] += len(kernels)
            times[name] += sum(k.duration for k in kernels)
        else:  # the operators' own time, as in the operator table (not the range's wall time)
            calls[name] += len(event.cpu_children)
            times[name] += sum(e.self_cpu_time_total for e in _subtree(event) if e is not event)
    rows = [{"stage": name, "calls_per_sector": round(calls[name] / num_sectors_run, 2),
             "us_per_sector": round(times[name] / num_sectors_run, 2),
             "share": round(times[name] / num_sectors_run / total_us, 4) if total_us else 0.0}
            for name in STAGES if calls[name]]
    outside = total_us - sum(times.values()) / num_sectors_run
    rows.append({"stage": "outside the stages", "calls_per_sector": None,
                 "us_per_sector": round(outside, 2),
                 "share": round(outside / total_us, 4) if total_us else 0.0})
    return rows


SHAPES_WIDTH = 90


def operator_rows(prof, num_sectors_run, total_us):
    """Per-sector rows of the operators that launched kernels (CUDA): each launching operator
    with its input shapes, its kernels' time and their names (most frequent first), largest
    first. Only dispatcher operators (namespaced names, ``aten::...``, ``polarstream::...``)
    count: the profiler also links some kernels to CUDA runtime calls (``cudaEventQuery``,
    ``INVALID``, ...), which would count them twice."""
    totals = {}
    for event in prof.events():
        if not event.kernels or "::" not in event.name:  # (the stage ranges have none)
            continue
        key = (event.name, str(event.input_shapes)[:SHAPES_WIDTH])
        entry = totals.setdefault(key, {"calls": 0, "us": 0.0, "kernels": collections.Counter()})
        entry["calls"] += 1
        entry["us"] += sum(k.duration for k in event.kernels)
        entry["kernels"].update(k.name.split("(")[0][-48:] for k in event.kernels)
    rows = [{"operator": name, "input_shapes": shapes,
             "calls_per_sector": round(e["calls"] / num_sectors_run, 2),
             "us_per_sector": round(e["us"] / num_sectors_run, 2),
             "share": round(e["us"] / num_sectors_run / total_us, 4) if total_us else 0.0,
             "kernels": "; ".join(f"{n}x {k}" for k, n in e["kernels"].most_common(3))}
            for (name, shapes), e in totals.items()]
    return sorted(rows, key=lambda r: -r["us_per_sector"])


def _subtree(event):
    """``event`` and every event under it (the device kernels, copies and memsets it and they
    launched are their ``kernels``)."""
    yield event
    for child in event.cpu_children:
        yield from _subtree(child)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_setup_arguments(parser, precision="bf16", result="sector_profile")
    parser.add_argument("--sweeps", type=int, default=2)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--compile-step", action="store_true",
                        help="the step under torch.compile (compiled in the warm-up)")
    parser.add_argument("--cudnn-benchmark", action="store_true",
                        help="torch.backends.cudnn.benchmark on (cuDNN times its algorithms)")
    add_checkpoint_argument(parser)
    args = parser.parse_args()
    torch.backends.cudnn.benchmark = args.cudnn_benchmark
    rows, summary = profile_sectors(torch.device(args.device), args.network, args.points,
                                    args.sectors, args.precision, args.sweeps, args.warmup,
                                    args.compile_step, args.checkpoint)
    print_table(rows[:args.top], [name_column(torch.device(args.device)), "calls_per_sector",
                                  "us_per_sector", "share"])
    print()
    print_table(summary["stages"], ["stage", "calls_per_sector", "us_per_sector", "share"])
    if "operators" in summary:
        print()
        print_table(summary["operators"][:args.top], ["operator", "input_shapes",
                                                      "calls_per_sector", "us_per_sector",
                                                      "share", "kernels"])
    printed = {k: v for k, v in summary.items() if k not in ("stages", "operators")}
    summary["cudnn_benchmark"] = args.cudnn_benchmark
    printed["cudnn_benchmark"] = args.cudnn_benchmark
    print(", ".join(f"{k}: {v}" for k, v in printed.items()))
    if args.json:
        write_json("sector_profile", torch.device(args.device), rows, summary)


def add_setup_arguments(parser, precision: str, result: str) -> None:
    """The arguments of :func:`static_setup` (--device, --network, --points, --sectors,
    --precision with default ``precision``), --top and --json (which writes
    benchmarks/results/<result>_<device>.json)."""
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--network", default="paper", choices=tuple(NETWORKS))
    parser.add_argument("--points", type=int, default=250_000)
    parser.add_argument("--sectors", type=int, default=32)
    parser.add_argument("--precision", default=precision, choices=tuple(PRECISIONS))
    parser.add_argument("--top", type=int, default=25, help="rows of the table (all in the JSON)")
    parser.add_argument("--json", action="store_true",
                        help=f"write benchmarks/results/{result}_<device>.json")


def static_setup(device, network, num_points, num_sectors, precision, checkpoint=None):
    """``(model, sectors, max_points)``: the inference form of the registry's ``network`` with
    random weights (or of ``checkpoint``'s trained network: :func:`common.benchmark_network`;
    bidirectional context, det + seg) in ``precision``, one lidar-like cloud of ``num_points``
    cut into ``num_sectors`` ``(index, points)`` on ``device``, and the most points of one
    sector."""
    cloud = lidar_like_cloud(num_points, num_extra=2).numpy()
    cloud[:, 4] = np.random.default_rng(0).choice(np.arange(10) * 0.05, len(cloud))
    model = inference_model(benchmark_network(network, num_sectors, checkpoint).to(device),
                            PRECISIONS[precision])
    sectors = [(s.sector, torch.from_numpy(cloud[s.indices]).to(device))
               for s in slice_points(cloud, num_sectors)]
    return model, sectors, max(points.shape[0] for _, points in sectors)


def profile_sectors(device, network, num_points, num_sectors, precision, sweeps, warmup,
                    compile_step=False, checkpoint=None):
    """(rows, summary): the kernel rows and the sector's kernel time against its graph time."""
    model, sectors, max_points = static_setup(device, network, num_points, num_sectors,
                                              precision, checkpoint)
    eager = StreamingRuntime(model, max_points=max_points, graphs=False,
                             compile_step=compile_step)
    stream(eager, sectors, warmup)
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device.type == "cuda"
                                           else [])
    with profile(activities=activities, record_shapes=device.type == "cuda") as prof:
        stream(eager, sectors, sweeps)
        synchronize(device)
    rows, kernel_us = kernel_rows(prof, device, sweeps * num_sectors)
    summary = {"device": device_name(device),
               "network": network if checkpoint is None else "the checkpoint's",
               "points": num_points,
               "sectors": num_sectors, "precision": precision,
               "weights": "random" if checkpoint is None else checkpoint,
               "compiled_step": compile_step,
               "profiled_us_per_sector": round(kernel_us, 2),
               "calls_per_sector": round(sum(r["calls_per_sector"] for r in rows), 1),
               "stages": stage_rows(prof, device, sweeps * num_sectors, kernel_us)}
    if device.type == "cuda":
        summary["operators"] = operator_rows(prof, sweeps * num_sectors, kernel_us)
    if device.type == "cuda":
        graphed = StreamingRuntime(model, max_points=max_points, compile_step=compile_step)
        stream(graphed, sectors, warmup)
        median = statistics.median(stream(graphed, sectors, max(sweeps, 5)))
        summary["graph_sector_median_us"] = round(median * 1e3, 2)
        summary["kernel_share_of_graph_sector"] = round(kernel_us / (median * 1e3), 3)
    return rows, summary


if __name__ == "__main__":
    main()
