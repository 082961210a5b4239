"""Named profiler ranges around the stages of a sector step, what
``benchmarks/profile_sector_step.py`` sums the kernels of a sector by."""

import contextlib

import torch

STAGE_PREFIX = "stage/"
# The stages in the order a sector runs them (SectorStep, then StaticSector around it).
STAGES = ("points", "pillarize", "backbone", "heads", "decode", "point_labels", "store_rows",
          "nms", "pack")


def stage(name: str):
    """A ``torch.profiler.record_function`` range ``stage/<name>`` (``name`` in ``STAGES``);
    nothing under ``torch.compile``, which would only warn that it ignores the range. Outside a
    profiler a range costs about a microsecond of host time; a CUDA graph replay runs none."""
    if name not in STAGES:
        raise ValueError(f"unknown stage {name!r}; the stages are {STAGES}")
    if torch.compiler.is_compiling():
        return contextlib.nullcontext()
    return torch.profiler.record_function(STAGE_PREFIX + name)
