"""The paper's Fig. 1 (right): PQ against end-to-end latency, one curve per method, from the rows
that ``streaming_table.py`` wrote.

End-to-end latency of n sectors = 50 / n ms (the time the lidar takes to sweep one sector at
20 Hz) + the measured mean runtime of one sector on the device of that run. Writes a PNG.

Usage: python experiments/latency_figure.py runs/table/table.json --out runs/table/pq_latency.png
"""

import argparse
import json
from typing import Dict, List

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from methods import METHOD_BY_NAME  # noqa: E402

SWEEP_MS = 50.0  # one revolution at 20 Hz


def curves(rows: List[Dict]) -> Dict[str, List[tuple]]:
    """Per method, (sectors, end-to-end latency ms, PQ) sorted by latency."""
    out: Dict[str, List[tuple]] = {}
    for row in rows:
        latency = SWEEP_MS / row["sectors"] + row["sector_runtime_ms"]
        out.setdefault(row["method"], []).append((row["sectors"], latency, row["PQ"]))
    return {name: sorted(points, key=lambda p: p[1]) for name, points in out.items()}


def plot(table: Dict, path: str) -> None:
    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=120)
    for name, points in curves(table["rows"]).items():
        ax.plot([p[1] for p in points], [100 * p[2] for p in points], marker="o",
                label=METHOD_BY_NAME[name].label)
        for n, latency, pq in points:
            ax.annotate(f"n={n}", (latency, 100 * pq), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")
    ax.set_xlabel(f"end-to-end latency (ms): 50/n + runtime per sector on {table['device']}")
    ax.set_ylabel("PQ (%)")
    ax.set_title(f"PQ vs end-to-end latency ({table['dataroot']})", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("table", help="table.json written by streaming_table.py")
    parser.add_argument("--out", required=True, help="PNG to write")
    args = parser.parse_args(argv)
    with open(args.table) as f:
        table = json.load(f)
    plot(table, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
