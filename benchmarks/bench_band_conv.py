"""Benchmark of the range-stratified (band) convs of the offset branch: three ways to run them.

For the two convs of the paper network's offset branch (64 -> 64 and 64 -> 2 channels, 3x3, 8
range bands of the 128 head columns) on one sector of n (128 / n head rows), times:
  grouped    band_conv: the bands laid side by side in channels and one grouped conv (what the
             inference form runs on a CPU, and training everywhere)
  dense      dense_band_conv: one dense conv with every band's kernel stacked in the output
             channels (S times the arithmetic), then each band's columns taken from its own
             kernel's channels (one copy; what the inference form runs on a GPU)
  reference  per band, a plain conv of the band with its halo columns, then torch.cat (plain
             PyTorch)
checked equal first (to the dtype's rounding), each timed eagerly and, on CUDA, replayed from a
CUDA graph. `dense` trades S times the FLOPs for no channel slicing and no band rearrangement.

Usage: python benchmarks/bench_band_conv.py [--device cuda] [--dtype bfloat16] [--sectors 1 4 32]
       [--channels-last] [--repeats 50]
"""

import argparse

import torch
import torch.nn.functional as F

from common import device_name, measure, print_table, timing_modes, write_json
from polarstream.nn.range_stratified_conv import band_conv, dense_band_conv

STRATA, COLUMNS, ROWS = 8, 128, 128  # the paper network's head grid at stride 4
CONVS = [(64, 64), (64, 2)]          # (in, out) channels of the offset branch's two band convs


def reference_band_conv(x, weight, bias, num_strata):
    """Per band, a plain conv of the band and its halo columns; the bands concatenated."""
    s, k = num_strata, weight.shape[-1]
    halo, band = k // 2, x.shape[3] // s
    padded = F.pad(x, (halo, halo))
    kernels = weight.unflatten(0, (s, -1))
    biases = [None] * s if bias is None else bias.unflatten(0, (s, -1))
    return torch.cat([F.conv2d(padded[..., j * band:(j + 1) * band + 2 * halo], kernels[j],
                               biases[j], padding=(halo, 0)) for j in range(s)], dim=3)


METHODS = {"grouped": band_conv, "dense": dense_band_conv, "reference": reference_band_conv}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--dtype", default="bfloat16", choices=["float32", "bfloat16"])
    parser.add_argument("--sectors", type=int, nargs="+", default=[1, 4, 32])
    parser.add_argument("--channels-last", action="store_true")
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    device, dtype = torch.device(args.device), getattr(torch, args.dtype)
    fmt = torch.channels_last if args.channels_last else torch.contiguous_format
    torch.manual_seed(0)
    rows = []
    for n in args.sectors:
        for cin, cout in CONVS:
            x = torch.randn(1, cin, ROWS // n, COLUMNS, device=device, dtype=dtype).contiguous(
                memory_format=fmt)
            weight = (torch.randn(STRATA * cout, cin, 3, 3, device=device, dtype=dtype)
                      / (3 * cin ** 0.5)).contiguous(memory_format=fmt)
            bias = torch.randn(STRATA * cout, device=device, dtype=dtype)
            want = reference_band_conv(x.float(), weight.float(), bias.float(), STRATA)
            tolerance = 1e-4 if dtype == torch.float32 else 3e-2
            for name, fn in METHODS.items():
                torch.testing.assert_close(fn(x, weight, bias, STRATA).float(), want,
                                           rtol=tolerance, atol=tolerance, msg=name)
            row = {"sectors": n, "conv": f"{cin}->{cout}"}
            for mode, wrap in timing_modes(device):
                for name, fn in METHODS.items():
                    call = wrap(lambda fn=fn: fn(x, weight, bias, STRATA))
                    row[f"{name}_{mode}_ms"] = round(measure(call, device,
                                                             repeats=args.repeats)[0], 4)
                row[f"dense/grouped_{mode}"] = round(
                    row[f"dense_{mode}_ms"] / row[f"grouped_{mode}_ms"], 3)
                row[f"reference/grouped_{mode}"] = round(
                    row[f"reference_{mode}_ms"] / row[f"grouped_{mode}_ms"], 3)
            rows.append(row)
    print(f"device: {device_name(device)}  dtype: {args.dtype}  channels_last: "
          f"{args.channels_last}  ({STRATA} bands of {COLUMNS} columns, times in ms)")
    print_table(rows, list(rows[0].keys()))
    write_json("bench_band_conv", device, rows, {"args": vars(args)})


if __name__ == "__main__":
    main()
