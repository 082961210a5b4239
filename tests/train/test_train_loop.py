"""Training end to end on the tiny synthetic set: a small model overfits, a resumed run continues
exactly, checkpoints load as models, and bad options fail clearly."""

import dataclasses
import math

import pytest
import torch

from polarstream.data.dataset import LidarKeyframeDataset
from polarstream.models import ContextMode, PolarStreamModel, small_config
from polarstream.models.checkpoint import load_model
from polarstream.train.batches import EpochAugmentedSectors, TrainingCollate
from polarstream.train.csv_log import read_csv
from polarstream.train.distributed import ProcessInfo
from polarstream.train.state import load_training_state
from polarstream.train.trainer import Trainer, TrainOptions, train
from model_fixtures import train_steps

pytestmark = pytest.mark.usefixtures("one_thread")
CPU = ProcessInfo(rank=0, local_rank=0, world_size=1, device=torch.device("cpu"))


def test_a_small_model_overfits_two_sweeps(tiny_dataroot, cache_dir, seed):
    config = small_config(2, ContextMode.BIDIRECTIONAL)
    dataset = LidarKeyframeDataset(tiny_dataroot, split="mini_train", nsweeps=1, cache_dir=cache_dir)
    items = EpochAugmentedSectors(dataset, config.num_sectors, None, seed)
    batch = TrainingCollate(config)([items[1], items[2]])
    assert "prev_sectors" in batch and int(batch["targets"].mask.sum()) > 0
    model = PolarStreamModel(config)
    history = train_steps(model, batch, 40)
    first, last = history[0], history[-1]
    print(first, last)
    assert last["total"] < first["total"] / 4
    assert last["heatmap"] < first["heatmap"] / 8
    assert last["segmentation"] < first["segmentation"] / 2
    assert last["regression"] < first["regression"] / 2


def _options(root, cache, out, **changes):
    base = TrainOptions(dataroot=root, out=str(out), preset="small", sectors=2,
                        context="bidirectional", epochs=2, batch_size=1, workers=0,
                        eval_every=0, nsweeps=1, cache_dir=cache, seed=7)
    return dataclasses.replace(base, **changes)


def _losses(out):
    return [(int(row["step"]), float(row["total"]), float(row["heatmap"]))
            for row in read_csv(str(out / "train_log.csv"))]


def test_resume_reproduces_the_next_steps(tiny_dataroot, cache_dir, tmp_path, seed):
    # Three samples, one per step: the resumed run crosses the epoch boundary (new order,
    # new augmentations, an epoch checkpoint).
    first = _options(tiny_dataroot, cache_dir, tmp_path / "a", seed=seed, max_steps=2)
    Trainer(first, CPU).run()
    resumed = dataclasses.replace(first, out=str(tmp_path / "b"), max_steps=4,
                                  resume=str(tmp_path / "a" / "last.pt"))
    summary = Trainer(resumed, CPU).run()
    # The summary counts epochs as train_log.csv does (the 4th step is epoch 2's first); the
    # checkpoint's progress counts the completed ones.
    assert (summary["epoch"], summary["epochs_completed"], summary["step"]) == (2, 1, 4)
    assert load_training_state(summary["checkpoint"])["progress"] == {
        "epoch": 1, "batch_in_epoch": 1, "step": 4, "world_size": 1}
    assert [row["epoch"] for row in read_csv(str(tmp_path / "b" / "train_log.csv"))] == ["1", "2"]
    straight = dataclasses.replace(first, out=str(tmp_path / "c"), max_steps=4)
    Trainer(straight, CPU).run()
    uninterrupted = _losses(tmp_path / "c")
    assert _losses(tmp_path / "a") == uninterrupted[:2]
    assert _losses(tmp_path / "b") == uninterrupted[2:]
    assert (tmp_path / "c" / "epoch_001.pt").exists()
    for row in read_csv(str(tmp_path / "c" / "train_log.csv")):
        parts = [float(row[f"regression_{name}"])
                 for name in ("offset", "height", "size", "velocity", "rotation")]
        assert sum(parts) == pytest.approx(float(row["regression"]), rel=1e-5)
    # A training checkpoint is a model checkpoint too.
    model = load_model(str(tmp_path / "c" / "last.pt"), small_config())
    assert model.config == small_config(2, ContextMode.BIDIRECTIONAL)


