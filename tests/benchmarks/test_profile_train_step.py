"""``benchmarks/profile_train_step.py`` times and profiles training steps of the command's own
trainer and sums where their time goes."""

import os
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

import profile_train_step  # noqa: E402
from polarstream.train.options import TrainOptions  # noqa: E402


def test_the_profile_lists_the_ops_of_a_training_step(tiny_dataroot, tmp_path, one_thread):
    options = TrainOptions(dataroot=tiny_dataroot, out=str(tmp_path), preset="small", sectors=2,
                           context="bidirectional", nsweeps=1, batch_size=1, workers=0,
                           device="cpu", eval_every=0)
    rows, summary = profile_train_step.profile_train(options, steps=2, warmup=1, workers=0)
    names = [row["operator"] for row in rows]
    # the pillar net, the context rows of the previous sweep, the backward and the optimiser
    for op in ("polarstream::pillar_index", "polarstream::sector_context_rows",
               "aten::convolution_backward", "aten::addcdiv_"):
        assert op in names
    assert sum(row["share"] for row in rows) == pytest.approx(1.0, abs=0.01)
    assert summary["steps"] == 2 and summary["context"] == "bidirectional"
    assert 0 < summary["step_wall_ms"] <= summary["step_wall_max_ms"]
    assert summary["busy_share"] is None and summary["host_syncs_per_step"] is None  # CUDA only
    assert not os.listdir(tmp_path)  # nothing written into the run folder
