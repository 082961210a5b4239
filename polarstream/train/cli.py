"""``polarstream train``: train PolarStream (or one of the paper's streaming baselines) sector by
sector with context padding or the baseline's memory (AdamW, one-cycle
lr, gradient clipping, checkpoints with exact resume, devkit evaluation every epoch, CSV logs).
Run it as is for one GPU or the CPU, or under ``torchrun --nproc_per_node N`` for N processes
(DistributedDataParallel; NCCL on GPUs, gloo on CPU)."""
import argparse
import json

from polarstream.data.sector_counts import SECTOR_COUNTS
from polarstream.models.choices import PRESET_SUMMARIES, ContextMode
from polarstream.train.options import TrainOptions


def add_arguments(parser: argparse.ArgumentParser) -> None:
    defaults = TrainOptions(dataroot='', out='')
    parser.add_argument('--dataroot', default='data/synthetic',
                        help='nuScenes dataroot: the synthetic world or the real dataset (default: %(default)s)')
    parser.add_argument('--version', default=defaults.version, help='dataset version (default: %(default)s)')
    parser.add_argument('--split', default=defaults.split, help='devkit training split (default: %(default)s)')
    parser.add_argument('--val-split', default=defaults.val_split,
                        help='devkit split evaluated after epochs (default: %(default)s)')
    parser.add_argument('--preset', choices=tuple(PRESET_SUMMARIES), default=defaults.preset,
                        help='network: ' + '; '.join(f'{name}: {summary}'
                                                     for name, summary in PRESET_SUMMARIES.items())
                             + ' (the small ones on a coarse grid, for smoke tests) '
                               '(default: %(default)s)')
    parser.add_argument('--sectors', type=int, choices=SECTOR_COUNTS, default=defaults.sectors,
                        help='sectors per sweep (default: %(default)s)')
    parser.add_argument('--context', choices=[m.value for m in ContextMode], default=defaults.context,
                        help='context padding: none, trailing (CPx1) or bidirectional (CPx2) '
                             '(default: bidirectional for paper / small, none for the Cartesian '
                             'presets, which have no context padding)')
    parser.add_argument('--epochs', type=int, default=defaults.epochs, help='epochs (default: %(default)s)')
    parser.add_argument('--batch-size', type=int, default=defaults.batch_size,
                        help='samples per process and step (default: %(default)s)')
    parser.add_argument('--lr', type=float, default=defaults.lr,
                        help='peak one-cycle learning rate (default: %(default)s)')
    parser.add_argument('--weight-decay', type=float, default=defaults.weight_decay,
                        help='AdamW weight decay (default: %(default)s)')
    parser.add_argument('--grad-clip', type=float, default=defaults.grad_clip,
                        help='gradient norm clip (default: %(default)s)')
    parser.add_argument('--workers', type=int, default=defaults.workers,
                        help='DataLoader workers per process (default: %(default)s)')
    parser.add_argument('--device', choices=('cuda', 'cpu'),
                        help='device (default: cuda when available); under torchrun each process '
                             'takes cuda:LOCAL_RANK')
    parser.add_argument('--out', required=True,
                        help='run folder: checkpoints, train_log.csv, eval_log.csv, eval/')
    parser.add_argument('--resume', help='training checkpoint to continue exactly (e.g. OUT/last.pt)')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace a previous run in --out (its checkpoints, logs and eval/); '
                             'without it or --resume, a folder holding one is refused')
    parser.add_argument('--eval-every', type=int, default=defaults.eval_every,
                        help='evaluate --val-split with the devkit every N epochs, 0 = never '
                             '(default: %(default)s)')
    parser.add_argument('--seed', type=int, default=defaults.seed,
                        help='seed of the weights, data order and augmentation (default: %(default)s)')
    parser.add_argument('--max-steps', type=int,
                        help='stop after this many optimiser steps (smoke tests); the schedule still '
                             'spans --epochs')
    parser.add_argument('--amp', action=argparse.BooleanOptionalAction, default=None,
                        help='bf16 autocast mixed precision (default: on for cuda, off for cpu)')
    parser.add_argument('--sync-bn', action='store_true',
                        help='SyncBatchNorm across processes for the backbone batch norms (CUDA)')
    parser.add_argument('--nsweeps', type=int, default=defaults.nsweeps,
                        help='lidar sweeps accumulated per sample (default: 1 for the strobe '
                             'presets, as in the paper, else 10)')
    parser.add_argument('--no-augment', dest='augment', action='store_false',
                        help='turn off the global flip / rotation / scale / translation augmentation')
    parser.add_argument('--class-balanced', action='store_true',
                        help='class-balanced grouping and sampling (CBGS) of the training samples')
    parser.add_argument('--cache-dir', help='sample index cache folder (default: ~/.cache/polarstream)')


def options_from_args(args: argparse.Namespace) -> TrainOptions:
    return TrainOptions(
        dataroot=args.dataroot, out=args.out, version=args.version, split=args.split,
        val_split=args.val_split, preset=args.preset, sectors=args.sectors, context=args.context,
        epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
        weight_decay=args.weight_decay, grad_clip=args.grad_clip, workers=args.workers,
        device=args.device, resume=args.resume, overwrite=args.overwrite, eval_every=args.eval_every, seed=args.seed,
        max_steps=args.max_steps, amp=args.device == 'cuda' if args.amp is None else args.amp,
        sync_bn=args.sync_bn, nsweeps=args.nsweeps, augment=args.augment,
        class_balanced=args.class_balanced, cache_dir=args.cache_dir)


def main(args: argparse.Namespace) -> int:
    from polarstream.train.trainer import train
    summary = train(options_from_args(args))
    print(json.dumps(summary, indent=2))
    return 0
