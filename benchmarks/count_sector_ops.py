"""Operators one sector of the static mode dispatches, by call site: how many launches a sector
costs, measurable on any device (det + seg, bidirectional context, random weights of the
registry's network).

The sectors of one lidar-like cloud (``--points``, default 250k, cut into ``--sectors``) are
streamed by ``StreamingRuntime(inference form, max_points=P, graphs=False)`` (the step run
eagerly: the operators a graph replay launches, plus those outside it). After ``--warmup``
sweeps, one sweep runs under a ``TorchDispatchMode`` that counts every ATen and polarstream
operator except views, allocations and size queries (each counted one launches at least one
kernel on a GPU), per sector and by the two innermost polarstream frames that called it; the
summary also counts those dispatched outside the step (``StaticSector._run``, timed by wrapping
it): on a GPU they are launched one by one, outside the graph. ``--runtime eager`` counts the
default runtime instead (``StreamingRuntime(inference form)``: stage by stage, every operator
launched one by one; no step, so nothing is counted as outside it). Usage::

    python benchmarks/count_sector_ops.py --device cpu --sectors 32 --top 30 --json
    python benchmarks/count_sector_ops.py --device cpu --sectors 32 --runtime eager
"""

import argparse
import collections
import os
import traceback

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from common import device_name, print_table, write_json
from polarstream.streaming import StreamingRuntime
from profile_sector_step import add_setup_arguments, static_setup, stream

# Operators that launch nothing: views, allocations, metadata (and the profiler's ranges).
NOT_LAUNCHES = {
    "view", "_unsafe_view", "as_strided", "as_strided_", "slice", "select", "unsqueeze",
    "squeeze", "expand", "reshape", "_reshape_alias", "transpose", "permute", "t", "alias",
    "narrow", "split", "split_with_sizes", "unbind", "unfold", "detach", "lift_fresh", "empty",
    "empty_strided", "empty_like", "new_empty", "new_empty_strided", "resize_", "resolve_conj",
    "resolve_neg", "sym_size", "sym_stride", "sym_numel", "sym_storage_offset", "is_contiguous",
    "_local_scalar_dense"}
PACKAGE = os.sep + "polarstream" + os.sep


class OperatorCounter(TorchDispatchMode):
    """Counts the launching operators dispatched under it, by (operator, call site)."""

    def __init__(self):
        super().__init__()
        self.counts = collections.Counter()
        self.in_step = False  # set while the step runs
        self.outside_step = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = func.__name__.split(".")[0]
        if name not in NOT_LAUNCHES and func.namespace != "profiler":  # the stage ranges
            frames = [f for f in traceback.extract_stack()[:-1] if PACKAGE in f.filename
                      and os.sep + "benchmarks" + os.sep not in f.filename]
            site = " < ".join(f"{f.filename.rsplit(PACKAGE, 1)[-1]}:{f.lineno}"
                              for f in reversed(frames[-2:]))
            self.counts[(f"{func.namespace}::{name}", site)] += 1
            self.outside_step += not self.in_step
        return func(*args, **(kwargs or {}))


def count_sector_ops(device, network, num_points, num_sectors, precision, warmup,
                     runtime_kind="static"):
    """(rows, summary): operators per sector by call site, most frequent first, of the static
    mode (``runtime_kind`` "static") or of the default runtime ("eager")."""
    model, sectors, max_points = static_setup(device, network, num_points, num_sectors,
                                              precision)
    static = runtime_kind == "static"
    runtime = (StreamingRuntime(model, max_points=max_points, graphs=False) if static
               else StreamingRuntime(model))
    stream(runtime, sectors, warmup)
    counter = OperatorCounter()
    if static:
        step = runtime.static._run

        def counted_step(parity):
            counter.in_step = True
            try:
                return step(parity)
            finally:
                counter.in_step = False

        runtime.static._run = counted_step
    with counter:
        stream(runtime, sectors, 1)
    rows = [{"operator": op, "site": site, "calls_per_sector": round(n / num_sectors, 2)}
            for (op, site), n in counter.counts.most_common()]
    summary = {"device": device_name(device), "runtime": runtime_kind, "network": network,
               "points": num_points, "sectors": num_sectors, "precision": precision,
               "weights": "random",
               "operators_per_sector": round(sum(counter.counts.values()) / num_sectors, 2)}
    if static:
        summary["outside_step_per_sector"] = round(counter.outside_step / num_sectors, 2)
    return rows, summary


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_setup_arguments(parser, precision="fp32", result="sector_ops")
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--runtime", choices=("static", "eager"), default="static",
                        help="the static mode (default) or the default, stage-by-stage runtime "
                             "(--json then writes sector_ops_eager_<device>.json)")
    args = parser.parse_args()
    rows, summary = count_sector_ops(torch.device(args.device), args.network, args.points,
                                     args.sectors, args.precision, args.warmup, args.runtime)
    print_table(rows[:args.top], ["calls_per_sector", "operator", "site"])
    print(", ".join(f"{k}: {v}" for k, v in summary.items()))
    if args.json:
        name = "sector_ops" if args.runtime == "static" else "sector_ops_eager"
        write_json(name, torch.device(args.device), rows, summary)


if __name__ == "__main__":
    main()
