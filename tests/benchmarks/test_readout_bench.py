"""``benchmarks/bench_readout.py`` compares each read-out op with the torch operations it
replaces on the same inputs, which must agree."""

import os
import sys

import pytest
import torch

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

import bench_readout  # noqa: E402
from devices import DEVICES  # noqa: E402


@pytest.mark.parametrize("device", DEVICES)
def test_each_read_out_agrees_with_its_torch_form(device, one_thread):
    inputs = bench_readout.sector_inputs(32, torch.device(device))
    maps, points = inputs[0], inputs[2]
    assert maps.heatmap.shape == (1, 10, 4, 128) and 5000 < points.shape[0] < 11000
    flat = torch.ops.polarstream.heatmap_top_k(maps.heatmap, 1000)[1][0]
    paths = bench_readout.paths(*inputs, flat)
    assert set(paths) == {"top_k", "decode", "point_labels"}
    for name, (ours, theirs) in paths.items():
        bench_readout.check(name, ours(), theirs())
