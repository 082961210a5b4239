"""Streaming runtime: feed sectors as they arrive, get boxes and labels per sector and per sweep."""

from polarstream.streaming.context import StreamContext
from polarstream.streaming.runtime import SectorResult, StreamingRuntime, SweepResult
from polarstream.streaming.timing import SectorTiming

__all__ = ["SectorResult", "SectorTiming", "StreamContext", "StreamingRuntime", "SweepResult"]
