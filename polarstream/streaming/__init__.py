"""Streaming runtime: feed sectors as they arrive, get boxes and labels per sector and per sweep.

``polarstream.streaming.dataset_stream`` (a layer above: it reads datasets and scores) streams a
whole dataset split through the runtime."""

from polarstream.streaming.context import StreamContext
from polarstream.streaming.runtime import SectorResult, StreamingRuntime, SweepResult
from polarstream.streaming.timing import SectorTiming

__all__ = ["SectorResult", "SectorTiming", "StreamContext", "StreamingRuntime", "SweepResult"]
