"""``benchmarks/count_sector_ops.py`` counts the operators of a static-mode sector by call site."""

import collections
import os
import sys

import pytest
import torch

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

import count_sector_ops  # noqa: E402


def test_the_count_names_each_operator_and_where_it_is_called(one_thread):
    rows, summary = count_sector_ops.count_sector_ops(torch.device("cpu"), "small", 4000, 4,
                                                      "fp32", warmup=1)
    by_op = {}
    for row in rows:
        by_op.setdefault(row["operator"], []).append(row)
    # the step's native ops and its NMS, once per sector
    for op in ("polarstream::pillar_index_bounded", "polarstream::segment_max_to_canvas",
               "polarstream::stateful_nms_bounded", "polarstream::gather_nms_state"):
        assert sum(r["calls_per_sector"] for r in by_op[op]) == 1.0, op
    assert by_op["polarstream::stateful_nms_bounded"][0]["site"].startswith(
        "ops/stateful_nms_bounded.py:")  # the innermost polarstream frames, package-relative
    assert not {"aten::view", "aten::empty", "aten::slice"} & set(by_op)
    assert not [op for op in by_op if op.startswith("profiler::")]  # the stage ranges launch nothing
    assert summary["operators_per_sector"] == pytest.approx(
        sum(r["calls_per_sector"] for r in rows), abs=0.05)
    # the staging and the bookkeeping around the step: a fixed few (21.5 a sector here since
    # 2026-12-24), whatever the step's own count
    assert 0 < summary["outside_step_per_sector"] <= 24
    assert summary["outside_step_per_sector"] < summary["operators_per_sector"] / 2
    counts = [r["calls_per_sector"] for r in rows]
    assert counts == sorted(counts, reverse=True)


def test_the_default_runtime_reads_every_convs_context_rows_in_one_call(one_thread):
    rows, summary = count_sector_ops.count_sector_ops(torch.device("cpu"), "small", 4000, 4,
                                                      "fp32", warmup=1, runtime_kind="eager")
    calls = collections.Counter()
    for row in rows:
        calls[row["operator"]] += row["calls_per_sector"]
    assert summary["runtime"] == "eager" and "outside_step_per_sector" not in summary
    # after the warm-up sweep every sector pads from the previous sweep: one call, no per-conv
    # warped_rows
    assert calls["polarstream::sector_context_rows"] == 1.0
    assert "polarstream::warped_rows" not in calls
    assert calls["polarstream::stateful_nms"] == 1.0
