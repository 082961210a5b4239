"""``benchmarks/bench_sector_host.py`` splits a static-mode sector's host time into the step and
the rest."""

import os
import sys

import torch

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

import bench_sector_host  # noqa: E402


def test_the_host_time_of_a_sector_splits_into_the_step_and_the_rest(one_thread):
    row = bench_sector_host.host_times(torch.device("cpu"), "small", 3000, 4, sweeps=2, warmup=1)
    assert row["sectors"] == 4
    assert 0 < row["step_us"] < row["call_us"] and row["outside_us"] > 0
    assert row["end_sweep_us"] > 0
    parts = row["parts"]
    assert set(parts) == {"snapshot", "checks", "timer", "upload", "begin_sector",
                          "stage_inputs", "nms_advance", "host_copy", "pending_result", "commit",
                          "other"}
    # every part ran, except the host copy, which only a GPU queues
    assert all(parts[p] > 0 for p in parts if p != "host_copy") and parts["host_copy"] == 0
    assert sum(parts.values()) <= row["outside_us"] * 2


def test_the_parts_are_unwrapped_afterwards(one_thread):
    from polarstream.streaming import runtime, static_sector
    classes = (runtime.StateSnapshot, runtime.PendingSectorResult, static_sector.HostPack)
    bench_sector_host.host_times(torch.device("cpu"), "small", 2000, 2, sweeps=1, warmup=0)
    assert (runtime.StateSnapshot, runtime.PendingSectorResult,
            static_sector.HostPack) == classes
