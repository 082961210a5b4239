"""The ``polarstream`` command line: one subcommand per module, wired here explicitly."""
import argparse
import sys
from typing import List, Optional

from polarstream.data.synthetic import cli as synth_cli
from polarstream.demo import cli as demo_cli
from polarstream.demo import export_cli
from polarstream.eval import cli as eval_cli
from polarstream.streaming import cli as stream_cli
from polarstream.train import cli as train_cli


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='polarstream', description='PolarStream: streaming lidar perception.')
    commands = parser.add_subparsers(dest='command', required=True)
    synth = commands.add_parser('synth', help='generate the synthetic nuScenes-format lidar dataset',
                                description=synth_cli.__doc__)
    synth_cli.add_arguments(synth)
    synth.set_defaults(run=synth_cli.main)
    evaluate = commands.add_parser('eval', help='score results with the nuScenes devkit evaluators',
                                   description=eval_cli.__doc__)
    eval_cli.add_arguments(evaluate)
    evaluate.set_defaults(run=eval_cli.main)
    stream = commands.add_parser('stream', help='stream a split sector by sector through the model',
                                 description=stream_cli.__doc__)
    stream_cli.add_arguments(stream)
    stream.set_defaults(run=stream_cli.main)
    training = commands.add_parser('train', help='train the network sector by sector with context',
                                   description=train_cli.__doc__)
    train_cli.add_arguments(training)
    training.set_defaults(run=train_cli.main)
    export = commands.add_parser('export', help='make the shipped float16 weights and their record',
                                 description=export_cli.__doc__)
    export_cli.add_arguments(export)
    export.set_defaults(run=export_cli.main)
    demo = commands.add_parser('demo', help='stream the synthetic validation split with the shipped '
                                            'weights: scores, latencies, a GIF and a PNG',
                               description=demo_cli.__doc__)
    demo_cli.add_arguments(demo)
    demo.set_defaults(run=demo_cli.main)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except (ValueError, FileNotFoundError, FileExistsError) as error:
        print(f'polarstream {args.command}: error: {error}', file=sys.stderr)
        return 2
