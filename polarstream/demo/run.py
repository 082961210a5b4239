"""What ``polarstream demo`` does (``polarstream.demo.cli`` holds its options): load the model,
make the validation scenes if absent, stream and score the key frames, print the scores and
latencies, write the GIF, the PNG and demo.json."""

import argparse
import json
import os
import statistics
import time
from typing import Dict, List, NamedTuple, Optional, Tuple

import torch

from polarstream.demo.animation import (SweepRecorder, SweepTruth, grid_reach, write_sweep_gif,
                                        write_sweep_png)
from polarstream.demo.data import generate_validation_scenes, has_dataset, mismatch, validation_settings
from polarstream.demo.scoring import DEMO_SAMPLES, RANDOM_INIT_SECTORS, spread_samples
from polarstream.models import ContextMode, PolarStreamModel, paper_config
from polarstream.models.choices import SHIPPED_WEIGHTS
from polarstream.models.shipped_weights import model_from_contents, read_model_file, training_options
from polarstream.streaming.dataset_stream import (check_device, sample_tokens, stream_and_score,
                                                  stream_nsweeps, streaming_dataset,
                                                  with_streaming)
from polarstream.streaming.timing import STAGES

VERSION, SPLIT = 'v1.0-mini', 'mini_val'
GIF_NAME, PNG_NAME, SUMMARY_NAME, RESULTS_DIR = 'sweep_sectors.gif', 'sweep_final.png', 'demo.json', 'results'
RANDOM_INIT_WARNING = '\n'.join(('*' * 78, '*  --random-init: an UNTRAINED network. Its scores, '
                                            'boxes and classes are meaningless.', '*' * 78))


def missing_weights_message(path: str) -> str:
    return (f'no trained weights at {path}\n'
            'Make them by training and exporting (see docs/training.md and docs/demo.md):\n'
            '  polarstream synth --size train --dataroot data/synthetic\n'
            '  polarstream train --dataroot data/synthetic --out runs/paper_n4 --preset paper '
            '--sectors 4 --context bidirectional --epochs 20 --batch-size 8\n'
            '  polarstream export --checkpoint runs/paper_n4/last.pt --dataroot data/synthetic '
            '--command "<the train command>" --card "<GPU>" --duration-s <seconds>\n'
            'or pass --checkpoint PATH (exported weights or a training checkpoint), or '
            '--random-init for an untrained network (meaningless scores).')


class DemoModel(NamedTuple):
    """model: float32, with the requested sectors / context; metadata: the weights' record
    (``{}`` for a checkpoint); options: the training options recorded (``{}`` if none);
    source: what it is."""

    model: PolarStreamModel
    metadata: Dict
    options: Dict
    source: str


def load_demo_model(args: argparse.Namespace) -> DemoModel:
    if args.random_init:
        if args.checkpoint:
            raise ValueError('--random-init and --checkpoint exclude each other')
        torch.manual_seed(args.seed)
        model = PolarStreamModel(paper_config(args.sectors or RANDOM_INIT_SECTORS,
                                              ContextMode(args.context or ContextMode.BIDIRECTIONAL)))
        return DemoModel(model, {}, {}, f'untrained paper network (seed {args.seed})')
    path = args.checkpoint or SHIPPED_WEIGHTS
    if not os.path.isfile(path):
        raise FileNotFoundError(missing_weights_message(path))
    contents = read_model_file(path)
    model, metadata = model_from_contents(contents, path)
    sectors = args.sectors or model.config.num_sectors
    context = ContextMode(args.context or model.config.context)
    return DemoModel(with_streaming(model, sectors, context), metadata, training_options(contents),
                     path)


