"""Per-sector latency records of a stream: their summary, ``latency.json`` and a printed table."""

import json
import os
import statistics
from typing import Dict, List

from polarstream.models import ContextMode
from polarstream.streaming.timing import STAGES

LATENCY_NAME = "latency.json"


def latency_summary(records: List[Dict], num_sectors: int) -> Dict[str, float]:
    """Mean per-sector milliseconds of each stage, runtime and end-to-end; per-sweep runtime."""
    keys = STAGES + ("runtime", "capture", "end_to_end")
    summary = {f"sector_{k}_ms": statistics.fmean(r[k] for r in records) for k in keys}
    summary["sweep_runtime_ms"] = summary["sector_runtime_ms"] * num_sectors
    return summary


def write_latency(out: str, records: List[Dict], device: str, num_sectors: int,
                  context: ContextMode, nsweeps: int) -> Dict[str, float]:
    """Writes ``latency.json`` (device, sectors, context, sweeps per cloud, summary + per-sector
    records) into ``out``; returns the summary."""
    summary = latency_summary(records, num_sectors)
    with open(os.path.join(out, LATENCY_NAME), "w") as f:
        json.dump({"device": device, "sectors": num_sectors, "context": ContextMode(context).value,
                   "nsweeps": nsweeps, "summary": summary, "per_sector": records}, f, indent=1)
    return summary


def format_latency(summary: Dict[str, float]) -> str:
    lines = ["latency (mean ms per sector)"]
    lines += [f"  {key[len('sector_'):-3]:14s} {value:9.3f}" for key, value in summary.items()
              if key.startswith("sector_")]
    lines.append(f"  {'sweep runtime':14s} {summary['sweep_runtime_ms']:9.3f}")
    return "\n".join(lines)
