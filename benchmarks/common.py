"""Timing, synthetic lidar clouds and report helpers shared by the benchmark scripts."""

import json
import os
import platform
import shlex
import statistics
import sys
import time
from datetime import date

import numpy as np
import torch

RESULTS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")


def lidar_like_cloud(num_points, seed=0, num_extra=2):
    """[N, 3 + E] float32 nuScenes-like cloud: density falling with range, ground-heavy z."""
    rng = np.random.default_rng(seed)
    r = np.exp(rng.uniform(np.log(0.5), np.log(70.0), num_points))
    theta = rng.uniform(-np.pi, np.pi, num_points)
    z = np.where(rng.random(num_points) < 0.6, rng.normal(-1.8, 0.1, num_points),
                 rng.uniform(-2.0, 2.5, num_points))
    extra = rng.random((num_points, num_extra))
    return torch.from_numpy(np.column_stack([r * np.cos(theta), r * np.sin(theta), z, extra])
                            .astype(np.float32))


def benchmark_network(network, num_sectors, checkpoint=None):
    """A ``PolarStreamModel`` in eval mode with ``num_sectors`` sectors and bidirectional
    context, det + seg, on the CPU: the registry's ``network`` with random weights (seed 0), or
    with ``checkpoint`` (a weights file or checkpoint path) that file's network and weights
    (``network`` unused)."""
    from polarstream.models import ContextMode, PolarStreamModel
    from polarstream.models.registry import network_config
    from polarstream.models.shipped_weights import load_any_model
    from polarstream.streaming.dataset_stream import with_streaming

    if checkpoint is None:
        torch.manual_seed(0)
        config = network_config(network, num_sectors, ContextMode.BIDIRECTIONAL)
        return PolarStreamModel(config).eval()
    model = load_any_model(checkpoint).model
    return with_streaming(model, num_sectors, ContextMode.BIDIRECTIONAL).eval()


def add_checkpoint_argument(parser):
    """``--checkpoint``: trained weights instead of the random ones of ``--network``."""
    parser.add_argument("--checkpoint", metavar="PATH",
                        help="a weights file or checkpoint (e.g. the shipped "
                             "polarstream/weights/polarstream_paper_n4.pt): its network and "
                             "trained weights instead of --network's random ones")


def measure(fn, device, warmup=10, repeats=50):
    """Median and 90th percentile wall time of fn() in milliseconds (CUDA events on GPU)."""
    for _ in range(warmup):
        fn()
    times = []
    if device.type == "cuda":
        torch.cuda.synchronize()
        for _ in range(repeats):
            start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            start.record()
            fn()
            end.record()
            end.synchronize()
            times.append(start.elapsed_time(end))
    else:
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            times.append((time.perf_counter() - t0) * 1e3)
    times.sort()
    return statistics.median(times), times[int(0.9 * (len(times) - 1))]


def cuda_graph(fn):
    """``(replay, output)``: ``fn()`` captured in a CUDA graph after three warm-up calls on a
    side stream; ``output`` is what the captured call returned, which every replay rewrites."""
    stream = torch.cuda.Stream()
    stream.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(stream):
        for _ in range(3):
            fn()
    torch.cuda.current_stream().wait_stream(stream)
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        output = fn()
    return graph.replay, output


def timing_modes(device):
    """``[(mode, wrap)]``: how a path is timed, ``wrap(fn)`` giving the callable to measure:
    "eager" (as it is) and, on CUDA, "graph" (replayed from a CUDA graph: device time without
    host launch overhead)."""
    modes = [("eager", lambda fn: fn)]
    if device.type == "cuda":
        modes.append(("graph", lambda fn: cuda_graph(fn)[0]))
    return modes


def synchronize(device):
    """Waits for ``device`` (a no-op on the CPU)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def copy_bandwidth(device, num_bytes=256 * 2**20):
    """Measured device copy bandwidth in bytes/s (bytes read + written per second)."""
    src = torch.empty(num_bytes // 4, dtype=torch.float32, device=device)
    dst = torch.empty_like(src)
    median, _ = measure(lambda: dst.copy_(src), device, warmup=5, repeats=20)
    return 2 * num_bytes / (median * 1e-3)


def device_name(device):
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"{platform.processor() or platform.machine()} ({torch.get_num_threads()} threads)"


def print_table(rows, columns):
    widths = [max([len(c), *(len(f"{r[c]}") for r in rows)]) for c in columns]
    print("  ".join(c.rjust(w) for c, w in zip(columns, widths)))
    for r in rows:
        print("  ".join(f"{r[c]}".rjust(w) for c, w in zip(columns, widths)))


def write_json(name, device, rows, extra=None):
    os.makedirs(RESULTS_DIR, exist_ok=True)
    path = os.path.join(RESULTS_DIR, f"{name}_{device.type}.json")
    payload = {"date": date.today().isoformat(), "device": device_name(device),
               "torch": torch.__version__, "cuda": torch.version.cuda,
               "command": shlex.join(["python", *sys.argv]), "rows": rows, **(extra or {})}
    with open(path, "w") as f:
        json.dump(payload, f, indent=2)
    print(f"wrote {path}")
    return path
