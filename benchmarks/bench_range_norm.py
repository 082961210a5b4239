"""Benchmark of range-stratified normalization at the detection head's shapes.

Training step (forward + backward), B x C x H x W with W = 128 range columns cut into S bands:
  ours_batch   range_stratified_norm(mode="batch") with running statistics
  loop_batch   a loop of S F.batch_norm calls on the bands + torch.cat
  ours_group   range_stratified_norm(mode="group")
  split_group  torch.split along W + one nn.GroupNorm per band + torch.cat (the released code)
Goal: ours_batch at least 2x faster than loop_batch for S = 8.

Inference (no grad), head shared conv 3x3 384->64 and reg conv (stratified 3x3 64->64):
  conv+norm    conv followed by RangeStratifiedBatchNorm2d in eval
  folded       fold_into_conv(conv, norm)
  conv         the conv alone (the cost of folded inference should match it)

Inference, the heat map's instance norm + ReLU (B = 1, C = 64, W = 128, H = 128 / n for the
sector counts of --instance-sectors, bf16 channels_last, no grad):
  ours         range_stratified_norm(mode="group", one stratum, one group per channel, relu=True)
  torch        F.instance_norm then F.relu (what the inference head runs)

Usage: python benchmarks/bench_range_norm.py [--device cuda] [--dtype float32] [--batch 8]
       [--heights 128 32 8 4] [--strata 8] [--groups 32] [--repeats 50]
"""

import argparse

import torch
import torch.nn.functional as F
from torch import nn

from common import device_name, measure, print_table, write_json
from polarstream import ops
from polarstream.nn import RangeStratifiedBatchNorm2d, RangeStratifiedConv2d, fold_into_conv


def training_paths(x, s, groups):
    c = x.shape[1]
    w = torch.ones(s, c, device=x.device, requires_grad=True)
    b = torch.zeros(s, c, device=x.device, requires_grad=True)
    rm, rv = torch.zeros(s, c, device=x.device), torch.ones(s, c, device=x.device)
    norms = nn.ModuleList(nn.GroupNorm(groups, c) for _ in range(s)).to(x.device)
    band = x.shape[3] // s
    grad = torch.randn_like(x)

    def step(fn):
        def run():
            fn().backward(grad)
        return run

    return {
        "ours_batch": step(lambda: ops.range_stratified_norm(x, w, b, rm, rv, s, True)),
        "loop_batch": step(lambda: torch.cat([
            F.batch_norm(x[..., i * band:(i + 1) * band], rm[i], rv[i], w[i], b[i], True)
            for i in range(s)], dim=3)),
        "ours_group": step(lambda: ops.range_stratified_norm(x, w, b, None, None, s, True,
                                                             mode="group", num_groups=groups)),
        "split_group": step(lambda: torch.cat([n(p) for n, p in zip(norms, x.split(band, dim=3))],
                                              dim=3)),
    }


def inference_rows(args, device, dtype):
    rows = []
    s = args.strata
    for name, conv in (("shared 384->64", nn.Conv2d(384, 64, 3, padding=1)),
                       ("reg stratified 64->64", RangeStratifiedConv2d(64, 64, 3, s))):
        conv = conv.to(device, dtype).eval()
        norm = RangeStratifiedBatchNorm2d(64, s).to(device, dtype).eval()
        with torch.no_grad():
            norm.running_var.uniform_(0.5, 2.0)
            norm.running_mean.normal_()
        folded = fold_into_conv(conv, norm)
        for h in args.heights:
            x = torch.randn(args.batch, conv.weight.shape[-3], h, 128, device=device, dtype=dtype)
            row = {"conv": name, "H": h}
            with torch.no_grad():
                for label, fn in (("conv+norm", lambda: norm(conv(x))), ("folded", lambda: folded(x)),
                                  ("conv", lambda: conv(x))):
                    row[f"{label}_ms"] = round(measure(fn, device, repeats=args.repeats)[0], 4)
            row["folded/conv"] = round(row["folded_ms"] / row["conv_ms"], 3)
            rows.append(row)
    return rows


def instance_norm_rows(args, device):
    """The heat map's instance norm + ReLU of one sector, ours against torch's."""
    rows = []
    c, dtype = 64, torch.bfloat16
    weight, bias = torch.rand(1, c, device=device) + 0.5, torch.randn(1, c, device=device)
    for n in args.instance_sectors:
        x = (torch.randn(1, c, 128 // n, 128, device=device) * 2 + 3).to(dtype).contiguous(
            memory_format=torch.channels_last)
        paths = {"ours": lambda: ops.range_stratified_norm(x, weight, bias, None, None, 1, True,
                                                           mode="group", num_groups=c, relu=True),
                 "torch": lambda: F.relu(F.instance_norm(x, weight=weight[0].to(dtype),
                                                         bias=bias[0].to(dtype)))}
        with torch.no_grad():
            torch.testing.assert_close(paths["ours"]().float(), paths["torch"]().float(),
                                       rtol=3e-2, atol=3e-2)
            row = {"sectors": n, "H": 128 // n}
            for name, fn in paths.items():
                row[f"{name}_ms"] = round(measure(fn, device, repeats=args.repeats)[0], 4)
        row["torch/ours"] = round(row["torch_ms"] / row["ours_ms"], 3)
        rows.append(row)
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--dtype", default="float32", choices=["float32", "float16", "bfloat16"])
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--channels", type=int, default=64)
    parser.add_argument("--heights", type=int, nargs="+", default=[128, 32, 8, 4])
    parser.add_argument("--strata", type=int, default=8)
    parser.add_argument("--groups", type=int, default=32)
    parser.add_argument("--instance-sectors", type=int, nargs="+", default=[1, 4, 32])
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    device, dtype = torch.device(args.device), getattr(torch, args.dtype)
    rows = []
    for h in args.heights:
        x = torch.randn(args.batch, args.channels, h, 128, device=device, dtype=dtype,
                        requires_grad=True)
        row = {"B": args.batch, "C": args.channels, "H": h, "W": 128, "S": args.strata}
        for name, fn in training_paths(x, args.strata, args.groups).items():
            row[f"{name}_ms"] = round(measure(fn, device, repeats=args.repeats)[0], 4)
        row["loop/ours_batch"] = round(row["loop_batch_ms"] / row["ours_batch_ms"], 3)
        row["split/ours_group"] = round(row["split_group_ms"] / row["ours_group_ms"], 3)
        rows.append(row)
    print(f"device: {device_name(device)}  dtype: {args.dtype}  (forward + backward, ms)")
    print_table(rows, list(rows[0].keys()))
    inference = inference_rows(args, device, dtype)
    print("inference (no grad, ms)")
    print_table(inference, list(inference[0].keys()))
    instance = instance_norm_rows(args, device)
    print("instance norm + ReLU of one sector (inference, bf16 channels_last, ms)")
    print_table(instance, list(instance[0].keys()))
    write_json("bench_range_norm", device, rows,
               {"inference": inference, "instance_norm": instance, "args": vars(args)})


if __name__ == "__main__":
    main()
