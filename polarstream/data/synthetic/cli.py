"""``polarstream synth``: generate the synthetic nuScenes-format dataset (and a BEV preview)."""
import argparse
import json
import os

from polarstream.data.synthetic.settings import DATASET_SIZES, SynthConfig


def add_arguments(parser: argparse.ArgumentParser):
    parser.add_argument('--dataroot', default='data/synthetic', help='output folder (default: %(default)s)')
    parser.add_argument('--size', choices=sorted(DATASET_SIZES), default='small',
                        help='preset (train scenes, val scenes, key frames): '
                             + ', '.join(f'{k}={v}' for k, v in DATASET_SIZES.items()) + ' (default: %(default)s)')
    parser.add_argument('--train-scenes', type=int, help='override the preset: train scenes (0..8)')
    parser.add_argument('--val-scenes', type=int, help='override the preset: val scenes (0 or 2)')
    parser.add_argument('--keyframes', type=int, help='override the preset: key frames per scene (>= 2)')
    parser.add_argument('--seed', type=int, default=SynthConfig.seed, help='world seed (default: %(default)s)')
    parser.add_argument('--workers', type=int, default=os.cpu_count() or 1,
                        help='parallel scene processes (default: all cores)')
    parser.add_argument('--azimuth-steps', type=int, default=SynthConfig.azimuth_steps,
                        help='lidar firings per revolution (default: %(default)s, nuScenes-like)')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing dataset in --dataroot')
    parser.add_argument('--preview', nargs='?', const='', metavar='PNG',
                        help='also write a bird\'s-eye-view PNG of one key frame '
                             '(default path: <dataroot>/preview_bev.png)')
    parser.add_argument('--preview-sample', type=int, default=0, help='key frame index of the preview')
    parser.add_argument('--preview-only', action='store_true',
                        help='do not generate; only render the preview of the dataset in --dataroot')


def main(args: argparse.Namespace) -> int:
    from polarstream.data.synthetic.generate import generate_dataset

    if not args.preview_only:
        train, val, keyframes = DATASET_SIZES[args.size]
        config = SynthConfig(
            dataroot=args.dataroot,
            train_scenes=train if args.train_scenes is None else args.train_scenes,
            val_scenes=val if args.val_scenes is None else args.val_scenes,
            keyframes=keyframes if args.keyframes is None else args.keyframes,
            seed=args.seed, workers=args.workers, azimuth_steps=args.azimuth_steps, overwrite=args.overwrite)
        summary = generate_dataset(config)
        print(json.dumps(summary, indent=2))
    if args.preview is not None or args.preview_only:
        from nuscenes import NuScenes

        from polarstream.data.synthetic.preview import render_bev
        nusc = NuScenes(version='v1.0-mini', dataroot=args.dataroot, verbose=False)
        path = render_bev(nusc, args.preview_sample, args.preview or os.path.join(args.dataroot, 'preview_bev.png'))
        print(f'preview written to {path}')
    return 0
