"""Benchmark of the CPU NMS under oversubscription: more OpenMP threads than free cores.

A deployed CPU fallback shares its cores with the data loader and the rest of the stack, so its
OpenMP threads often outnumber the free cores. Each parallel region then costs a barrier that
waits for a descheduled thread. The case: N disjoint boxes (every box is kept, the worst case for
a kernel that opens a region per kept box), run by ``nms_bev`` and ``stateful_nms`` with 1 and
with T threads, all pinned to ONE core, spin-waiting barriers (OMP_WAIT_POLICY=ACTIVE). Goal:
T threads on one core cost at most 1.5x one thread.

Each measurement runs in a fresh process, because the OpenMP runtime reads its wait policy once.

Usage: python benchmarks/bench_nms_threads.py [--boxes 1500 20000] [--threads 2 4] [--repeats 5]
"""

import argparse
import json
import os
import subprocess
import sys

import torch

from common import print_table, write_json

TIMING = """
import json, os, sys, time
os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
import torch
from polarstream.ops import nms_bev, stateful_nms
n, threads, repeats = map(int, sys.argv[1:])
torch.set_num_threads(threads)
boxes = torch.zeros(n, 5)
boxes[:, 0] = torch.arange(n) * 3.0
boxes[:, 2:4] = 1.0
scores = torch.rand(n, generator=torch.Generator().manual_seed(0))
half = n // 2
ops = {"nms_bev": lambda: nms_bev(boxes, scores, 0.1),
       "stateful_nms": lambda: stateful_nms(boxes[:half], scores[:half], None, boxes[half:],
                                            scores[half:], None, 0.1)}
best = {}
for name, fn in ops.items():
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    times.sort()
    best[name] = times[len(times) // 2] * 1e3
print(json.dumps(best))
"""


def timed(boxes, threads, repeats):
    """{op: median ms} of one fresh process pinned to one core."""
    env = dict(os.environ, OMP_WAIT_POLICY="ACTIVE", PYTHONPATH=os.pathsep.join(sys.path))
    result = subprocess.run([sys.executable, "-c", TIMING, str(boxes), str(threads), str(repeats)],
                            env=env, check=True, capture_output=True, text=True)
    return json.loads(result.stdout.splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--boxes", type=int, nargs="+", default=[1500, 20000])
    parser.add_argument("--threads", type=int, nargs="+", default=[2, 4])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    if not hasattr(os, "sched_setaffinity"):
        parser.error("needs CPU affinity (Linux)")
    rows = []
    for n in args.boxes:
        one = timed(n, 1, args.repeats)
        for threads in args.threads:
            many = timed(n, threads, args.repeats)
            for op in one:
                rows.append({"op": op, "boxes": n, "threads": threads,
                             "one_thread_ms": round(one[op], 3), "threads_ms": round(many[op], 3),
                             "ratio": round(many[op] / one[op], 2)})
                print(rows[-1], flush=True)
    print("CPU NMS, all threads pinned to one core, OMP_WAIT_POLICY=ACTIVE (median ms); goal: ratio <= 1.5")
    print_table(rows, list(rows[0].keys()))
    write_json("bench_nms_threads", torch.device("cpu"), rows, {"args": vars(args)})


if __name__ == "__main__":
    main()
