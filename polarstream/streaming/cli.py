"""``polarstream stream``: stream sweeps sector by sector through the runtime and print a
per-sector latency table. With ``--dataroot``, every sample of a split: devkit-format results,
per-sector latencies and the devkit scores. With ``--points``, a folder of sweep files (no
nuScenes tables; docs/streaming.md gives the formats, units and frames): per sweep its boxes
(boxes/<name>.json), its points' labels (labels/<name>.npz), a summary line and, on request, a
picture (pictures/<name>.png or .gif)."""

import argparse
import os

from polarstream.data.sector_counts import SECTOR_COUNTS
from polarstream.models.choices import (DEFAULT_NSWEEPS, PRECISION_NAMES, SWEEP_MEMORY_NSWEEPS,
                                        ContextMode)

DATASET_DEFAULTS = {"dataroot": "data/synthetic", "version": "v1.0-mini", "split": "mini_val",
                    "cache_dir": None}
FOLDER_DEFAULTS = {"poses": None, "layout": "auto", "sweep_period": 0.05, "picture": None}
PICTURES_DIR = "pictures"


def max_points_argument(text: str):
    """``--max-points``: a positive integer, or ``auto`` (StreamingRuntime's growing buffers)."""
    if text == "auto":
        return text
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer or 'auto', got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--dataroot", default=DATASET_DEFAULTS["dataroot"],
                        help="nuScenes dataroot (default: %(default)s)")
    source.add_argument("--points", metavar="DIR",
                        help="stream this folder of sweep files instead (.bin in the nuscenes or "
                             "kitti layout, .npy or .pcd; one file per sweep, name order = time "
                             "order)")
    parser.add_argument("--version", default=DATASET_DEFAULTS["version"],
                        help="dataset version (default: %(default)s)")
    parser.add_argument("--split", default=DATASET_DEFAULTS["split"],
                        help="devkit split (default: %(default)s)")
    parser.add_argument("--poses", metavar="FILE",
                        help="with --points: one 4x4 world_from_lidar per sweep (.npy [S, 4, 4], "
                             "or text with 16 or 12 numbers per line); default: a static sensor")
    parser.add_argument("--layout", choices=("auto", "nuscenes", "kitti"),
                        default=FOLDER_DEFAULTS["layout"],
                        help="with --points: the .bin layout, nuscenes (x, y, z, intensity, ring) "
                             "or kitti (x, y, z, reflectance 0-1) (default: %(default)s, told "
                             "apart by the file sizes)")
    parser.add_argument("--sweep-period", type=float, default=FOLDER_DEFAULTS["sweep_period"],
                        metavar="S", help="with --points: seconds between sweeps (one revolution), "
                                          "for the time lags of accumulated sweeps and the "
                                          "sectors' capture time in the latency table "
                                          "(default: %(default)s)")
    parser.add_argument("--picture", choices=("png", "gif"),
                        help="with --points: also draw every sweep, a bird's-eye-view PNG of its "
                             "predicted classes and boxes or a GIF of its sectors arriving")
    parser.add_argument("--checkpoint", help="training or model checkpoint, or exported weights; "
                                             "a randomly initialised paper network when omitted")
    parser.add_argument("--sectors", type=int, choices=SECTOR_COUNTS,
                        help="sectors per sweep (default: the checkpoint's own; 1 without one)")
    parser.add_argument("--context", choices=[m.value for m in ContextMode],
                        help="context padding (default: the checkpoint's own; bidirectional "
                             "without one)")
    parser.add_argument("--precision", choices=sorted(PRECISION_NAMES),
                        help="run the inference form (folded norms, stored undistortion, "
                             "channels_last on CUDA) in this precision; default: the network as "
                             "trained, float32. Not for the baselines with a memory (han, strobe): "
                             "the inference form does not cover it")
    parser.add_argument("--max-points", type=max_points_argument, metavar="P",
                        help="the runtime's static mode: each sector runs as one step over fixed "
                             "buffers for at most P points (replayed from CUDA graphs on a GPU, "
                             "nothing read back per sector); P must cover the largest sector, or "
                             "'auto': the buffers grow to the next power of two whenever a "
                             "sector needs it (that sector takes the graph capture). It runs the "
                             "inference form: in --precision, float32 without it. Default: the "
                             "staged runtime. Not for the baselines with a memory")
    parser.add_argument("--compile-step", action="store_true",
                        help="with --max-points: compile the step with torch.compile before its "
                             "graphs are captured (fewer, fused kernels; the first sectors take "
                             "the compile time, about a minute)")
    parser.add_argument("--out", required=True, help="results folder")
    parser.add_argument("--device", choices=("cuda", "cpu"))
    parser.add_argument("--nsweeps", type=int,
                        help="sweeps per cloud (default: the checkpoint's training value; "
                             f"without one, {SWEEP_MEMORY_NSWEEPS} for STROBE's sweep memory and "
                             f"{DEFAULT_NSWEEPS} otherwise)")
    parser.add_argument("--seed", type=int, default=0, help="seed of a randomly initialised model")
    parser.add_argument("--cache-dir", help="sample index cache folder of a --dataroot dataset")


def check_source_options(args: argparse.Namespace) -> None:
    """Options of the other source than the one streamed are mistakes, not silently ignored."""
    unused = FOLDER_DEFAULTS if args.points is None else DATASET_DEFAULTS
    given = [name for name, default in unused.items() if getattr(args, name) != default]
    if given:
        flags = ", ".join("--" + name.replace("_", "-") for name in given)
        raise ValueError(f"{flags}: " + ("only with --points" if args.points is None
                                         else "for a --dataroot dataset, not with --points"))


