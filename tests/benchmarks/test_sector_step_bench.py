"""``benchmarks/bench_sector_step.py`` streams every mode over the same weights and reports each
against plain PyTorch and its goal."""

import os
import sys

import numpy as np
import torch

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

import bench_sector_step  # noqa: E402
from common import lidar_like_cloud  # noqa: E402


def test_every_mode_streams_and_is_reported_against_plain_pytorch(one_thread):
    cloud = lidar_like_cloud(3000, num_extra=2).numpy()
    cloud[:, 4] = 0.0
    modes = ("static-fp32", "static-bf16", "eager-fp32", "plain-fp32")
    rows = bench_sector_step.bench("small", 4, cloud, torch.device("cpu"), modes, sweeps=2,
                                   warmup=1)
    assert [r["mode"] for r in rows] == list(modes)
    for row in rows:
        assert 0 < row["sector_median_ms"] <= row["sector_p99_ms"]
        # every sweep's wall time holds its sectors' runtimes (and the host time around them)
        assert row["sector_wall_ms"] * 4 >= row["sweep_ms"] - 1e-3
        assert row["sweep_ms"] > 0 and row["peak_mib"] is None
        assert np.isclose(row["end_to_end_ms"], 50 / 4 + row["sector_median_ms"])
        assert row["goal_sector_ms"] == 0.6 and row["meets_goal"] is None  # judged on a GPU
    assert rows[3]["speedup_vs_plain"] == 1.0


def test_a_checkpoint_streams_its_trained_network(one_thread):
    cloud = lidar_like_cloud(3000, num_extra=2).numpy()
    cloud[:, 4] = 0.0
    checkpoint = os.path.join(REPO, "tests", "fixtures", "small_n4_trained.pt")
    rows = bench_sector_step.bench("paper", 4, cloud, torch.device("cpu"), ("static-fp32",),
                                   sweeps=1, warmup=1, checkpoint=checkpoint)
    assert [r["mode"] for r in rows] == ["static-fp32"] and rows[0]["sector_median_ms"] > 0
