"""``polarstream export``: turn a training checkpoint into the shipped float16 weights file and its
JSON record. The exported weights (restored to float32, as every user loads them) are streamed over
the validation split and scored with the devkit; the record holds those scores, the training
command, card and duration, the data recipe and seed, and the training options.

``--format aoti`` instead compiles the sector network of a checkpoint or weights file into an
AOTInductor package for C++ (docs/deployment.md)."""

import argparse

from polarstream.data.sector_counts import SECTOR_COUNTS
from polarstream.demo.scoring import DEMO_SAMPLES
from polarstream.models.choices import (DEFAULT_NSWEEPS, PRECISION_NAMES, SHIPPED_WEIGHTS,
                                        SWEEP_MEMORY_NSWEEPS)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--format', choices=('weights', 'aoti'), default='weights',
                        help='weights: the float16 weights file with its scored record (default); '
                             'aoti: the sector network as an AOTInductor package (.pt2) for '
                             'examples/cpp/stream_sectors.cpp, from a checkpoint or weights file')
    parser.add_argument('--checkpoint', required=True,
                        help='training (or model) checkpoint, e.g. runs/paper_n4/last.pt; with '
                             '--format aoti also a weights file')
    parser.add_argument('--out',
                        help=f'file to write (default with --format weights: the shipped path, '
                             f'{SHIPPED_WEIGHTS}; required with --format aoti, a .pt2)')
    parser.add_argument('--precision', choices=PRECISION_NAMES, default='fp32',
                        help='--format aoti: the precision the package computes in (default: '
                             '%(default)s)')
    parser.add_argument('--record', help='record JSON to write (default: --out with .json)')
    parser.add_argument('--overwrite', action='store_true', help='replace existing --out / --record')
    parser.add_argument('--command', dest='train_command', metavar='COMMAND',
                        help='the exact training command, recorded verbatim')
    parser.add_argument('--card', help='the accelerator the training ran on, e.g. "NVIDIA H100 80GB HBM3"')
    parser.add_argument('--duration-s', type=float, help='wall time of the training in seconds')
    parser.add_argument('--dataroot', default='data/synthetic',
                        help='dataset scored for the record (default: %(default)s)')
    parser.add_argument('--version', default='v1.0-mini', help='dataset version (default: %(default)s)')
    parser.add_argument('--split', default='mini_val', help='devkit split scored (default: %(default)s)')
    parser.add_argument('--nsweeps', type=int,
                        help="sweeps per cloud (default: the checkpoint's training value; "
                             f"without one, {SWEEP_MEMORY_NSWEEPS} for STROBE's sweep memory and "
                             f"{DEFAULT_NSWEEPS} otherwise)")
    parser.add_argument('--max-samples', type=int,
                        help='score only this many key frames, spread over the scenes (default: '
                             'the whole split)')
    parser.add_argument('--demo-samples', type=int, nargs='+', metavar='N',
                        default=sorted(set(DEMO_SAMPLES.values())),
                        help='also score the key frames `polarstream demo --max-samples N` streams '
                             'for each N, for it to compare with; 0 = none (default: '
                             + ' '.join(str(n) for n in sorted(set(DEMO_SAMPLES.values())))
                             + ', the demo\'s defaults on '
                             + ' and '.join(DEMO_SAMPLES) + ')')
    parser.add_argument('--sector-counts', type=int, nargs='+', default=[], choices=SECTOR_COUNTS,
                        metavar='N', help='also score the same weights streamed with each of these '
                                          'sector counts (e.g. 1 2 4 8 16 32), on the same key frames')
    parser.add_argument('--device', choices=('cuda', 'cpu'),
                        help='where the record is scored (default: cuda when available, else '
                             'cpu); with --format aoti, the device the package is compiled for '
                             '(default there: cpu)')
    parser.add_argument('--results', help='keep the devkit-format results of the split in this '
                                          'folder (default: a temporary folder)')
    parser.add_argument('--cache-dir', help='sample index cache folder')


def main(args: argparse.Namespace) -> int:
    if args.format == 'aoti':
        from polarstream.export.run import export_package
        return export_package(args)
    from polarstream.export.run import export_weights
    return export_weights(args)
