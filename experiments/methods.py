"""The methods of the paper's comparisons, and the train -> stream -> score steps every experiment
script shares.

A method is a network of the registry (:data:`polarstream.models.registry.NETWORKS`) with a
context mode. Each is trained once with one schedule (the
same for every method of a run) and its weights are then streamed with every sector count asked
for; scores come from the devkit on the evaluation split, latencies from the runtime's per-sector
timings of the same stream.
"""

import argparse
import dataclasses
import json
import os
import sys
from dataclasses import dataclass
from typing import Dict, List, Optional

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from polarstream.models import ContextMode, ModelConfig, PolarStreamModel  # noqa: E402
from polarstream.models.checkpoint import load_model  # noqa: E402
from polarstream.models.registry import NETWORKS  # noqa: E402
from polarstream.streaming import dataset_stream as streaming  # noqa: E402
from polarstream.eval.evaluate import headline_metrics  # noqa: E402
from polarstream.train.state import load_training_state  # noqa: E402
from polarstream.train.trainer import (RESUME_MUST_MATCH, TrainOptions, train,  # noqa: E402
                                       with_preset_defaults)


@dataclass(frozen=True)
class Method:
    """The network ``preset`` (its narrow version for smoke runs) trained and streamed with
    ``context``."""

    name: str
    label: str
    preset: str
    context: ContextMode

    def network(self, small: bool) -> str:
        """The registry name trained: ``preset``, or its narrow version when ``small``."""
        return NETWORKS[self.preset].small if small else self.preset


METHODS = (
    Method("cartesian", "Cartesian pillars", "cartesian", ContextMode.NONE),
    Method("han", "Han et al.", "han", ContextMode.NONE),
    Method("strobe", "STROBE", "strobe", ContextMode.NONE),
    Method("polar", "Polar pillars", "paper", ContextMode.NONE),
    Method("cpx1", "PolarStream CPx1", "paper", ContextMode.TRAILING),
    Method("cpx2", "PolarStream CPx2", "paper", ContextMode.BIDIRECTIONAL),
)
METHOD_BY_NAME = {m.name: m for m in METHODS}


@dataclass(frozen=True)
class Schedule:
    """One training schedule, shared by every run of an experiment."""

    dataroot: str
    version: str = "v1.0-mini"
    train_split: str = "mini_train"
    val_split: str = "mini_val"
    epochs: int = 4
    batch_size: int = 4
    lr: float = 0.004
    workers: int = 2
    device: str = "cuda" if torch.cuda.is_available() else "cpu"
    seed: int = 0
    max_steps: Optional[int] = None
    small: bool = False  # the narrow presets on a coarse grid (smoke tests)
    cache_dir: Optional[str] = None


