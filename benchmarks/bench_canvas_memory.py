"""Canvas size and memory per sector: polar pillars against Cartesian pillars (the paper's
supplementary memory table).

For n = 1..32 the canvas of one sector is ``[1, C, rows, cols]`` on the sector's grid: a band of
512 / n azimuth rows of the polar grid, or the minimal rectangle of 0.2 m cells around the
sector's wedge for Cartesian pillars (``polarstream.models.cartesian_sectors``). The bytes are
those of the canvas that the paper network's pillar net returns for sector 0 of a lidar-like
cloud, in the network's dtype (float32 unless --dtype). The paper's numbers are printed beside
ours; they count another canvas width, so compare the ratios.

Usage: python benchmarks/bench_canvas_memory.py [--dtype float32|bfloat16|float16] [--device D]
"""

import argparse

import torch

from common import lidar_like_cloud, print_table, write_json
from polarstream.data.sectors import SECTOR_COUNTS, slice_points
from polarstream.models import PolarStreamModel
from polarstream.models.registry import network_config

PAPER_MB = {"cartesian": (33.6, 16.8, 8.4, 8.4, 4.2, 2.1), "polar": (33.6, 16.8, 8.4, 4.2, 2.1, 1.3)}


@torch.no_grad()
def canvas_bytes(config, points: torch.Tensor, dtype: torch.dtype, device: torch.device) -> int:
    """Bytes of the canvas the pillar net of ``config`` returns for sector 0's ``points [N, 5]``."""
    model = PolarStreamModel(config).to(device, dtype).eval()
    canvas = model.pillarize(points.to(device, dtype)).canvas
    return canvas.numel() * canvas.element_size()


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dtype", default="float32", choices=["float32", "bfloat16", "float16"])
    parser.add_argument("--device", default="cpu", help="where the pillar net runs (the sizes do "
                                                        "not depend on it; default: %(default)s)")
    args = parser.parse_args()
    dtype, device = getattr(torch, args.dtype), torch.device(args.device)
    cloud = lidar_like_cloud(250_000).numpy()
    rows = []
    for k, n in enumerate(SECTOR_COUNTS):
        sector0 = next(part for part in slice_points(cloud, n) if part.sector == 0)
        points = torch.from_numpy(cloud[sector0.indices]).float()
        polar, cartesian = network_config("paper", n), network_config("cartesian", n)
        polar_mb = canvas_bytes(polar, points, dtype, device) / 1e6
        cart_mb = canvas_bytes(cartesian, points, dtype, device) / 1e6
        rows.append({
            "sectors": n,
            "polar rows x cols": "x".join(map(str, polar.sector_grid.shape)),
            "cartesian rows x cols": "x".join(map(str, cartesian.sector_grid.shape)),
            "polar MB": round(polar_mb, 2), "cartesian MB": round(cart_mb, 2),
            "cartesian / polar": round(cart_mb / polar_mb, 2),
            "paper polar MB": PAPER_MB["polar"][k], "paper cartesian MB": PAPER_MB["cartesian"][k],
            "paper cartesian / polar": round(PAPER_MB["cartesian"][k] / PAPER_MB["polar"][k], 2),
        })
    print(f"canvas per sector, {args.dtype}, {polar.pillars.channels[-1]} channels "
          "(paper: nuScenes setting of the authors, for orientation)")
    print_table(rows, list(rows[0]))
    write_json("bench_canvas_memory", device, rows, {"dtype": args.dtype})


if __name__ == "__main__":
    main()
