"""Where a training step's time goes: device-busy share, host synchronisations and the kernels
(or CPU operators) that dominate one optimiser step of ``polarstream train``.

The batches of ``--warmup + 2 * --steps`` steps are loaded first (``--workers`` loader workers), so
loading is not in the times. Then the steps run one after the other through
:class:`~polarstream.train.trainer.Trainer` (the command's own model, loss, optimiser and
schedule): the warm-up steps untimed, the timed steps each between two device
synchronisations, then the same number of steps under ``torch.profiler``. Reported: the median
step wall time, the device's kernel time per step (CUDA: the profiled kernels, memsets and
copies), the busy share (kernel time / wall time: well below one means the host bounds the step,
launching kernels or waiting on read-backs), the host synchronisations per step (CUDA:
``torch.cuda.set_sync_debug_mode`` warnings, one per read-back), and the top rows by device self
time (CPU operators by self time on a CPU). Usage::

    python benchmarks/profile_train_step.py --dataroot data/synthetic-train --device cuda --json
"""

import argparse
import statistics
import tempfile
import time
import warnings
from typing import Dict, List, Sequence

import torch
from torch.profiler import ProfilerActivity, profile
from torch.utils.data import DataLoader

from common import device_name, print_table, synchronize, write_json
from profile_sector_step import kernel_rows, name_column
from polarstream.train.batches import TrainingCollate
from polarstream.train.distributed import setup_processes
from polarstream.train.options import TrainOptions
from polarstream.train.trainer import Trainer


def loaded_batches(trainer: Trainer, count: int, workers: int) -> List[Dict]:
    """``count`` training batches of epoch 0, collated on the host (the split's batches over
    again when it has fewer)."""
    keys = [(0, int(i)) for i in trainer._epoch_order(0)]
    size = trainer.options.batch_size
    plan = [keys[start:start + size] for start in range(0, len(keys) - size + 1, size)]
    if not plan:
        raise SystemExit(f"the split has fewer than --batch-size {size} samples")
    loader = DataLoader(trainer.train_set, batch_sampler=plan[:count], num_workers=workers,
                        collate_fn=TrainingCollate(trainer.model.config),
                        pin_memory=trainer.info.device.type == "cuda")
    loaded = list(loader)
    return [loaded[i % len(loaded)] for i in range(count)]


def host_syncs_per_step(trainer: Trainer, batches: Sequence[Dict]) -> float:
    """Read-backs per step, counted by ``torch.cuda.set_sync_debug_mode`` (CUDA only)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        try:
            for batch in batches:
                trainer.step(batch)
        finally:
            torch.cuda.set_sync_debug_mode("default")
        synchronize(trainer.info.device)
    syncs = [w for w in caught if "synchroniz" in str(w.message)]
    return len(syncs) / len(batches)


def profile_train(options: TrainOptions, steps: int, warmup: int, workers: int):
    """(rows, summary) of ``steps`` timed and ``steps`` profiled steps of the run ``options``
    describes (its ``out`` is not written), after ``warmup`` steps."""
    trainer = Trainer(options, setup_processes(options.device))
    device = trainer.info.device
    batches = loaded_batches(trainer, warmup + 2 * steps, workers)
    for batch in batches[:warmup]:
        trainer.step(batch)
    walls = []
    for batch in batches[warmup:warmup + steps]:
        synchronize(device)
        started = time.perf_counter()
        trainer.step(batch)
        synchronize(device)
        walls.append((time.perf_counter() - started) * 1e3)
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device.type == "cuda"
                                           else [])
    with profile(activities=activities) as prof:
        for batch in batches[warmup + steps:]:
            trainer.step(batch)
        synchronize(device)
    rows, busy_us = kernel_rows(prof, device, steps)
    syncs = (host_syncs_per_step(trainer, batches[warmup:warmup + steps])
             if device.type == "cuda" else None)
    wall = statistics.median(walls)
    summary = {"device": device_name(device), "preset": options.preset,
               "sectors": options.sectors, "context": trainer.model.config.context.value,
               "batch_size": options.batch_size, "amp": options.amp, "steps": steps,
               "step_wall_ms": round(wall, 2),
               "step_wall_max_ms": round(max(walls), 2),
               "busy_ms_per_step": round(busy_us / 1e3, 2),
               "busy_share": round(busy_us / 1e3 / wall, 3) if device.type == "cuda" else None,
               "host_syncs_per_step": syncs,
               "calls_per_step": round(sum(r["calls_per_sector"] for r in rows), 1)}
    for row in rows:
        row["calls_per_step"] = row.pop("calls_per_sector")
        row["us_per_step"] = row.pop("us_per_sector")
    return rows, summary


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dataroot", required=True)
    parser.add_argument("--version", default="v1.0-mini")
    parser.add_argument("--split", default="mini_train")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--sectors", type=int, default=4)
    parser.add_argument("--context", default=None, help="default: the preset's")
    parser.add_argument("--nsweeps", type=int, default=None, help="default: the preset's")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--amp", action=argparse.BooleanOptionalAction, default=None,
                        help="bf16 autocast (default, as for train: on for cuda, off for cpu)")
    parser.add_argument("--steps", type=int, default=10, help="timed steps (and profiled steps)")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--workers", type=int, default=4, help="loader workers (before timing)")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--cudnn-benchmark", action="store_true",
                        help="torch.backends.cudnn.benchmark on (cuDNN times its algorithms for "
                             "each conv shape; the canvases' shapes are fixed per sector count)")
    parser.add_argument("--top", type=int, default=25, help="rows of the table (all in the JSON)")
    parser.add_argument("--json", action="store_true",
                        help="write benchmarks/results/train_step_profile_<device>.json")
    args = parser.parse_args()
    torch.backends.cudnn.benchmark = args.cudnn_benchmark
    with tempfile.TemporaryDirectory() as out:
        options = TrainOptions(dataroot=args.dataroot, out=out, version=args.version,
                               split=args.split, preset=args.preset, sectors=args.sectors,
                               context=args.context, nsweeps=args.nsweeps,
                               batch_size=args.batch_size, workers=0, device=args.device,
                               eval_every=0,
                               amp=args.device == "cuda" if args.amp is None else args.amp)
        rows, summary = profile_train(options, args.steps, args.warmup, args.workers)
    summary["cudnn_benchmark"] = args.cudnn_benchmark
    device = torch.device(args.device)
    print_table(rows[:args.top], [name_column(device), "calls_per_step", "us_per_step", "share"])
    print(", ".join(f"{k}: {v}" for k, v in summary.items()))
    if args.json:
        write_json("train_step_profile", device, rows, summary)


if __name__ == "__main__":
    main()
