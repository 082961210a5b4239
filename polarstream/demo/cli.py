"""``polarstream demo``: stream the synthetic validation split with the shipped model and show it.

Generates the synthetic validation scenes when the dataroot has no dataset (with the data recipe
recorded in the weights), streams the key frames sector by sector through the streaming runtime
(CPU or GPU), prints the devkit scores and a per-sector latency table, and writes an animated
bird's-eye view (GIF) of one sweep arriving sector by sector plus a PNG of the finished sweep
beside its ground truth."""

import argparse
import os

from polarstream.data.sector_counts import SECTOR_COUNTS
from polarstream.demo.scoring import DEMO_SAMPLES, RANDOM_INIT_SECTORS
from polarstream.models.choices import (DEFAULT_NSWEEPS, SHIPPED_WEIGHTS, SWEEP_MEMORY_NSWEEPS,
                                        ContextMode)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--dataroot', default='data/synthetic',
                        help='nuScenes-format dataroot; the synthetic validation scenes are generated '
                             'here when it holds no dataset (default: %(default)s)')
    parser.add_argument('--checkpoint',
                        help=f'weights file or training checkpoint (default: the shipped weights '
                             f'of the paper network, {SHIPPED_WEIGHTS})')
    parser.add_argument('--random-init', action='store_true',
                        help='run an untrained paper network instead (smoke tests: meaningless scores)')
    parser.add_argument('--sectors', type=int, choices=SECTOR_COUNTS,
                        help="sectors per sweep (default: the model's own; "
                             f'{RANDOM_INIT_SECTORS} with --random-init)')
    parser.add_argument('--context', choices=[m.value for m in ContextMode],
                        help="context padding (default: the model's own)")
    parser.add_argument('--device', choices=('cuda', 'cpu'),
                        help='device (default: cuda when available)')
    parser.add_argument('--out', default='demo_out', help='output folder (default: %(default)s)')
    parser.add_argument('--max-samples', type=int,
                        help='stream and score this many key frames, taken in turn from the '
                             'validation scenes; 0 = the whole split (default: '
                             + ', '.join(f'{n} on {device}' for device, n in DEMO_SAMPLES.items())
                             + ')')
    parser.add_argument('--sweep-index', type=int, default=0,
                        help='which streamed key frame (0-based, in streaming order) is animated '
                             '(default: %(default)s)')
    parser.add_argument('--min-score', type=float, default=0.3,
                        help='draw predicted boxes with at least this score (default: %(default)s)')
    parser.add_argument('--nsweeps', type=int,
                        help="sweeps per cloud (default: the weights' training value; "
                             f"without one, {SWEEP_MEMORY_NSWEEPS} for STROBE's sweep memory and "
                             f"{DEFAULT_NSWEEPS} otherwise)")
    parser.add_argument('--seed', type=int, default=0, help='seed of the --random-init weights')
    parser.add_argument('--workers', type=int, default=os.cpu_count() or 1,
                        help='processes generating the scenes (default: all cores)')
    parser.add_argument('--cache-dir', help='sample index cache folder (default: ~/.cache/polarstream)')


def main(args: argparse.Namespace) -> int:
    from polarstream.demo.run import run_demo
    return run_demo(args)