def streaming_model(args: argparse.Namespace):
    """The network to stream (float32 or the inference form) on ``args.device``, and its sweeps
    per cloud."""
    import torch

    from polarstream.models import MemoryMode, PolarStreamModel, paper_config
    from polarstream.models.inference import PRECISIONS, inference_model
    from polarstream.models.shipped_weights import (model_from_contents, read_model_file,
                                                    training_options)
    from polarstream.streaming.dataset_stream import stream_nsweeps, with_streaming

    torch.manual_seed(args.seed)
    if args.checkpoint is None:
        model, options = PolarStreamModel(paper_config(
            args.sectors or 1, args.context or ContextMode.BIDIRECTIONAL)), {}
    else:
        contents = read_model_file(args.checkpoint)
        model = model_from_contents(contents, args.checkpoint).model
        options = training_options(contents)
    if args.precision is not None and model.config.memory != MemoryMode.NONE:
        raise ValueError("--precision: the inference form does not cover the "
                         f"{model.config.memory.value} memory of this network (a han / strobe "
                         "baseline); stream it without --precision")
    sectors = args.sectors or model.config.num_sectors
    context = ContextMode(args.context or model.config.context)
    model = with_streaming(model, sectors, context).to(args.device).eval()
    if args.precision is not None or args.max_points is not None:
        # the static mode runs the inference form (its bounded pillar index, no read-back)
        model = inference_model(model, PRECISIONS[args.precision or "fp32"],
                                channels_last=args.device == "cuda")
    return model, stream_nsweeps(args.nsweeps, model.config, options)


def stream_split(args: argparse.Namespace, model, nsweeps: int) -> None:
    import torch
    from nuscenes import NuScenes

    from polarstream.data.index import require_tables
    from polarstream.eval.evaluate import check_split_scenes, format_summary
    from polarstream.streaming.dataset_stream import stream_and_score, streaming_dataset
    from polarstream.streaming.latency import format_latency

    require_tables(args.dataroot, args.version)
    nusc = NuScenes(version=args.version, dataroot=args.dataroot, verbose=False)
    check_split_scenes(nusc, args.split, name="--split")  # before streaming, not after it
    dataset = streaming_dataset(args.dataroot, args.version, args.split, model.config, nsweeps,
                                args.cache_dir, nusc)
    scores = stream_and_score(model, nusc, dataset, range(len(dataset)), args.out,
                              torch.device(args.device), max_points=args.max_points,
                              compile_step=args.compile_step)
    print(format_summary(scores.metrics))
    print(format_latency(scores.latency))


def stream_points(args: argparse.Namespace, model, nsweeps: int) -> None:
    """Streams the folder ``args.points``; prints a line per sweep and the latency table."""
    from polarstream.demo.animation import SweepRecorder
    from polarstream.streaming import StreamingRuntime
    from polarstream.streaming.folder_stream import folder_sweeps, stream_sweep
    from polarstream.streaming.latency import format_latency, latency_summary

    runtime = StreamingRuntime(model, sweep_period_ms=args.sweep_period * 1e3,
                               max_points=args.max_points, compile_step=args.compile_step)
    records = []
    for sweep in folder_sweeps(args.points, args.poses, args.layout, nsweeps, args.sweep_period):
        recorder = SweepRecorder(sweep.points, sweep.num_own) if args.picture else None
        result = stream_sweep(runtime, sweep, args.out, recorder)
        timings = [t.as_dict() for t in result.timings]
        records += timings
        line = (f"{sweep.name}: {sweep.num_own} points ({len(sweep.points)} with earlier sweeps), "
                f"{result.detections.boxes.shape[0]} boxes, "
                f"{sum(t['runtime'] for t in timings):.1f} ms")
        if recorder is not None:
            line += f", {write_picture(args, model.config, sweep, recorder)}"
        print(line, flush=True)
    print(format_latency(latency_summary(records, model.config.num_sectors)))


def write_picture(args: argparse.Namespace, config, sweep, recorder) -> str:
    """``pictures/<name>.png`` (the finished sweep) or ``.gif`` (its sectors) of ``sweep``."""
    from polarstream.demo.animation import grid_reach, write_sweep_gif, write_sweep_png

    os.makedirs(os.path.join(args.out, PICTURES_DIR), exist_ok=True)
    path = os.path.join(args.out, PICTURES_DIR, f"{sweep.name}.{args.picture}")
    title = f"{sweep.name}: n={config.num_sectors} {config.context.value}, {args.device}"
    if args.picture == "gif":
        return write_sweep_gif(recorder.frames, config.num_sectors, grid_reach(config.grid), path,
                               title)
    return write_sweep_png(sweep.points[:sweep.num_own, :2], recorder.prediction(), None,
                           grid_reach(config.grid), path, f"{title}: finished sweep")


def main(args: argparse.Namespace) -> int:
    from polarstream.streaming.dataset_stream import check_device

    check_device(args.device)
    check_source_options(args)
    if args.compile_step and args.max_points is None:
        raise ValueError("--compile-step: only with --max-points (the static mode)")
    model, nsweeps = streaming_model(args)
    if args.points is None:
        stream_split(args, model, nsweeps)
    else:
        stream_points(args, model, nsweeps)
    return 0
