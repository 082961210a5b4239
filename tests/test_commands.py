"""Every subcommand: ``--help`` imports neither torch nor the devkit, and the usual mistakes end
in one line naming the argument at fault, exit code 2 and no traceback."""

import os
import pathlib
import subprocess
import sys

import pytest

from polarstream.cli import SUBCOMMANDS, main

ROOT = pathlib.Path(__file__).resolve().parents[1]
HEAVY = ("torch", "nuscenes")
HELP_RUNNER = """import sys
from polarstream.cli import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
print("loaded:", [name for name in {heavy!r} if name in sys.modules])
"""


@pytest.mark.parametrize("command", [[]] + [[name] for name, _, _ in SUBCOMMANDS])
def test_help_imports_neither_torch_nor_the_devkit(command):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    shown = subprocess.run([sys.executable, "-c", HELP_RUNNER.format(heavy=HEAVY), *command, "--help"],
                           capture_output=True, text=True, env=env, check=True).stdout
    assert shown.startswith("usage: polarstream")
    assert "``" not in shown
    assert shown.splitlines()[-1] == "loaded: []"


@pytest.fixture
def not_a_checkpoint(tmp_path):
    path = tmp_path / "notes.pt"
    path.write_text("not a checkpoint")
    return str(path)


def _mistakes(root, tmp_path, bad):
    empty = str(tmp_path / "empty")
    os.makedirs(empty)
    run = str(tmp_path / "run")
    os.makedirs(run)
    (pathlib.Path(run) / "last.pt").write_text("a previous run")
    (pathlib.Path(run) / "last.pt2").write_text("a previous package")
    cpu = ["--device", "cpu"]
    return {
        "synth: an existing dataset": (["synth", "--dataroot", root, "--size", "tiny"], "--overwrite"),
        "eval: an empty dataroot": (["eval", "--dataroot", empty, "--results", empty], "--dataroot"),
        "eval: no results": (["eval", "--dataroot", root, "--results", str(tmp_path / "none")],
                             "--results"),
        "eval: results without the task's predictions": (
            ["eval", "--dataroot", root, "--results", empty, "--tasks", "detection"], "--results"),
        # The tiny set holds one of mini_train's eight scenes.
        "eval: a split not held whole": (["eval", "--dataroot", root, "--split", "mini_train",
                                          "--results", empty], "--split"),
        "stream: an empty dataroot": (["stream", "--dataroot", empty, "--out", run, *cpu],
                                      "--dataroot"),
        "stream: a split not held whole": (["stream", "--dataroot", root, "--split", "mini_train",
                                            "--out", run, *cpu], "--split"),
        "stream: not a checkpoint": (["stream", "--dataroot", root, "--checkpoint", bad, "--out", run,
                                      *cpu], bad),
        "stream: compile without the static mode": (["stream", "--dataroot", root, "--out", run,
                                                     "--compile-step", *cpu], "--compile-step"),
        "train: a previous run": (["train", "--dataroot", root, "--out", run, *cpu], "--overwrite"),
        "train: zero epochs": (["train", "--dataroot", root, "--out", empty, "--epochs", "0", *cpu],
                               "--epochs"),
        "train: a validation split not held whole": (
            ["train", "--dataroot", root, "--out", empty, "--val-split", "mini_train", "--preset",
             "small", "--workers", "0", *cpu], "--val-split"),
        "train: resume not a checkpoint": (["train", "--dataroot", root, "--out", empty, "--resume", bad,
                                            *cpu], bad),
        "export: an empty dataroot": (["export", "--checkpoint", bad, "--dataroot", empty,
                                       "--out", str(tmp_path / "w.pt"), *cpu], "--dataroot"),
        "export: not a checkpoint": (["export", "--checkpoint", bad, "--dataroot", root,
                                      "--out", str(tmp_path / "w.pt"), *cpu], bad),
        "demo: not a checkpoint": (["demo", "--checkpoint", bad, "--dataroot", root,
                                    "--out", str(tmp_path / "demo"), *cpu], bad),
        "export aoti: not a checkpoint": (["export", "--format", "aoti", "--checkpoint", bad,
                                           "--out", str(tmp_path / "s.pt2"), *cpu], bad),
        "export aoti: not a package name": (["export", "--format", "aoti", "--checkpoint", bad,
                                             "--out", str(tmp_path / "s.pt"), *cpu], "--out"),
        "export aoti: an existing package": (["export", "--format", "aoti", "--checkpoint", bad,
                                              "--out", str(pathlib.Path(run) / "last.pt2"), *cpu],
                                             "--overwrite"),
    }


MISTAKES = [
    "synth: an existing dataset", "eval: an empty dataroot", "eval: no results",
    "eval: results without the task's predictions", "eval: a split not held whole", "train: a validation split not held whole",
    "stream: an empty dataroot", "stream: a split not held whole", "stream: not a checkpoint",
    "stream: compile without the static mode", "train: a previous run",
    "train: zero epochs", "train: resume not a checkpoint", "export: an empty dataroot",
    "export: not a checkpoint", "demo: not a checkpoint", "export aoti: not a checkpoint",
    "export aoti: not a package name", "export aoti: an existing package"]


@pytest.mark.parametrize("mistake", MISTAKES)
def test_a_mistake_is_one_line_naming_the_argument(mistake, tiny_dataroot, cache_dir, tmp_path,
                                                   not_a_checkpoint, capsys):
    argv, named = _mistakes(tiny_dataroot, tmp_path, not_a_checkpoint)[mistake]
    if argv[0] in ("eval", "stream", "train", "export", "demo"):
        argv = argv + ["--cache-dir", cache_dir]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"polarstream {argv[0]}: error: ") and err.count("\n") == 1, err
    assert named in err and "Traceback" not in err
    if named == not_a_checkpoint:
        assert "not a polarstream checkpoint or weights file" in err and "weights_only" not in err
