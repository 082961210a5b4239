"""``benchmarks/profile_sector_step.py`` profiles the static mode's sector and sums its time."""

import os
import sys

import pytest
import torch

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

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
