"""Host time of the static mode's sector outside its step: what the Python runtime costs per sector
around the network (det + seg, bidirectional context, union NMS, random weights).

For each sector count n, one lidar-like cloud (``--points``) is cut into n sectors and streamed by
``StreamingRuntime(inference form, max_points=P)``. The step (``StaticSector._run``: a CUDA graph
replay on a GPU, the eager step on a CPU) is timed by wrapping it, so that per sector

- ``call_us``: the wall time of ``process_sector`` until it returns (results not read);
- ``step_us``: the part inside the step (on a GPU only the replay's launch);
- ``outside_us``: the rest: argument checks, the rollback snapshot, the upload, the staging of
  the inputs, the result's queued copies and the bookkeeping;

and ``end_sweep_us`` per sweep (all results of the sweep read and merged). ``outside_us`` is
also split by part (``parts``, each timed by wrapping the callable: the rollback snapshot, the
argument checks, the stage timer's events, the upload, ``begin_sector``, the staging of the
step's inputs, the NMS's buffer flip, the queued host copy, the pending result and the commit;
``other`` is the rest: the runtime's own lines). Medians after ``--warmup`` sweeps. On a GPU, ``outside_us`` is host time the device may idle through when it
exceeds the step's device time; on a CPU it is the same host work, measured the same way (the
CPU copies of the inputs included). Usage::

    python benchmarks/bench_sector_host.py --device cpu --network small --points 8000 --json
"""

import argparse
import collections
import statistics
import time

import numpy as np
import torch

from common import device_name, print_table, synchronize, write_json
from profile_sector_step import static_setup
from polarstream.models.registry import NETWORKS
from polarstream.streaming import StreamingRuntime
from polarstream.streaming import runtime as runtime_module
from polarstream.streaming import static_sector as static_sector_module


class PartTimer:
    """Wall time spent in chosen callables: :meth:`wrap` replaces ``owner.name`` (a method of an
    instance, or a class a module refers to) by a timed wrapper, :meth:`take` returns the
    seconds per part since the last take, :meth:`restore` puts the callables back."""

    def __init__(self):
        self.seconds = collections.defaultdict(float)
        self._wrapped = []

    def wrap(self, owner, name: str, part: str) -> None:
        inner = getattr(owner, name)

        def timed(*args, **kwargs):
            started = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                self.seconds[part] += time.perf_counter() - started

        self._wrapped.append((owner, name, vars(owner).get(name, _NOT_OWN)))
        setattr(owner, name, timed)

    def take(self) -> dict:
        taken, self.seconds = dict(self.seconds), collections.defaultdict(float)
        return taken

    def restore(self) -> None:
        for owner, name, own in reversed(self._wrapped):
            if own is _NOT_OWN:
                delattr(owner, name)  # the class's method shows through again
            else:
                setattr(owner, name, own)
        self._wrapped = []


_NOT_OWN = object()


# The parts of a deferred sector outside its step (``StreamingRuntime._run_deferred_sector``), in
# call order: (owner's attribute path from the runtime, or a module, callable name, part).
PARTS = ((runtime_module, "StateSnapshot", "snapshot"),
         ("", "_check_sector", "checks"),
         ("timer", "start", "timer"), ("timer", "mark", "timer"),
         ("timer", "finish_later", "timer"),
         ("static", "upload", "upload"),
         ("static", "begin_sector", "begin_sector"),
         ("static", "_stage", "stage_inputs"),
         ("static.nms", "advance", "nms_advance"),
         (static_sector_module, "HostPack", "host_copy"),
         (runtime_module, "PendingSectorResult", "pending_result"),
         ("static", "commit", "commit"))


def _owner(runtime, path):
    if not isinstance(path, str):
        return path  # a module
    owner = runtime
    for name in filter(None, path.split(".")):
        owner = getattr(owner, name)
    return owner


def host_times(device, network, num_points, num_sectors, sweeps, warmup):
    """The row of one sector count: median microseconds per sector (call, step, outside, and
    ``parts``: the outside time by part, ``other`` the rest of it) and per sweep (end_sweep)."""
    model, sectors, max_points = static_setup(device, network, num_points, num_sectors, "fp32")
    runtime = StreamingRuntime(model, max_points=max_points)
    parts = PartTimer()
    parts.wrap(runtime.static, "_run", "step")
    for path, name, part in PARTS:
        parts.wrap(_owner(runtime, path), name, part)
    calls, ends, per_part = [], [], collections.defaultdict(list)
    try:
        for sweep in range(warmup + sweeps):
            synchronize(device)
            for index, points in sectors:
                parts.take()
                started = time.perf_counter()
                runtime.process_sector(points, index, np.eye(4))
                call = time.perf_counter() - started
                taken = parts.take()
                if sweep >= warmup:
                    calls.append(call)
                    step = taken.pop("step", 0.0)
                    per_part["step"].append(step)
                    per_part["outside"].append(call - step)
                    for part in dict.fromkeys(part for _, _, part in PARTS):
                        per_part[part].append(taken.get(part, 0.0))
                    per_part["other"].append(call - step - sum(taken.values()))
            synchronize(device)
            started = time.perf_counter()
            runtime.end_sweep()
            if sweep >= warmup:
                ends.append(time.perf_counter() - started)
    finally:
        parts.restore()

    def median_us(values):
        return round(statistics.median(values) * 1e6, 1)

    return {"sectors": num_sectors, "call_us": median_us(calls),
            "step_us": median_us(per_part.pop("step")),
            "outside_us": median_us(per_part.pop("outside")),
            "end_sweep_us": median_us(ends),
            "parts": {part: median_us(values) for part, values in per_part.items()}}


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
    print("\noutside the step by part, median us per sector (each part's own median, so they "
          "need not add up to outside_us):")
    names = list(rows[0]["parts"])
    print_table([{"sectors": r["sectors"], **r["parts"]} for r in rows], ["sectors", *names])
    if args.json:
        write_json("sector_host", device, rows, {"network": args.network, "points": args.points,
                                                 "sweeps": args.sweeps, "weights": "random"})
    return rows


if __name__ == "__main__":
    main()