def add_schedule_arguments(parser: argparse.ArgumentParser) -> None:
    """The data, schedule and device options every experiment script takes."""
    parser.add_argument("--dataroot", required=True, help="nuScenes dataroot (synthetic or real)")
    parser.add_argument("--version", default="v1.0-mini")
    parser.add_argument("--train-split", default="mini_train")
    parser.add_argument("--val-split", default="mini_val")
    parser.add_argument("--out", required=True, help="folder of the runs, streams and results")
    parser.add_argument("--epochs", type=int, default=Schedule.epochs)
    parser.add_argument("--batch-size", type=int, default=Schedule.batch_size)
    parser.add_argument("--lr", type=float, default=Schedule.lr)
    parser.add_argument("--workers", type=int, default=Schedule.workers)
    parser.add_argument("--device", default=Schedule("").device, choices=("cuda", "cpu"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-steps", type=int, help="stop each training run early (smoke tests)")
    parser.add_argument("--small", action="store_true",
                        help="the narrow presets on a coarse grid (smoke tests, not the paper's network)")
    parser.add_argument("--cache-dir", help="sample index cache folder")


def schedule_from_args(args: argparse.Namespace) -> Schedule:
    return Schedule(dataroot=args.dataroot, version=args.version, train_split=args.train_split,
                    val_split=args.val_split, epochs=args.epochs, batch_size=args.batch_size,
                    lr=args.lr, workers=args.workers, device=args.device, seed=args.seed,
                    max_steps=args.max_steps, small=args.small, cache_dir=args.cache_dir)


def write_results(args: argparse.Namespace, name: str, rows: List[Dict], table: str) -> None:
    """``<out>/<name>.json`` (rows and the run's settings) and ``<out>/<name>.md``; prints the table."""
    with open(os.path.join(args.out, f"{name}.json"), "w") as f:
        json.dump({"device": args.device, "dataroot": args.dataroot, "small": args.small,
                   "epochs": args.epochs, "max_steps": args.max_steps, "rows": rows}, f, indent=2)
    with open(os.path.join(args.out, f"{name}.md"), "w") as f:
        f.write(table)
    print(table)


def train_method(method: Method, sectors: int, schedule: Schedule, out: str,
                 config: Optional[ModelConfig] = None) -> str:
    """Trains ``method`` sector-wise with ``sectors`` sectors (``config`` overrides the preset's
    network, for ablations); returns the final checkpoint. A finished run in ``out`` is reused."""
    checkpoint = os.path.join(out, "last.pt")
    options = TrainOptions(
        dataroot=schedule.dataroot, out=out, version=schedule.version, split=schedule.train_split,
        val_split=schedule.val_split, preset=method.network(schedule.small),
        sectors=sectors, context=method.context.value, epochs=schedule.epochs,
        batch_size=schedule.batch_size, lr=schedule.lr, workers=schedule.workers,
        device=schedule.device, eval_every=0, seed=schedule.seed, max_steps=schedule.max_steps,
        amp=schedule.device == "cuda", cache_dir=schedule.cache_dir)
    if os.path.exists(os.path.join(out, "summary.json")) and os.path.exists(checkpoint):
        _check_same_run(checkpoint, options, config)
        return checkpoint
    return train(options, config)["checkpoint"]


def _check_same_run(checkpoint: str, options: TrainOptions, config: Optional[ModelConfig]) -> None:
    """A finished run is reused only if it was trained with these options and this network."""
    state = load_training_state(checkpoint)
    wanted = dataclasses.asdict(with_preset_defaults(options))
    changed = [key for key in RESUME_MUST_MATCH + ("max_steps", "version")
               if state["options"].get(key) != wanted[key]]
    if config is not None and state["config"] != config.to_dict():
        changed.append("network")
    if changed:
        raise ValueError(f"{os.path.dirname(checkpoint)} holds a finished run with other "
                         f"{', '.join(changed)}: choose another --out or delete it")


def stream_and_score(model: PolarStreamModel, sectors: int, context: ContextMode,
                     schedule: Schedule, out: str, nusc, nsweeps: int) -> Dict[str, float]:
    """Streams the evaluation split through ``model`` run with ``sectors`` sectors and ``context``
    (:func:`polarstream.streaming.dataset_stream.stream_and_score`, results and ``latency.json`` in ``out``);
    returns mAP, NDS, mIoU, PQ (devkit) and the mean per-sector runtime and end-to-end latency
    (ms) of that stream."""
    streamed = streaming.with_streaming(model, sectors, context).to(schedule.device).eval()
    dataset = streaming.streaming_dataset(schedule.dataroot, schedule.version, schedule.val_split,
                                          streamed.config, nsweeps, schedule.cache_dir, nusc)
    scores = streaming.stream_and_score(streamed, nusc, dataset, range(len(dataset)), out,
                                        torch.device(schedule.device))
    return {**headline_metrics(scores.metrics),
            "sector_runtime_ms": scores.latency["sector_runtime_ms"],
            "end_to_end_ms": scores.latency["sector_end_to_end_ms"]}


def load_trained(checkpoint: str) -> PolarStreamModel:
    """The trained network of a checkpoint written by :func:`train_method`."""
    return load_model(checkpoint, default=None)
