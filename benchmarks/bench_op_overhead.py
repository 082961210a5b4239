"""Benchmark of the host time of one eager call of each differentiable op, on tiny inputs.

A sector step makes a few hundred op calls; on tiny sectors (n = 32) or a fast GPU the host time
per call, not the kernel, sets the step time. Per op, times a call on inputs of a few elements
(so the kernel costs nothing) under ``torch.no_grad()`` (inference) and with inputs that require
grad (training), against a plain-PyTorch call of about the same shape:
  context_pad        vs F.pad(torch.cat([trailing, x, leading], dim=2), (1, 1))
  scatter_to_canvas  vs canvas.index_put_ of the pillar rows
  segment_max        vs Tensor.scatter_reduce(amax)
  warped_rows        vs F.grid_sample of one row
Host time: median of ``--repeats`` rounds of 100 calls (perf_counter; on CUDA the launches are
queued, not waited for, and one synchronisation per round is included).

Usage: python benchmarks/bench_op_overhead.py [--device cuda] [--repeats 30]
"""

import argparse
import time

import torch
import torch.nn.functional as F

from common import device_name, print_table, synchronize, write_json
from polarstream import ops

CALLS = 100


def cases(device):
    """name -> (ours(requires_grad), plain(requires_grad)) closures on tiny inputs."""
    def make(*shape, grad=False, dtype=torch.float32):
        return torch.randn(*shape, device=device, dtype=dtype).requires_grad_(grad)

    grid = ops.PolarGrid(range_bounds=(0.0, 10.0), shape=(4, 4))
    coords = torch.tensor([[0, 1, 1], [0, 2, 3]], dtype=torch.int32, device=device)
    order = torch.arange(3, device=device)
    offsets = torch.tensor([0, 2, 3], device=device)
    inverse = torch.tensor([0, 0, 1], device=device)
    rows = torch.tensor([1], device=device)
    ego = torch.zeros(1, 3, device=device)

    def canvas_plain(f):
        canvas = f.new_zeros(1, 4, 4, f.shape[1])
        canvas = canvas.index_put((coords[:, 0].long(), coords[:, 1].long(), coords[:, 2].long()), f)
        return canvas.permute(0, 3, 1, 2)

    theta = torch.zeros(1, 1, 4, 2, device=device)
    return {
        "context_pad": (lambda g: ops.context_pad(make(1, 2, 2, 4, grad=g), make(1, 2, 1, 4),
                                                  make(1, 2, 1, 4)),
                        lambda g: F.pad(torch.cat([make(1, 2, 1, 4), make(1, 2, 2, 4, grad=g),
                                                   make(1, 2, 1, 4)], dim=2), (1, 1))),
        "scatter_to_canvas": (lambda g: ops.scatter_to_canvas(make(2, 3, grad=g), coords, 1, 4, 4),
                              lambda g: canvas_plain(make(2, 3, grad=g))),
        "segment_max": (lambda g: torch.ops.polarstream.segment_max(make(3, 2, grad=g), order,
                                                                    offsets),
                        lambda g: make(2, 2).scatter_reduce(
                            0, inverse.unsqueeze(1).expand(3, 2), make(3, 2, grad=g), "amax")),
        "warped_rows": (lambda g: ops.warped_rows(make(1, 2, 4, 4, grad=g), rows, ego, grid),
                        lambda g: F.grid_sample(make(1, 2, 4, 4, grad=g), theta,
                                                align_corners=False)),
    }


def host_us(fn, grad, device, repeats):
    """Median host microseconds per call of fn(grad) over rounds of CALLS calls."""
    def one_round():
        t0 = time.perf_counter()
        for _ in range(CALLS):
            fn(grad)
        synchronize(device)
        return (time.perf_counter() - t0) * 1e6 / CALLS

    for _ in range(3):
        one_round()
    times = sorted(one_round() for _ in range(repeats))
    return times[len(times) // 2]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    device = torch.device(args.device)
    rows = []
    for name, (ours, plain) in cases(device).items():
        for grad in (False, True):
            context = torch.enable_grad() if grad else torch.no_grad()
            with context:
                ours_us = host_us(ours, grad, device, args.repeats)
                plain_us = host_us(plain, grad, device, args.repeats)
            rows.append({"op": name, "mode": "grad" if grad else "no_grad",
                         "ours_us": round(ours_us, 1), "plain_us": round(plain_us, 1),
                         "ratio": round(ours_us / plain_us, 2)})
    print(f"host time per eager call, {device_name(device)}, torch {torch.__version__}")
    print_table(rows, ["op", "mode", "ours_us", "plain_us", "ratio"])
    write_json("op_overhead", device, rows, {"calls_per_round": CALLS, "repeats": args.repeats})


if __name__ == "__main__":
    main()
