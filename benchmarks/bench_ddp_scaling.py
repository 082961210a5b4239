"""Benchmark of data-parallel training throughput: the same ``polarstream train`` command under
``torchrun`` with 1, 2, 4 and 8 processes (one GPU each over NCCL, or CPU processes over gloo),
the per-process batch fixed.

For every process count: samples per second (processes x batch / median step wall time, after
the warm-up steps), the scaling efficiency against one process, the data loader's share of the
step wall time (``data_seconds`` / (``data_seconds`` + ``seconds``) of the main process's
``train_log.csv``) and what bounds the step: loading when that share is above one half, else
compute. NVLink multicast stays off (``NCCL_NVLS_ENABLE=0``).

Usage: python benchmarks/bench_ddp_scaling.py --dataroot data/synthetic-train [--processes 1 2 4 8]
       [--preset paper] [--sectors 4] [--batch-size 8] [--steps 30] [--warmup 10] [--workers 4]
       [--device cuda]
"""

import argparse
import csv
import os
import statistics
import subprocess
import sys
import tempfile

import torch

from common import print_table, write_json


def train_command(args, processes, out):
    """The torchrun command of one measurement."""
    return [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node",
            str(processes), "-m", "polarstream", "train", "--dataroot", args.dataroot, "--out", out,
            "--preset", args.preset, "--sectors", str(args.sectors), "--epochs", "1000",
            "--batch-size", str(args.batch_size), "--workers", str(args.workers), "--device",
            args.device, "--eval-every", "0", "--max-steps", str(args.warmup + args.steps),
            *(["--nsweeps", str(args.nsweeps)] if args.nsweeps else [])]


def measure(args, processes):
    """One row: throughput, loader share and bound of ``processes`` processes."""
    with tempfile.TemporaryDirectory() as out:
        environment = dict(os.environ, NCCL_NVLS_ENABLE="0",
                           OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"))
        result = subprocess.run(train_command(args, processes, out), capture_output=True,
                                text=True, env=environment)
        if result.returncode != 0:
            raise RuntimeError(f"{processes} processes failed:\n{result.stderr[-3000:]}")
        with open(os.path.join(out, "train_log.csv"), newline="") as f:
            steps = list(csv.DictReader(f))[args.warmup:]
    if not steps:
        raise RuntimeError(f"{processes} processes logged no step after the {args.warmup} warm-up "
                           "steps: the split is too small for --steps at this batch size")
    compute = statistics.median(float(s["seconds"]) for s in steps)
    data = statistics.median(float(s["data_seconds"]) for s in steps)
    wall = statistics.median(float(s["seconds"]) + float(s["data_seconds"]) for s in steps)
    share = data / (data + compute) if data + compute > 0 else 0.0
    return {"processes": processes, "steps": len(steps),
            "step_ms": round(wall * 1e3, 2), "compute_ms": round(compute * 1e3, 2),
            "data_ms": round(data * 1e3, 2),
            "samples_per_s": round(processes * args.batch_size / wall, 2),
            "loader_share": round(share, 3), "bound": "loading" if share > 0.5 else "compute"}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dataroot", required=True)
    parser.add_argument("--processes", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--sectors", type=int, default=4)
    parser.add_argument("--batch-size", type=int, default=8, help="per process")
    parser.add_argument("--steps", type=int, default=30, help="measured steps")
    parser.add_argument("--warmup", type=int, default=10, help="steps not measured")
    parser.add_argument("--workers", type=int, default=4, help="data loader workers per process")
    parser.add_argument("--nsweeps", type=int, help="sweeps per cloud (default: the preset's)")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = parser.parse_args()
    if args.device == "cuda":
        available = torch.cuda.device_count()
        skipped = [p for p in args.processes if p > available]
        if skipped:
            print(f"skipping {skipped} processes: {available} GPUs")
        args.processes = [p for p in args.processes if p <= available]
    rows = []
    for processes in args.processes:
        rows.append(measure(args, processes))
        print(rows[-1], flush=True)
    base = next((r for r in rows if r["processes"] == 1), None)
    for row in rows:
        row["efficiency"] = ("-" if base is None else
                             round(row["samples_per_s"] / (row["processes"] * base["samples_per_s"]), 3))
    print(f"{args.preset}, n = {args.sectors}, batch {args.batch_size} per process, "
          f"{args.device}; median of {args.steps} steps after {args.warmup}")
    print_table(rows, list(rows[0].keys()))
    write_json("bench_ddp_scaling", torch.device(args.device), rows, {"args": vars(args)})


if __name__ == "__main__":
    main()