def test_loader_workers_serving_every_epoch_augment_each_epoch_anew(tiny_dataroot, cache_dir,
                                                                     tmp_path, seed):
    # Two epochs with augmentation: the losses with two loader workers (one loader for the run)
    # equal those of loading in the training process, item by item with its epoch's draw.
    inline = _options(tiny_dataroot, cache_dir, tmp_path / "inline", seed=seed, augment=True)
    Trainer(inline, CPU).run()
    workers = dataclasses.replace(inline, out=str(tmp_path / "workers"), workers=2)
    Trainer(workers, CPU).run()
    assert _losses(tmp_path / "workers") == _losses(tmp_path / "inline")
    assert [step for step, _, _ in _losses(tmp_path / "inline")] == list(range(1, 7))


def test_a_run_resumed_after_an_epochs_last_step_ends_that_epoch(tiny_dataroot, cache_dir,
                                                                  tmp_path, seed):
    # --max-steps 3 stops on epoch 1's last step (3 samples, batch 1), before its end; the
    # resumed run first ends epoch 1 (its checkpoint), then trains epoch 2.
    first = _options(tiny_dataroot, cache_dir, tmp_path / "a", seed=seed, max_steps=3)
    Trainer(first, CPU).run()
    assert not (tmp_path / "a" / "epoch_001.pt").exists()
    resumed = dataclasses.replace(first, out=str(tmp_path / "a"), max_steps=None,
                                  resume=str(tmp_path / "a" / "last.pt"))
    summary = Trainer(resumed, CPU).run()
    assert (tmp_path / "a" / "epoch_001.pt").exists() and (tmp_path / "a" / "epoch_002.pt").exists()
    assert (summary["epochs_completed"], summary["step"]) == (2, 6)
    straight = dataclasses.replace(first, out=str(tmp_path / "b"), max_steps=None)
    Trainer(straight, CPU).run()
    assert _losses(tmp_path / "a") == _losses(tmp_path / "b")


def test_resume_refuses_changed_settings_and_model_only_checkpoints(tiny_dataroot, cache_dir,
                                                                    tmp_path):
    options = _options(tiny_dataroot, cache_dir, tmp_path / "a", max_steps=1)
    Trainer(options, CPU).run()
    changed = dataclasses.replace(options, batch_size=2, resume=str(tmp_path / "a" / "last.pt"))
    with pytest.raises(ValueError, match="batch_size differ"):
        Trainer(changed, CPU)
    plain = tmp_path / "model.pt"
    torch.save({"config": small_config().to_dict(),
                "model": PolarStreamModel(small_config()).state_dict()}, plain)
    with pytest.raises(ValueError, match="not a training checkpoint"):
        Trainer(dataclasses.replace(options, resume=str(plain)), CPU)
    with pytest.raises(FileNotFoundError):
        Trainer(dataclasses.replace(options, resume=str(tmp_path / "missing.pt")), CPU)


def test_a_bf16_mixed_precision_step_trains(tiny_dataroot, cache_dir, tmp_path, seed):
    options = _options(tiny_dataroot, cache_dir, tmp_path, amp=True, max_steps=2, seed=seed)
    summary = Trainer(options, CPU).run()
    assert summary["step"] == 2
    assert all(map(math.isfinite, summary["losses"].values()))


def test_bad_options_fail_clearly(tiny_dataroot, cache_dir, tmp_path):
    options = _options(tiny_dataroot, cache_dir, tmp_path)
    with pytest.raises(ValueError, match="preset"):
        Trainer(dataclasses.replace(options, preset="huge"), CPU)
    with pytest.raises(ValueError, match="--batch-size must be >= 1, got 0"):
        Trainer(dataclasses.replace(options, batch_size=0), CPU)


def test_a_new_run_refuses_a_previous_one_unless_overwritten(tiny_dataroot, cache_dir, tmp_path):
    options = _options(tiny_dataroot, cache_dir, tmp_path / "run", max_steps=2)
    train(options)
    with pytest.raises(FileExistsError, match="--resume .*last.pt to continue it or --overwrite"):
        train(dataclasses.replace(options, max_steps=1))
    summary = train(dataclasses.replace(options, max_steps=1, overwrite=True))
    assert summary["step"] == 1
    assert _losses(tmp_path / "run")[0][0] == 1 and len(_losses(tmp_path / "run")) == 1