def ensure_dataset(dataroot: str, recipe: Optional[Dict], workers: int) -> None:
    """Generates the validation scenes of the recorded synthetic world (``recipe``, or the
    default world) when ``dataroot`` has no dataset; says so when an existing dataset is not the
    recorded world (the scores then differ from the recorded ones)."""
    settings = validation_settings(recipe)
    if has_dataset(dataroot, VERSION):
        reason = mismatch(dataroot, VERSION, settings) if recipe and recipe.get('generator') else None
        if reason:
            print(f'note: {reason}; the scores are not comparable to the recorded ones')
        return
    print(f'generating the synthetic validation scenes in {dataroot} (world seed {settings["seed"]}, '
          f'{settings["keyframes"]} key frames per scene, {settings["azimuth_steps"]} firings per '
          'revolution) ...', flush=True)
    summary = generate_validation_scenes(dataroot, settings, workers)
    print(f'  {summary["samples"]} key frames, {summary["sweeps"]} sweeps in {summary["seconds"]} s')


def sector_latency_table(records: List[Dict], num_sectors: int) -> str:
    """Mean milliseconds per stage for each sector index, over the streamed sweeps."""
    columns = STAGES + ('runtime', 'end_to_end')
    sweeps = len(records) // num_sectors
    lines = [f'latency per sector (ms, mean over {sweeps} sweeps; capture '
             f'{records[0]["capture"]:.2f} ms per sector)',
             '  sector ' + ''.join(f'{c:>14s}' for c in columns)]
    for sector in range(num_sectors):
        rows = [r for r in records if r['sector'] == sector]
        if rows:
            lines.append(f'  {sector:6d} ' + ''.join(f'{statistics.fmean(r[c] for r in rows):14.2f}'
                                                     for c in columns))
    lines.append('  mean   ' + ''.join(f'{statistics.fmean(r[c] for r in records):14.2f}'
                                       for c in columns))
    runtime = statistics.fmean(r['runtime'] for r in records) * num_sectors
    lines.append(f'  sweep runtime {runtime:.2f} ms ({num_sectors} sectors)')
    return '\n'.join(lines)


def recorded_evaluations(metadata: Dict, tokens: List[str], config,
                         nsweeps: int) -> List[Tuple[str, Dict]]:
    """What the record says the weights score: on these key frames streamed the same way (when
    recorded), and on the whole split."""
    def same_setup(entry: Dict) -> bool:
        return ((entry['sectors'], entry['context'], entry['nsweeps'], entry['sample_tokens'])
                == (config.num_sectors, config.context.value, nsweeps, tokens))

    entries = [metadata.get('evaluation'), *metadata.get('demo_evaluations', [])]
    found = [('recorded, same key frames', e) for e in entries if e and same_setup(e)][:1]
    whole = metadata.get('evaluation')
    if whole and whole['samples'] == whole['split_samples'] and whole['sample_tokens'] != tokens:
        found.append(('recorded, whole split', whole))
    return found


def format_score_lines(rows: List[Tuple[str, Dict[str, float]]]) -> List[str]:
    """One line per (label, scores), the scores aligned after the longest label."""
    width = max(len(label) for label, _ in rows)
    return [f'{label:{width}s}  ' + '  '.join(f'{k} {v:.4f}' for k, v in scores.items())
            for label, scores in rows]


