"""Training the streaming baselines with the same loss and ``polarstream train`` command: a few
steps reduce the loss, presets resolve their defaults, a run checkpoints and evaluates."""

import dataclasses
import json

import pytest
import torch

from polarstream.cli import build_parser, main
from polarstream.data.dataset import LidarKeyframeDataset
from polarstream.models import (MemoryMode, PolarStreamModel, cartesian_config, han_config,
                                small_cartesian_config, strobe_config)
from polarstream.models.checkpoint import load_model
from polarstream.train.batches import EpochAugmentedSectors, TrainingCollate
from polarstream.train.cli import options_from_args
from polarstream.train.csv_log import read_csv
from polarstream.train.distributed import ProcessInfo
from polarstream.train.trainer import (Trainer, TrainOptions, model_config,
                                       with_preset_defaults)
from model_fixtures import train_steps

pytestmark = pytest.mark.usefixtures("one_thread")
CPU = ProcessInfo(rank=0, local_rank=0, world_size=1, device=torch.device("cpu"))


@pytest.mark.parametrize("preset, sectors", [("small-cartesian", 4), ("small-han", 4),
                                             ("small-strobe", 2)])
def test_a_few_steps_reduce_the_loss(tiny_dataroot, cache_dir, seed, preset, sectors):
    options = with_preset_defaults(TrainOptions(dataroot=tiny_dataroot, out="", preset=preset,
                                                sectors=sectors))
    config = model_config(options)
    dataset = LidarKeyframeDataset(tiny_dataroot, split="mini_train", nsweeps=options.nsweeps,
                                   with_previous=config.uses_previous_sweep, cache_dir=cache_dir)
    items = EpochAugmentedSectors(dataset, sectors, None, seed)
    batch = TrainingCollate(config)([items[1], items[2]])
    assert ("prev_sectors" in batch) == (preset == "small-strobe")
    model = PolarStreamModel(config)
    history = train_steps(model, batch, 8)
    assert history[-1]["total"] < 0.75 * history[0]["total"]
    assert history[-1]["heatmap"] < history[0]["heatmap"]
    if config.memory != MemoryMode.NONE:
        assert any(p.grad is not None and p.grad.abs().sum() > 0
                   for p in model.backbone.fusion.parameters())


def test_presets_resolve_their_context_and_sweeps(tmp_path, capsys):
    def options(*argv):
        parsed = build_parser().parse_args(["train", "--out", str(tmp_path), *argv])
        return with_preset_defaults(options_from_args(parsed))

    for preset, config in (("cartesian", cartesian_config(8)), ("han", han_config(8)),
                           ("strobe", strobe_config(8))):
        resolved = options("--preset", preset, "--sectors", "8")
        assert (resolved.context, resolved.nsweeps) == ("none", 1 if preset == "strobe" else 10)
        assert model_config(resolved) == config
    assert (options().context, options().nsweeps) == ("bidirectional", 10)
    assert options("--preset", "strobe", "--nsweeps", "3").nsweeps == 3
    assert main(["train", "--out", str(tmp_path), "--device", "cpu", "--preset", "han",
                 "--context", "trailing"]) == 2
    assert "no context padding" in capsys.readouterr().err


def test_a_strobe_run_checkpoints_evaluates_and_streams(tiny_dataroot, cache_dir, tmp_path, seed,
                                                        capsys):
    options = TrainOptions(dataroot=tiny_dataroot, out=str(tmp_path / "run"), preset="small-strobe",
                           sectors=2, epochs=1, batch_size=2, workers=0, eval_every=1,
                           cache_dir=cache_dir, seed=seed)
    summary = Trainer(options, CPU).run()
    assert summary["step"] == 2
    for metric in ("mAP", "NDS", "mIoU", "PQ"):
        assert 0.0 <= summary["metrics"][metric] <= 1.0
    state = torch.load(summary["checkpoint"], weights_only=True)
    assert (state["options"]["context"], state["options"]["nsweeps"]) == ("none", 1)
    model = load_model(summary["checkpoint"], cartesian_config())
    assert model.config == small_cartesian_config(2, MemoryMode.SWEEP_MEMORY)
    assert len(read_csv(str(tmp_path / "run" / "train_log.csv"))) == 2
    # resuming with the same options (defaults resolved again) is accepted
    resumed = dataclasses.replace(options, out=str(tmp_path / "again"), epochs=1,
                                  resume=summary["checkpoint"])
    assert Trainer(resumed, CPU).run()["step"] == 2
    # the checkpoint streams with ``polarstream stream`` at another sector count
    out = tmp_path / "stream"
    assert main(["stream", "--dataroot", tiny_dataroot, "--split", "mini_val", "--checkpoint",
                 summary["checkpoint"], "--sectors", "4", "--context", "none", "--nsweeps", "1",
                 "--out", str(out), "--device", "cpu", "--cache-dir", cache_dir]) == 0
    assert "PQ" in capsys.readouterr().out
    assert len(json.load(open(out / "latency.json"))["per_sector"]) == 6 * 4
