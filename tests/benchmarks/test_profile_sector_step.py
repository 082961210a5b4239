"""``benchmarks/profile_sector_step.py`` profiles the static mode's sector and sums its time."""

import os
import sys

import pytest
import torch

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

import common  # noqa: E402
from devices import requires_cuda  # noqa: E402
import profile_sector_step  # noqa: E402


def test_the_profile_lists_the_ops_of_a_sector(one_thread):
    rows, summary = profile_sector_step.profile_sectors(torch.device("cpu"), "small", 4000, 4,
                                                        "fp32", sweeps=1, warmup=1)
    names = [row["operator"] for row in rows]
    # the inference pillar net's ops, the fused last max and the bounded NMS are in the step
    for op in ("polarstream::pillar_index_bounded", "polarstream::segment_max_to_canvas",
               "polarstream::stateful_nms_bounded", "polarstream::gather_nms_state"):
        assert op in names
    assert sum(row["share"] for row in rows) == pytest.approx(1.0, abs=0.01)
    assert [r["us_per_sector"] for r in rows] == sorted((r["us_per_sector"] for r in rows),
                                                        reverse=True)
    assert summary["sectors"] == 4 and summary["profiled_us_per_sector"] > 0
    assert "graph_sector_median_us" not in summary  # CUDA only
    assert summary["compiled_step"] is False
    # the stage table: every stage of a bidirectional det + seg sector with an NMS, in order
    stages = summary["stages"]
    assert [r["stage"] for r in stages] == ["points", "pillarize", "backbone", "heads", "decode",
                                            "point_labels", "store_rows", "nms",
                                            "outside the stages"]
    assert all(r["calls_per_sector"] >= 1 for r in stages[:-1])
    assert not any(row["operator"].startswith("stage/") for row in rows)
    assert sum(r["share"] for r in stages) == pytest.approx(1.0, abs=0.01)
    assert stages[-1]["share"] >= 0
    assert sum(r["us_per_sector"] for r in stages) == pytest.approx(
        summary["profiled_us_per_sector"], rel=0.01)


def test_a_checkpoint_profiles_its_trained_network(one_thread):
    checkpoint = os.path.join(REPO, "tests", "fixtures", "small_n4_trained.pt")
    trained = common.benchmark_network("paper", 4, checkpoint)
    random_small = common.benchmark_network("small", 4)
    assert not trained.training
    assert trained.config.num_sectors == 4
    # the file's network, not --network's: same shapes as the small network's, other values
    state, small = trained.state_dict(), random_small.state_dict()
    assert state.keys() == small.keys()
    assert any(not torch.equal(state[k], small[k]) for k in state if state[k].is_floating_point())
    rows, summary = profile_sector_step.profile_sectors(torch.device("cpu"), "paper", 3000, 4,
                                                        "fp32", sweeps=1, warmup=1,
                                                        checkpoint=checkpoint)
    assert summary["weights"] == checkpoint and summary["network"] == "the checkpoint's" and rows
    eight = common.benchmark_network("paper", 8, checkpoint)
    assert eight.config.num_sectors == 8 and eight.config.context.value == "bidirectional"


@requires_cuda
def test_on_cuda_the_launching_operators_are_listed_with_shapes():
    _, summary = profile_sector_step.profile_sectors(torch.device("cuda"), "small", 4000, 4,
                                                     "fp32", sweeps=1, warmup=1)
    operators = summary["operators"]
    names = {row["operator"] for row in operators}
    assert {"polarstream::stateful_nms_bounded", "polarstream::store_sector_rows_"} <= names
    conv = next(row for row in operators if "conv" in row["operator"])
    assert conv["input_shapes"].startswith("[[1, ") and conv["kernels"]
    assert [r["us_per_sector"] for r in operators] == sorted(
        (r["us_per_sector"] for r in operators), reverse=True)
    # every kernel of the step belongs to one launching operator
    assert sum(r["us_per_sector"] for r in operators) <= 1.01 * summary["profiled_us_per_sector"]
