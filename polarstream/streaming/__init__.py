"""Streaming runtime: feed sectors as they arrive, get boxes and labels per sector and per sweep.

``polarstream.streaming.dataset_stream`` (a layer above: it reads datasets and scores) streams a
whole dataset split through the runtime. The names below load on first use, so that
``polarstream stream --help`` imports without torch."""

import importlib

_MODULE_OF = {"StreamContext": "polarstream.streaming.context",
              "SectorResult": "polarstream.streaming.runtime",
              "StreamingRuntime": "polarstream.streaming.runtime",
              "SweepResult": "polarstream.streaming.runtime",
              "SectorTiming": "polarstream.streaming.timing"}
__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    if name not in _MODULE_OF:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(_MODULE_OF[name]), name)
