"""What ``polarstream export`` does (``polarstream.export.cli`` holds its options): the weights
file, the scores of its float32 restoration on the split (and on the demo's key frames, and with
other sector counts), and the record."""

import argparse
import os
import platform
import shlex
import sys
import tempfile
import time

import torch

from polarstream.data.index import require_tables
from polarstream.demo.data import dataset_recipe
from polarstream.demo.scoring import spread_samples
from polarstream.eval.evaluate import headline_metrics
from polarstream.export.record import missing_fields, write_record
from polarstream.models.choices import SHIPPED_WEIGHTS
from polarstream.models.config import MemoryMode
from polarstream.models.shipped_weights import (is_weights_file, load_any_model,
                                                model_from_contents, plain_metadata, read_model_file,
                                                training_options, weights_contents, write_weights)
from polarstream.streaming.dataset_stream import (check_device, sample_tokens, stream_and_score,
                                                  stream_nsweeps, streaming_dataset,
                                                  with_streaming)
from polarstream.streaming.latency import format_latency


def export_package(args: argparse.Namespace) -> int:
    """``--format aoti``: the sector package of ``--checkpoint`` (docs/deployment.md)."""
    from polarstream.export.sector_package import write_sector_package
    from polarstream.models.inference import PRECISIONS

    check_device(args.device)
    if args.out is None or not args.out.endswith('.pt2'):
        raise ValueError('--out: --format aoti writes an AOTInductor package, a .pt2 file')
    if os.path.exists(args.out) and not args.overwrite:
        raise FileExistsError(f'{args.out} exists; pass --overwrite to replace it')
    model = load_any_model(args.checkpoint).model
    if model.config.memory != MemoryMode.NONE:
        raise ValueError(f'--checkpoint: a network with a streaming memory '
                         f'({model.config.memory.value}) cannot be packaged; only context '
                         'padding is kept outside the package')
    device = torch.device(args.device or 'cpu')
    started = time.perf_counter()
    metadata = write_sector_package(model, args.out, PRECISIONS[args.precision], device)
    print(f"wrote {args.out} ({os.path.getsize(args.out) / 1e6:.1f} MB, {args.precision} on "
          f"{device.type}, n={metadata['num_sectors']} {metadata['context']} context) and "
          f"{args.out}.json in {time.perf_counter() - started:.0f} s")
    return 0


