"""The paper's streaming table (Tab. 1, with the CPx1 rows of Tab. 3): PQ, mIoU, mAP and NDS of
every streaming method for n = 1, 2, 4, 8, 16, 32 sectors, beside the paper's nuScenes numbers.

Every method is trained once, sector-wise with ``--train-sectors`` sectors and the same schedule
(``--epochs``, ``--batch-size``, ``--lr``), then its weights stream the evaluation split with each
n of ``--sectors`` (``--train-per-n`` trains one model per n instead, as the paper does). Scores
are the devkit's; per-sector runtimes come from the same streams (device of ``--device``). Writes
``<out>/table.json`` (rows for ``latency_figure.py``) and ``<out>/table.md``. On the synthetic
world the numbers are not nuScenes numbers: the paper's columns are printed for orientation only.

Usage: python experiments/streaming_table.py --dataroot data/synthetic --out runs/table
       [--methods cartesian han strobe polar cpx1 cpx2] [--sectors 1 2 4 8 16 32]
       [--train-sectors 4 | --train-per-n] [--epochs 4] [--device cuda] [--small --max-steps N]
"""

import argparse
import os
from typing import Dict, List

from nuscenes import NuScenes

from methods import (METHOD_BY_NAME, METHODS, add_schedule_arguments, load_trained,
                     schedule_from_args, stream_and_score, train_method, write_results)
from paper_reference import SECTORS, STREAMING_TABLE
from polarstream.models.registry import preset_defaults

METRICS = ("PQ", "mIoU", "mAP", "NDS")


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_schedule_arguments(parser)
    parser.add_argument("--methods", nargs="+", default=[m.name for m in METHODS],
                        choices=[m.name for m in METHODS])
    parser.add_argument("--sectors", type=int, nargs="+", default=list(SECTORS), choices=SECTORS)
    parser.add_argument("--train-sectors", type=int, default=4, choices=SECTORS,
                        help="sectors of the one training run per method (default: %(default)s)")
    parser.add_argument("--train-per-n", action="store_true",
                        help="train one model per method and n instead")
    return parser.parse_args(argv)


def run(args: argparse.Namespace) -> List[Dict]:
    """Trains and streams every (method, n); returns one row per pair."""
    schedule = schedule_from_args(args)
    nusc = NuScenes(version=args.version, dataroot=args.dataroot, verbose=False)
    rows = []
    for name in args.methods:
        method = METHOD_BY_NAME[name]
        nsweeps = preset_defaults(method.network(args.small))["nsweeps"]
        trained = {}
        for n in args.sectors:
            train_n = n if args.train_per_n else args.train_sectors
            if train_n not in trained:
                run_dir = os.path.join(args.out, "runs", f"{name}_n{train_n}")
                trained[train_n] = load_trained(train_method(method, train_n, schedule, run_dir))
            out = os.path.join(args.out, "streams", f"{name}_train{train_n}_n{n}")
            scores = stream_and_score(trained[train_n], n, method.context, schedule, out, nusc,
                                      nsweeps)
            rows.append({"method": name, "label": method.label, "sectors": n,
                         "train_sectors": train_n, **scores})
            print(f"{method.label:18s} n={n:2d}  " + "  ".join(
                f"{k} {scores[k]:.4f}" for k in METRICS) + f"  {scores['sector_runtime_ms']:.2f} ms/sector")
    return rows


def markdown(rows: List[Dict], sectors: List[int], device: str, dataroot: str) -> str:
    """One table per metric: ours (percent) and the paper's, methods by n."""
    lines = [f"Data: `{dataroot}` (not nuScenes unless it is a real nuScenes copy); device: "
             f"{device}. Paper: the authors' nuScenes validation numbers, for orientation only."]
    for metric in METRICS:
        lines += ["", f"### {metric} (ours / paper)", "",
                  "| method | " + " | ".join(f"n={n}" for n in sectors) + " |",
                  "|---|" + "---:|" * len(sectors)]
        for name in dict.fromkeys(r["method"] for r in rows):
            cells = []
            for n in sectors:
                ours = next((r[metric] for r in rows if r["method"] == name and r["sectors"] == n), None)
                paper = STREAMING_TABLE[name][metric][SECTORS.index(n)]
                cells.append(f"{'-' if ours is None else f'{100 * ours:.1f}'} / "
                             f"{'-' if paper is None else f'{paper:.1f}'}")
            lines.append(f"| {METHOD_BY_NAME[name].label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    args = parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    rows = run(args)
    write_results(args, "table", rows, markdown(rows, args.sectors, args.device, args.dataroot))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
