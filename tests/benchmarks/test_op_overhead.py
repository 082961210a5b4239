"""``benchmarks/bench_op_overhead.py`` compares each op with a plain call of the same output shape,
and times both in both grad modes."""

import os
import sys

import torch

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

import bench_op_overhead  # noqa: E402


def test_each_op_and_its_plain_call_give_the_same_shape_and_are_timed():
    device = torch.device("cpu")
    for name, (ours, plain) in bench_op_overhead.cases(device).items():
        for grad in (False, True):
            a, b = ours(grad), plain(grad)
            a = a[0] if isinstance(a, tuple) else a
            assert a.shape == b.shape, name
            assert a.requires_grad == b.requires_grad == grad, name
            assert bench_op_overhead.host_us(ours, grad, device, repeats=2) > 0
