"""The same ``polarstream train`` command under ``torchrun`` with two and four CPU processes
(gloo): a few steps of DDP training, a checkpoint, and the devkit evaluation at the end of the
epoch."""

import math
import os
import subprocess
import sys

import pytest

from polarstream.models import ContextMode, small_config
from polarstream.models.checkpoint import load_model
from polarstream.train.csv_log import read_csv


# 3 samples, padded to a whole batch per process: 2 steps per epoch on 2 processes, 1 on 4 (the
# schedule needs 2 steps, so 4 processes train 2 epochs).
@pytest.mark.parametrize("processes, epochs", [(2, 1), (4, 2)])
def test_multi_process_cpu_training_with_evaluation(tiny_dataroot, cache_dir, tmp_path, seed,
                                                    processes, epochs):
    out = tmp_path / "run"
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node",
               str(processes),
               "-m", "polarstream", "train", "--dataroot", tiny_dataroot, "--cache-dir", cache_dir,
               "--out", str(out), "--preset", "small", "--sectors", "2", "--context", "trailing",
               "--epochs", str(epochs), "--batch-size", "1", "--workers", "1", "--device", "cpu",
               "--nsweeps", "1", "--eval-every", str(epochs), "--seed", str(seed)]
    environment = dict(os.environ, OMP_NUM_THREADS="1")
    result = subprocess.run(command, capture_output=True, text=True, timeout=240, env=environment)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    logged = read_csv(str(out / "train_log.csv"))
    assert [int(row["step"]) for row in logged] == [1, 2]
    assert all(math.isfinite(float(row["total"])) for row in logged)
    evaluation = read_csv(str(out / "eval_log.csv"))
    assert len(evaluation) == 1
    for metric in ("mAP", "NDS", "mIoU", "PQ"):
        assert 0.0 <= float(evaluation[0][metric]) <= 1.0
    assert float(evaluation[0]["seconds"]) > 0
    assert (out / "eval" / f"epoch_{epochs:03d}" / "detection_results.json").exists()
    model = load_model(str(out / "last.pt"), small_config())
    assert model.config == small_config(2, ContextMode.TRAILING)

