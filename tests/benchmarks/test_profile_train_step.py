"""``benchmarks/profile_train_step.py`` times and profiles training steps of the command's own
trainer and sums where their time goes; on a GPU its read-back count holds a step to the few
that docs/training.md lists."""

import os
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

import profile_train_step  # noqa: E402
from devices import requires_cuda  # noqa: E402
from polarstream.train.distributed import setup_processes  # noqa: E402
from polarstream.train.options import TrainOptions  # noqa: E402
from polarstream.train.trainer import Trainer  # noqa: E402


def test_the_profile_lists_the_ops_of_a_training_step(tiny_dataroot, cache_dir, tmp_path,
                                                     one_thread):
    options = TrainOptions(dataroot=tiny_dataroot, out=str(tmp_path), preset="small", sectors=2,
                           context="bidirectional", nsweeps=1, batch_size=1, workers=0,
                           device="cpu", eval_every=0, cache_dir=cache_dir)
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


@requires_cuda
def test_a_training_step_reads_back_only_what_the_docs_list(tiny_dataroot, cache_dir, tmp_path):
    # docs/training.md: the pillar index's two reads per call (the batch range and the output
    # sizes), the loss's finiteness check and the logged losses; nothing else
    sectors = 2
    options = TrainOptions(dataroot=tiny_dataroot, out=str(tmp_path), preset="small",
                           sectors=sectors, context="bidirectional", nsweeps=1, batch_size=1,
                           workers=0, device="cuda", eval_every=0, amp=True,
                           cache_dir=cache_dir)
    trainer = Trainer(options, setup_processes("cuda"))
    # pinned, as in training; two with a previous sweep (a scene's first key frame has none)
    batches = [batch for batch in profile_train_step.loaded_batches(trainer, 6, workers=0)
               if "prev_sectors" in batch][:2]
    assert len(batches) == 2
    trainer.step(batches[0])  # warm-up: allocations, cuDNN's choices
    # two sweeps of `sectors` sectors, one pillar index each
    assert profile_train_step.host_syncs_per_step(trainer, batches[1:]) <= 2 * 2 * sectors + 2
