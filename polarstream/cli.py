"""The ``polarstream`` command line: one subcommand per module, wired here explicitly."""
import argparse
import re
import sys
from typing import List, Optional

from polarstream.data.synthetic import cli as synth_cli
from polarstream.demo import cli as demo_cli
from polarstream.eval import cli as eval_cli
from polarstream.export import cli as export_cli
from polarstream.streaming import cli as stream_cli
from polarstream.train import cli as train_cli


# (name, module with add_arguments / main / a docstring, one-line help), in --help order.
SUBCOMMANDS = (
    ('synth', synth_cli, 'generate the synthetic nuScenes-format lidar dataset'),
    ('eval', eval_cli, 'score results with the nuScenes devkit evaluators'),
    ('stream', stream_cli, 'stream a dataset split or a folder of sweep files sector by sector '
                           'through the model'),
    ('train', train_cli, 'train the network sector by sector with context'),
    ('export', export_cli, 'make the shipped float16 weights and their record'),
    ('demo', demo_cli, 'stream the synthetic validation split with the shipped weights: scores, '
                       'latencies, a GIF and a PNG'),
)


def terminal_text(docstring: str) -> str:
    """A module docstring as a terminal description: its reStructuredText literals as plain text."""
    return re.sub(r'``([^`]+)``', r'\1', docstring)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='polarstream', description='PolarStream: streaming lidar perception.')
    commands = parser.add_subparsers(dest='command', required=True)
    for name, module, summary in SUBCOMMANDS:
        command = commands.add_parser(name, help=summary, description=terminal_text(module.__doc__))
        module.add_arguments(command)
        command.set_defaults(run=module.main)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, 'device', '') is None:
        import torch
        args.device = 'cuda' if torch.cuda.is_available() else 'cpu'
    try:
        return args.run(args)
    except (ValueError, FileNotFoundError, FileExistsError) as error:
        print(f'polarstream {args.command}: error: {error}', file=sys.stderr)
        return 2
