"""Markdown of the benchmarks' JSON results, to paste into benchmarks/RESULTS.md.

Per file: a heading with the benchmark's name, a line with the date, the device, torch and CUDA
versions and the command that wrote it, then its rows as a table (nested values as
``key.subkey`` columns, the columns in the order they first appear).

Usage: python benchmarks/results_markdown.py [FILE.json ...]   (default: benchmarks/results/*.json)
"""

import argparse
import glob
import json
import os
from typing import Dict, List

from common import RESULTS_DIR


def flat(row: Dict, prefix: str = "") -> Dict:
    """``row`` with nested dicts spread into ``outer.inner`` keys."""
    out = {}
    for key, value in row.items():
        if isinstance(value, dict):
            out.update(flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def table(rows: List[Dict]) -> str:
    rows = [flat(r) for r in rows]
    columns = list(dict.fromkeys(key for r in rows for key in r))
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(str(r.get(c, "")) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def section(path: str) -> str:
    with open(path) as f:
        result = json.load(f)
    name = os.path.splitext(os.path.basename(path))[0]
    facts = [result.get("date", "date unknown"), result.get("device", "device unknown"),
             f"torch {result.get('torch', '?')}"]
    if result.get("cuda"):
        facts.append(f"CUDA {result['cuda']}")
    lines = [f"### {name}", "", ", ".join(facts)]
    if result.get("command"):
        lines.append(f"`{result['command']}`")
    return "\n".join(lines + ["", table(result.get("rows", []))])


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("files", nargs="*", help="JSON results (default: benchmarks/results/*.json)")
    args = parser.parse_args()
    files = args.files or sorted(glob.glob(os.path.join(RESULTS_DIR, "*.json")))
    if not files:
        parser.error(f"no JSON results given and none in {RESULTS_DIR}")
    print("\n\n".join(section(path) for path in files))


if __name__ == "__main__":
    main()
