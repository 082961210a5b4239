"""``polarstream stream``: stream every sample of a split sector by sector through the runtime,
write devkit-format results and per-sector latencies, print the devkit scores and a latency table."""

import argparse

from polarstream.data.sector_counts import SECTOR_COUNTS
from polarstream.models.choices import (DEFAULT_NSWEEPS, PRECISION_NAMES, SWEEP_MEMORY_NSWEEPS,
                                        ContextMode)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataroot", default="data/synthetic",
                        help="nuScenes dataroot (default: %(default)s)")
    parser.add_argument("--version", default="v1.0-mini", help="dataset version (default: %(default)s)")
    parser.add_argument("--split", default="mini_val", help="devkit split (default: %(default)s)")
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
    parser.add_argument("--out", required=True, help="results folder")
    parser.add_argument("--device", choices=("cuda", "cpu"))
    parser.add_argument("--nsweeps", type=int,
                        help="sweeps per cloud (default: the checkpoint's training value; "
                             f"without one, {SWEEP_MEMORY_NSWEEPS} for STROBE's sweep memory and "
                             f"{DEFAULT_NSWEEPS} otherwise)")
    parser.add_argument("--seed", type=int, default=0, help="seed of a randomly initialised model")
    parser.add_argument("--cache-dir", help="sample index cache folder")


def main(args: argparse.Namespace) -> int:
    import torch
    from nuscenes import NuScenes

    from polarstream.data.index import require_tables
    from polarstream.eval.evaluate import format_summary
    from polarstream.models import ContextMode, MemoryMode, PolarStreamModel, paper_config
    from polarstream.models.inference import PRECISIONS, inference_model
    from polarstream.models.shipped_weights import (model_from_contents, read_model_file,
                                                    training_options)
    from polarstream.streaming.dataset_stream import (check_device, stream_and_score,
                                                      stream_nsweeps, streaming_dataset,
                                                      with_streaming)
    from polarstream.streaming.latency import format_latency

    check_device(args.device)
    require_tables(args.dataroot, args.version)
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
    if args.precision is not None:
        model = inference_model(model, PRECISIONS[args.precision],
                                channels_last=args.device == "cuda")
    nsweeps = stream_nsweeps(args.nsweeps, model.config, options)
    nusc = NuScenes(version=args.version, dataroot=args.dataroot, verbose=False)
    dataset = streaming_dataset(args.dataroot, args.version, args.split, model.config, nsweeps,
                                args.cache_dir, nusc)
    scores = stream_and_score(model, nusc, dataset, range(len(dataset)), args.out,
                              torch.device(args.device))
    print(format_summary(scores.metrics))
    print(format_latency(scores.latency))
    return 0
