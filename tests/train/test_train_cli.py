"""``polarstream train`` options map one to one onto the training options, and bad ones fail."""

import dataclasses

import pytest

from polarstream.cli import build_parser, main
from polarstream.train.cli import options_from_args
from polarstream.train.trainer import TrainOptions


def _parse(argv):
    return options_from_args(build_parser().parse_args(["train"] + argv))


def test_every_option_reaches_the_training_options(tmp_path):
    argv = ["--dataroot", "root", "--version", "v1.0-trainval", "--split", "train",
            "--val-split", "val", "--preset", "small", "--sectors", "8", "--context", "trailing",
            "--epochs", "3", "--batch-size", "5", "--lr", "0.002", "--weight-decay", "0.03",
            "--grad-clip", "10", "--workers", "4", "--device", "cpu", "--out", str(tmp_path),
            "--resume", "ckpt.pt", "--overwrite", "--eval-every", "2", "--seed", "11", "--max-steps", "9",
            "--no-amp", "--sync-bn", "--nsweeps", "3", "--no-augment", "--class-balanced",
            "--cache-dir", "cache"]
    expected = TrainOptions(dataroot="root", out=str(tmp_path), version="v1.0-trainval",
                            split="train", val_split="val", preset="small", sectors=8,
                            context="trailing", epochs=3, batch_size=5, lr=0.002,
                            weight_decay=0.03, grad_clip=10.0, workers=4, device="cpu",
                            resume="ckpt.pt", overwrite=True, eval_every=2, seed=11, max_steps=9, amp=False,
                            sync_bn=True, nsweeps=3, augment=False, class_balanced=True,
                            cache_dir="cache")
    assert _parse(argv) == expected
    # Every field but device and amp (their CUDA values are checked below) and the one-cycle
    # shape (the paper's, no option) was set to a non-default value, so none lacks an option.
    defaults = TrainOptions(dataroot="", out="")
    same = [f.name for f in dataclasses.fields(TrainOptions)
            if getattr(expected, f.name) == getattr(defaults, f.name)]
    assert same == ["div_factor", "pct_start", "base_momentum", "max_momentum", "device", "amp"]


def test_defaults_are_the_paper_schedule_and_amp_follows_the_device(tmp_path):
    options = _parse(["--out", str(tmp_path), "--device", "cpu"])
    assert (options.preset, options.epochs, options.lr, options.weight_decay,
            options.grad_clip) == ("paper", 20, 0.01, 0.01, 35.0)
    assert options.amp is False
    on_cuda = _parse(["--out", str(tmp_path), "--device", "cuda"])
    assert (on_cuda.device, on_cuda.amp) == ("cuda", True)
    assert _parse(["--out", str(tmp_path), "--device", "cuda", "--no-amp"]).amp is False


def test_bad_options_exit_with_a_message(tmp_path, capsys):
    assert main(["train", "--out", str(tmp_path), "--device", "cpu", "--sync-bn"]) == 2
    assert "--sync-bn: SyncBatchNorm needs CUDA" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--out", str(tmp_path), "--sectors", "3"])
