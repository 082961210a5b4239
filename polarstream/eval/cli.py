"""``polarstream eval``: score a results folder with the devkit's evaluators."""
import argparse
import json
import os

from polarstream.eval.tasks import TASKS


def add_arguments(parser: argparse.ArgumentParser):
    parser.add_argument('--dataroot', default='data/synthetic', help='nuScenes dataroot (default: %(default)s)')
    parser.add_argument('--version', default='v1.0-mini', help='dataset version (default: %(default)s)')
    parser.add_argument('--split', default='mini_val', help='devkit split to evaluate (default: %(default)s)')
    parser.add_argument('--results', required=True,
                        help='results folder: detection_results.json, lidarseg/<split>/, panoptic/<split>/')
    parser.add_argument('--tasks', nargs='+', choices=TASKS, default=list(TASKS),
                        help='evaluators to run (default: all)')
    parser.add_argument('--ground-truth', action='store_true',
                        help='first write the ground truth of --split as predictions into --results '
                             '(a perfect prediction: every metric must be 1.0)')
    parser.add_argument('--cache-dir', help='sample index cache folder (default: ~/.cache/polarstream)')
    parser.add_argument('--json', help='also write the metrics to this JSON file')


def main(args: argparse.Namespace) -> int:
    from nuscenes import NuScenes

    from polarstream.data.index import require_tables
    from polarstream.eval.evaluate import (check_results, check_split_scenes, evaluate_all,
                                           format_summary)
    require_tables(args.dataroot, args.version)
    if not args.ground_truth and not os.path.isdir(args.results):
        raise FileNotFoundError(f'--results {args.results!r}: no such folder')
    nusc = NuScenes(version=args.version, dataroot=args.dataroot, verbose=False)
    check_split_scenes(nusc, args.split, args.tasks, '--split')
    if args.ground_truth:
        from polarstream.data.dataset import LidarKeyframeDataset
        from polarstream.eval.ground_truth_predictions import write_ground_truth_predictions
        dataset = LidarKeyframeDataset(args.dataroot, args.version, args.split, nsweeps=1, with_previous=False,
                                       cache_dir=args.cache_dir, nusc=nusc)
        write_ground_truth_predictions(dataset, args.results)
    check_results(args.results, args.split, args.tasks, '--results')
    summary = evaluate_all(nusc, args.results, args.split, args.tasks)
    print(format_summary(summary))
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(summary, f, indent=2, default=float)
    return 0
