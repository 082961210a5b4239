"""Benchmark of the padded-input assembly of one sector: all 16 backbone 3x3 convs.

Per sector count n, for the inputs of the 16 convs of the PointPillars backbone (blocks of 4/6/6
convs, channels 128/128/256, first conv of each block at stride 2; DESIGN.md §2), times:
  ours       context_pad(x, trailing, leading) for each conv
  reference  F.pad(torch.cat([trailing, x, leading], dim=2), (1, 1)), as the released code does
  halo       fill_context_halo_(padded, trailing, leading): the edges only, what the inference
             backbone pays when the previous conv's ReLU wrote the interior (padded_relu)
  relu_halo  fill_context_halo_(padded, trailing, leading, relu_input=y): the previous conv's
             ReLU written into the interior and the edges, one call (what the inference
             backbone runs)
  relu_then_halo  torch.clamp_min(y, 0, out=interior) then the halo fill: the same result in
             two calls
  copy       dst.copy_(src) of tensors of the padded size: the plain copy of the same bytes
  store      store_sector_rows_(trailing, maps, inputs, sector): every conv's input (the padded
             buffers' interiors, as the inference backbone keeps them) into the sector's rows of
             its full-sweep map and its last row into the trailing rows, one call (what the
             runtime runs after each sector)
  store_reference  the same as two copy_ per conv, into slices of the maps and trailing rows
On CUDA each path is timed eagerly and replayed from a CUDA graph (device time without host
launch overhead); the goal is padding within 1.2x of copy.

Usage: python benchmarks/bench_context_pad.py [--device cuda] [--dtype float16] [--batch 1]
       [--sectors 1 2 4 8 16 32] [--channels-last] [--repeats 50]
"""

import argparse

import torch
import torch.nn.functional as F
from torch._prims_common import suggest_memory_format

from common import device_name, measure, print_table, timing_modes, write_json
from polarstream import ops

# (channels, rows of the full sweep, columns) of the input of each backbone conv.
BACKBONE_INPUTS = ([(128, 512, 512)] + [(128, 256, 256)] * 3 + [(128, 256, 256)]
                   + [(128, 128, 128)] * 5 + [(128, 128, 128)] + [(256, 64, 64)] * 5)


def sector_tensors(n, batch, dtype, device, channels_last):
    """x, trailing, leading of every conv input of one sector of n."""
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    made = []
    for c, rows, cols in BACKBONE_INPUTS:
        h = max(rows // n, 1)
        make = lambda r: torch.randn(batch, c, r, cols, device=device, dtype=dtype).contiguous(memory_format=fmt)
        made.append((make(h), make(1), make(1)))
    return made


def paths(tensors, num_sectors):
    outs = [torch.empty_like(ops.context_pad(x, t, l)) for x, t, l in tensors]
    srcs = [torch.randn_like(o) for o in outs]
    padded = [ops.padded_buffer(x.shape, x) for x, _, _ in tensors]
    interiors = [ops.padded_interior(p) for p in padded]
    pre_relu = [torch.randn_like(x) for x, _, _ in tensors]
    maps = [x.new_zeros(x.shape[0], x.shape[1], num_sectors * x.shape[2], x.shape[3]).contiguous(
        memory_format=suggest_memory_format(x)) for x, _, _ in tensors]
    kept = [torch.empty_like(t) for _, t, _ in tensors]
    stored = num_sectors // 2  # the sector whose rows are written
    sector = torch.tensor(stored, device=interiors[0].device)

    def store_reference():
        for m, k, x in zip(maps, kept, interiors):
            h = x.shape[2]
            m[:, :, stored * h:(stored + 1) * h].copy_(x)
            k.copy_(x[:, :, h - 1:])

    def relu_then_halo():
        for p, inside, y, (_, t, l) in zip(padded, interiors, pre_relu, tensors):
            torch.clamp_min(y, 0, out=inside)
            ops.fill_context_halo_(p, t, l)

    return {
        "ours": lambda: [ops.context_pad(x, t, l) for x, t, l in tensors],
        "halo": lambda: [ops.fill_context_halo_(p, t, l) for p, (_, t, l) in zip(padded, tensors)],
        "relu_halo": lambda: [ops.fill_context_halo_(p, t, l, relu_input=y)
                              for p, y, (_, t, l) in zip(padded, pre_relu, tensors)],
        "relu_then_halo": relu_then_halo,
        "reference": lambda: [F.pad(torch.cat([t, x, l], dim=2), (1, 1)) for x, t, l in tensors],
        "copy": lambda: [o.copy_(s) for o, s in zip(outs, srcs)],
        "store": lambda: ops.store_sector_rows_(kept, maps, interiors, sector),
        "store_reference": store_reference,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--dtype", default="float32", choices=["float32", "float16", "bfloat16"])
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--sectors", type=int, nargs="+", default=[1, 2, 4, 8, 16, 32])
    parser.add_argument("--channels-last", action="store_true")
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    device, dtype = torch.device(args.device), getattr(torch, args.dtype)
    rows = []
    for n in args.sectors:
        tensors = sector_tensors(n, args.batch, dtype, device, args.channels_last)
        for (x, t, l), ref in zip(tensors, paths(tensors, n)["reference"]()):
            assert torch.equal(ops.context_pad(x, t, l), ref)
            y = torch.randn_like(x)
            fused = ops.fill_context_halo_(ops.padded_buffer(x.shape, x), t, l, relu_input=y)
            assert torch.equal(fused, ops.context_pad(torch.relu(y), t, l))
        row = {"sectors": n, "MB_written": round(sum(
            ops.context_pad(x, t, l).numel() for x, t, l in tensors) * x.element_size() / 2**20, 2)}
        for mode, wrap in timing_modes(device):
            for name, fn in paths(tensors, n).items():
                row[f"{name}_{mode}_ms"] = round(measure(wrap(fn), device, repeats=args.repeats)[0], 4)
            row[f"ours/copy_{mode}"] = round(row[f"ours_{mode}_ms"] / row[f"copy_{mode}_ms"], 3)
            row[f"halo/copy_{mode}"] = round(row[f"halo_{mode}_ms"] / row[f"copy_{mode}_ms"], 3)
            row[f"relu_halo/copy_{mode}"] = round(
                row[f"relu_halo_{mode}_ms"] / row[f"copy_{mode}_ms"], 3)
            row[f"relu_halo/relu_then_halo_{mode}"] = round(
                row[f"relu_halo_{mode}_ms"] / row[f"relu_then_halo_{mode}_ms"], 3)
            row[f"ref/ours_{mode}"] = round(row[f"reference_{mode}_ms"] / row[f"ours_{mode}_ms"], 3)
            row[f"store_ref/store_{mode}"] = round(
                row[f"store_reference_{mode}_ms"] / row[f"store_{mode}_ms"], 3)
        rows.append(row)
    print(f"device: {device_name(device)}  dtype: {args.dtype}  batch: {args.batch}  "
          f"channels_last: {args.channels_last}  (16 convs per sector, times in ms)")
    print_table(rows, list(rows[0].keys()))
    write_json("bench_context_pad", device, rows, {"args": vars(args)})


if __name__ == "__main__":
    main()
