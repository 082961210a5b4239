"""Per-sector latency of the C++ deployment path against the Python runtime, same clouds, same run.

Exports a network's sector package (``polarstream export --format aoti`` for ``--device`` and
``--precision``), writes ``--sweeps`` lidar-like clouds of ``--points`` points, streams them
through ``build/cmake/polarstream_stream_sectors`` (its per-sector wall time, read from its JSON)
and through :class:`StreamingRuntime` with the same weights (its per-sector runtime), and prints
the medians and p90s after ``--warmup`` sweeps, with the ratio Python / C++. The C++ time is the
host clock around one sector (the package call, the context state and the stateful NMS); the
Python runtime's is its own sector timing (CUDA events on a GPU). Usage::

    python benchmarks/bench_cpp_stream.py --device cuda --network paper --sectors 4 --json
"""

import argparse
import json
import os
import statistics
import subprocess
import tempfile

import numpy as np
import torch

from common import device_name, lidar_like_cloud, print_table, write_json
from polarstream.data.sectors import slice_points
from polarstream.export.sector_package import write_sector_package
from polarstream.models import ContextMode, PolarStreamModel
from polarstream.models.inference import PRECISIONS, inference_model
from polarstream.models.registry import NETWORKS, network_config
from polarstream.streaming import StreamingRuntime

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PROGRAM = os.path.join(REPO, "build", "cmake", "polarstream_stream_sectors")


def clouds(count: int, points: int):
    """``count`` lidar-like clouds ``[N, 5]`` float32 (time lags of ten sweeps)."""
    out = []
    for seed in range(count):
        cloud = lidar_like_cloud(points, seed=seed, num_extra=2).numpy()
        cloud[:, 4] = np.random.default_rng(seed).choice(np.arange(10) * 0.05, len(cloud))
        out.append(cloud)
    return out


def cpp_sector_ms(program: str, package: str, sweeps, folder: str):
    """Per-sweep lists of the C++ program's per-sector milliseconds."""
    os.makedirs(os.path.join(folder, "clouds"))
    for i, cloud in enumerate(sweeps):
        cloud.tofile(os.path.join(folder, "clouds", f"{i:04d}.bin"))
    run = subprocess.run([program, package, os.path.join(folder, "clouds"),
                          os.path.join(folder, "out")], capture_output=True, text=True)
    if run.returncode != 0:
        raise RuntimeError(f"{program} failed: {run.stderr}")
    times = []
    for i in range(len(sweeps)):
        with open(os.path.join(folder, "out", f"{i:04d}.json")) as f:
            times.append(json.load(f)["sector_ms"])
    return times


def python_sector_ms(network, sweeps, device):
    """The same for the Python runtime over ``network`` (each cloud a sweep of one stream)."""
    runtime = StreamingRuntime(network, device)
    times = []
    for cloud in sweeps:
        times.append([runtime.process_sector(cloud[s.indices], s.sector, np.eye(4)).timing.runtime
                      for s in slice_points(cloud, runtime.num_sectors)])
        runtime.end_sweep()
    return times


def stats(times, warmup):
    flat = sorted(t for sweep in times[warmup:] for t in sweep)
    return round(statistics.median(flat), 3), round(flat[int(0.9 * (len(flat) - 1))], 3)


def bench(network_name, num_sectors, device, precision, points, sweeps, warmup, program):
    """One row: the C++ and Python per-sector median and p90 (ms), and their ratio."""
    torch.manual_seed(0)
    config = network_config(network_name, num_sectors, ContextMode.BIDIRECTIONAL)
    model = PolarStreamModel(config).to(device).eval()
    data = clouds(warmup + sweeps, points)
    with tempfile.TemporaryDirectory() as folder:
        package = os.path.join(folder, "sectors.pt2")
        write_sector_package(model, package, PRECISIONS[precision], device)
        cpp = stats(cpp_sector_ms(program, package, data, folder), warmup)
    python = stats(python_sector_ms(inference_model(model, PRECISIONS[precision]), data, device),
                   warmup)
    return {"network": network_name, "sectors": num_sectors, "precision": precision,
            "cpp_median_ms": cpp[0], "cpp_p90_ms": cpp[1], "python_median_ms": python[0],
            "python_p90_ms": python[1], "python_over_cpp": round(python[0] / cpp[0], 2)}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--network", default="paper", choices=tuple(NETWORKS))
    parser.add_argument("--precision", default="fp32", choices=tuple(PRECISIONS))
    parser.add_argument("--sectors", type=int, nargs="+", default=[4])
    parser.add_argument("--points", type=int, default=250_000)
    parser.add_argument("--sweeps", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--program", default=PROGRAM, help="the built C++ program")
    parser.add_argument("--json", action="store_true",
                        help="write benchmarks/results/cpp_stream_<device>.json")
    args = parser.parse_args()
    if not os.path.exists(args.program):
        parser.error(f"--program: {args.program} not built (cmake --build build/cmake)")
    device = torch.device(args.device)
    print(f"device: {device_name(device)}, {args.network} network with random weights, "
          f"{args.points} points, bidirectional context, {args.precision}")
    rows = [bench(args.network, n, device, args.precision, args.points, args.sweeps, args.warmup,
                  args.program) for n in args.sectors]
    print_table(rows, list(rows[0]))
    if args.json:
        write_json("cpp_stream", device, rows, {"points": args.points, "sweeps": args.sweeps})
    return rows


if __name__ == "__main__":
    main()