def export_weights(args: argparse.Namespace) -> int:
    from nuscenes import NuScenes

    from polarstream.eval.evaluate import format_summary

    check_device(args.device)
    args.out = args.out or SHIPPED_WEIGHTS
    if min(args.demo_samples) < 0:
        raise ValueError('--demo-samples must be >= 0')
    record_path = args.record or os.path.splitext(args.out)[0] + '.json'
    for path in (args.out, record_path):
        if os.path.exists(path) and not args.overwrite:
            raise FileExistsError(f'{path} exists; pass --overwrite to replace it')
    require_tables(args.dataroot, args.version)
    contents = read_model_file(args.checkpoint)
    if is_weights_file(contents):
        raise ValueError(f'{args.checkpoint} is already an exported weights file')
    weights = weights_contents(model_from_contents(contents, args.checkpoint).model)
    device = torch.device(args.device or ('cuda' if torch.cuda.is_available() else 'cpu'))
    shipped = model_from_contents(weights, args.out).model.to(device)  # what users will load
    config = shipped.config
    options = training_options(contents)
    nsweeps = stream_nsweeps(args.nsweeps, config, options)

    nusc = NuScenes(version=args.version, dataroot=args.dataroot, verbose=False)
    dataset = streaming_dataset(args.dataroot, args.version, args.split, config, nsweeps,
                                args.cache_dir, nusc)

    def evaluate(indices, out):
        started = time.perf_counter()
        scores = stream_and_score(shipped, nusc, dataset, indices, out, device)
        entry = {'split': args.split, 'samples': len(indices), 'split_samples': len(dataset),
                 'sample_tokens': sample_tokens(dataset, indices), 'sectors': config.num_sectors,
                 'context': config.context.value, 'nsweeps': nsweeps, 'device': device.type,
                 'device_name': device_name(device),
                 'seconds': round(time.perf_counter() - started, 1),
                 'scores': headline_metrics(scores.metrics), 'metrics': scores.metrics,
                 'latency': scores.latency}
        return entry, scores

    split_indices = spread_samples(dataset, args.max_samples)
    demo_indices = []  # one list of key frames per distinct demo default
    for indices in (spread_samples(dataset, n) for n in sorted(args.demo_samples) if n):
        if indices not in demo_indices:
            demo_indices.append(indices)
    with tempfile.TemporaryDirectory() as scratch:
        evaluation, scores = evaluate(split_indices, args.results or os.path.join(scratch, 'split'))
        demos = [evaluation if indices == split_indices
                 else evaluate(indices, os.path.join(scratch, f'demo_{len(indices)}'))[0]
                 for indices in demo_indices]
        by_sectors = [evaluate_with_sectors(shipped, n, nusc, dataset, split_indices,
                                            os.path.join(scratch, f'n{n}'), device)
                      for n in args.sector_counts]

    metadata = plain_metadata({
        'command': args.train_command, 'card': args.card, 'duration_s': args.duration_s,
        'data': dataset_recipe(args.dataroot, args.version),
        'training': {'seed': options.get('seed'), 'checkpoint': args.checkpoint,
                     'options': options, 'progress': contents.get('progress')},
        'model': {'sectors': config.num_sectors, 'context': config.context.value,
                  'parameters': sum(p.numel() for p in shipped.parameters())},
        'evaluation': evaluation, 'demo_evaluations': demos, 'evaluation_by_sectors': by_sectors,
        'export_command': command_line('export', args)})
    weights['metadata'] = metadata
    write_weights(args.out, weights)
    write_record(record_path, metadata, args.out, weights['float32_keys'])

    print(format_summary(scores.metrics))
    print(format_latency(scores.latency))
    for entry in by_sectors:
        print(f"n={entry['sectors']:2d}  " + '  '.join(f'{k} {v:.4f}' for k, v in entry['scores'].items())
              + f"  {entry['latency']['sector_runtime_ms']:.2f} ms per sector")
    print(f'wrote {args.out} ({os.path.getsize(args.out) / 1e6:.1f} MB, float16) and {record_path}')
    missing = missing_fields(metadata)
    if missing:
        print(f'note: the record has no {", ".join(missing)}; pass '
              + ' '.join(f'--{m.replace("_", "-")}' for m in missing), file=sys.stderr)
    return 0


def evaluate_with_sectors(model, num_sectors: int, nusc, dataset, indices, out: str,
                          device: torch.device) -> dict:
    """Scores of ``model``'s weights streamed with ``num_sectors`` sectors (same context)."""
    streamed = with_streaming(model, num_sectors, model.config.context).to(device).eval()
    started = time.perf_counter()
    scores = stream_and_score(streamed, nusc, dataset, indices, out, device)
    return {'sectors': num_sectors, 'seconds': round(time.perf_counter() - started, 1),
            'scores': headline_metrics(scores.metrics), 'latency': scores.latency}


def device_name(device: torch.device) -> str:
    if device.type == 'cuda':
        return torch.cuda.get_device_name(device)
    return f'{platform.processor() or platform.machine()} CPU, {torch.get_num_threads()} threads'


def command_line(command: str, args: argparse.Namespace) -> str:
    """``polarstream <command>`` with the parsed options (what reproduces this run)."""
    words = ['polarstream', command]
    for key, value in vars(args).items():
        if key in ('run', 'command') or value is None or value is False or value == []:
            continue
        if key in ('format', 'precision') and args.format == 'weights':
            continue  # the weights file's options only
        flag = '--' + {'train_command': 'command'}.get(key, key).replace('_', '-')
        if value is True:
            words.append(flag)
        elif isinstance(value, list):
            words += [flag, *map(str, value)]
        else:
            words += [flag, str(value)]
    return shlex.join(words)