def run_demo(args: argparse.Namespace) -> int:
    from nuscenes import NuScenes

    from polarstream.eval.evaluate import format_summary, headline_metrics

    started = time.perf_counter()
    check_device(args.device)
    if args.random_init:
        print(RANDOM_INIT_WARNING)
    model, metadata, options, source = load_demo_model(args)
    config = model.config
    device = torch.device(args.device)
    max_samples = DEMO_SAMPLES[args.device] if args.max_samples is None else args.max_samples
    if max_samples < 0:
        raise ValueError('--max-samples must be >= 0 (0 = the whole split)')
    nsweeps = stream_nsweeps(args.nsweeps, config, options)
    ensure_dataset(args.dataroot, metadata.get('data'), args.workers)
    nusc = NuScenes(version=VERSION, dataroot=args.dataroot, verbose=False)
    dataset = streaming_dataset(args.dataroot, VERSION, SPLIT, config, nsweeps, args.cache_dir,
                                nusc)
    indices = spread_samples(dataset, max_samples or None)
    if not 0 <= args.sweep_index < len(indices):
        raise ValueError(f'--sweep-index {args.sweep_index} is outside the {len(indices)} streamed '
                         'key frames')
    print(f'model: {source}; {config.num_sectors} sectors, {config.context.value} context, '
          f'{nsweeps} sweeps per cloud, {args.device}; {len(indices)} of {len(dataset)} {SPLIT} '
          'key frames', flush=True)

    animated, pictures = indices[args.sweep_index], []
    scene = dataset.samples[animated]['scene_name']
    name = f'{scene} key frame {sum(s["scene_name"] == scene for s in dataset.samples[:animated])}'

    def on_item(index: int, item: Dict):
        """The animated sweep's recorder; its pictures are written after its last sector, so
        that an interrupted run still leaves them."""
        if index != animated:
            return None
        recorder = SweepRecorder(item['points'], item['num_keyframe_points'])

        def on_sector(indices, result):
            recorder(indices, result)
            if result.sector == config.num_sectors - 1:
                pictures.extend(write_pictures(args, config, name, item, recorder))
                print(f'wrote {pictures[0]} and {pictures[1]}', flush=True)
        return on_sector

    os.makedirs(args.out, exist_ok=True)
    scores = stream_and_score(model.to(device).eval(), nusc, dataset, indices,
                              os.path.join(args.out, RESULTS_DIR), device, on_item)
    gif, png = pictures

    print(format_summary(scores.metrics))
    print(sector_latency_table(scores.records, config.num_sectors))
    measured = headline_metrics(scores.metrics)
    comparable = recorded_evaluations(metadata, sample_tokens(dataset, indices), config, nsweeps)
    print('\n'.join(format_score_lines(
        [(f'this run ({len(indices)} key frames, {args.device}):', measured)]
        + [(f'{label} ({entry["samples"]} key frames, {entry["device"]}):', entry['scores'])
           for label, entry in comparable])))
    seconds = time.perf_counter() - started
    summary = {'model': source, 'random_init': args.random_init, 'sectors': config.num_sectors,
               'context': config.context.value, 'device': args.device, 'nsweeps': nsweeps,
               'samples': len(indices), 'split_samples': len(dataset),
               'animated_sample': dataset.samples[animated]['sample_token'], 'scores': measured,
               'recorded_scores': {label: entry['scores'] for label, entry in comparable},
               'latency': scores.latency,
               'gif': gif, 'png': png, 'seconds': round(seconds, 1)}
    with open(os.path.join(args.out, SUMMARY_NAME), 'w') as f:
        json.dump(summary, f, indent=2)
    print(f'wrote {os.path.join(args.out, SUMMARY_NAME)} and the devkit results in '
          f'{os.path.join(args.out, RESULTS_DIR)} ({seconds:.0f} s)')
    if args.random_init:
        print(RANDOM_INIT_WARNING)
    return 0


def write_pictures(args: argparse.Namespace, config, name: str, item: Dict,
                   recorder: SweepRecorder) -> Tuple[str, str]:
    """The GIF of the animated sweep's sectors and the PNG of its result."""
    radius = grid_reach(config.grid)
    tag = '  [UNTRAINED]' if args.random_init else ''
    gif = write_sweep_gif(recorder.frames, config.num_sectors, radius,
                          os.path.join(args.out, GIF_NAME),
                          f'{name}: n={config.num_sectors} {config.context.value}, '
                          f'{args.device}{tag}', min_score=args.min_score)
    num_key = item['num_keyframe_points']
    visible = item['num_box_points'] > 0
    truth = SweepTruth(item.get('seg_labels'), item['boxes'][visible], item['labels'][visible])
    png = write_sweep_png(item['points'][:num_key, :2], recorder.prediction(), truth, radius,
                          os.path.join(args.out, PNG_NAME), f'{name}: finished sweep{tag}',
                          min_score=args.min_score)
    return gif, png
