"""Per-stage latency of one sector: CUDA events on GPU, the host clock on CPU."""

import time
from typing import Callable, Dict, List, NamedTuple

import torch

STAGES = ("pillarization", "backbone", "heads", "postprocess")
SWEEP_PERIOD_MS = 50.0  # nuScenes lidar at 20 Hz: the default sweep period


class SectorTiming(NamedTuple):
    """Milliseconds per stage of one sector, its runtime, its capture time (the sweep period / n:
    how long the lidar takes to deliver the sector) and their sum."""

    pillarization: float
    backbone: float
    heads: float
    postprocess: float
    runtime: float
    capture: float
    end_to_end: float

    def as_dict(self) -> Dict[str, float]:
        return self._asdict()


class StageTimer:
    """Marks stage boundaries; ``finish`` waits for the device once and returns the timing
    (``sweep_period_ms``: one revolution of the lidar)."""

    def __init__(self, device: torch.device, num_sectors: int,
                 sweep_period_ms: float = SWEEP_PERIOD_MS):
        if not sweep_period_ms > 0:
            raise ValueError(f"sweep_period_ms must be > 0, got {sweep_period_ms}")
        self.device = device
        self.cuda = device.type == "cuda"
        self.capture = sweep_period_ms / num_sectors
        self._marks: List = []

    def start(self) -> None:
        self._marks = []
        self.mark()

    def mark(self) -> None:
        if self.cuda:
            event = torch.cuda.Event(enable_timing=True)
            event.record(torch.cuda.current_stream(self.device))
            self._marks.append(event)
        else:
            self._marks.append(time.perf_counter())

    def skip(self, stages: int) -> None:
        """Marks ``stages`` stages that take no time (no event recorded: they end where the
        last marked stage ended)."""
        self._marks.extend([self._marks[-1]] * stages)

    def finish(self) -> SectorTiming:
        """The timing of the marked stages (waits for the device once)."""
        return self.finish_later()()

    def finish_later(self) -> Callable[[], SectorTiming]:
        """The timing without waiting now: a function that waits for the device and returns it."""
        if len(self._marks) != len(STAGES) + 1:
            raise RuntimeError(f"expected {len(STAGES) + 1} marks, got {len(self._marks)}")
        marks, cuda, capture = list(self._marks), self.cuda, self.capture

        def timing() -> SectorTiming:
            if cuda:
                marks[-1].synchronize()
                spans = [a.elapsed_time(b) for a, b in zip(marks, marks[1:])]
            else:
                spans = [(b - a) * 1e3 for a, b in zip(marks, marks[1:])]
            runtime = sum(spans)
            return SectorTiming(*spans, runtime, capture, capture + runtime)
        return timing
