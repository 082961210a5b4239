"""``benchmarks/bench_ddp_scaling.py`` measures one and two CPU processes (gloo) of the same
training command, and the step log it reads splits each step into compute and loader wait."""

import argparse
import os
import sys

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

import bench_ddp_scaling  # noqa: E402


def test_one_and_two_processes_are_measured(tiny_dataroot, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([REPO, os.environ.get("PYTHONPATH", "")]))
    args = argparse.Namespace(dataroot=tiny_dataroot, preset="small", sectors=2, batch_size=1,
                              steps=2, warmup=1, workers=0, nsweeps=1, device="cpu")
    for processes in (1, 2):
        row = bench_ddp_scaling.measure(args, processes)
        assert row["processes"] == processes and row["steps"] == 2
        assert row["compute_ms"] > 0 and row["data_ms"] >= 0
        assert abs(row["step_ms"] - row["compute_ms"] - row["data_ms"]) <= 0.5 * row["step_ms"]
        assert row["samples_per_s"] > 0 and 0 <= row["loader_share"] <= 1
        assert row["bound"] == ("loading" if row["loader_share"] > 0.5 else "compute")
