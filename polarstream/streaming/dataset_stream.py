"""Streaming a dataset split and scoring it: each key frame's cloud sector by sector through the
:class:`~polarstream.streaming.runtime.StreamingRuntime`, devkit-format results and per-sector
latencies written to a folder, the devkit scores of exactly the streamed key frames.

Used by ``polarstream stream``, the evaluation during training, the demo, the exporter and the
experiments."""

import os
from typing import Callable, Dict, List, NamedTuple, Optional, Sequence, Union

import numpy as np
import torch
from torch.utils.data import DataLoader, Subset
from tqdm import tqdm

from polarstream.data.dataset import LidarKeyframeDataset
from polarstream.data.sectors import slice_points
from polarstream.eval.subset import SampleSubsetView
from polarstream.models import ContextMode, ModelConfig, PolarStreamModel
from polarstream.models.registry import default_nsweeps
from polarstream.streaming.latency import write_latency
from polarstream.streaming.runtime import SectorResult, StreamingRuntime, SweepResult

# on_sector(indices [Ni] rows of the sector's points in the cloud, result) after each sector.
SectorCallback = Callable[[np.ndarray, SectorResult], None]
# on_item(dataset index, item) -> the on_sector callback of that item's sweep, or None.
ItemCallback = Callable[[int, Dict], Optional[SectorCallback]]


def stream_cloud(runtime: StreamingRuntime, points: np.ndarray, num_keyframe: int,
                 pose: np.ndarray, on_sector: Optional[SectorCallback] = None) -> SweepResult:
    """Feeds one accumulated cloud ``[N, 5]`` sector by sector and ends the sweep.

    ``on_sector(indices, result)`` is called after every sector with the rows of its points.
    """
    for sector in slice_points(points, runtime.num_sectors):
        result = runtime.process_sector(points[sector.indices], sector.sector, pose,
                                        indices=sector.indices,
                                        keyframe=sector.indices < num_keyframe)
        if on_sector is not None:
            on_sector(sector.indices, result)
    return runtime.end_sweep()


def stream_item(runtime: StreamingRuntime, item: Dict,
                on_sector: Optional[SectorCallback] = None) -> SweepResult:
    """Streams one dataset item as a fresh stream: when the network reads the previous sweep
    (bidirectional context, STROBE's memory) its previous cloud first, then its own cloud
    (``on_sector`` sees only the latter's sectors)."""
    pose, token = item["global_from_lidar"], item["sample_token"]
    runtime.reset()
    if runtime.config.uses_previous_sweep and "prev_points" in item:
        previous = item["prev_points"]
        stream_cloud(runtime, previous, len(previous), pose @ item["prev_to_current"])
    num_key = item["num_keyframe_points"]
    sweep = stream_cloud(runtime, item["points"], num_key, pose, on_sector)
    if not torch.equal(sweep.point_indices, torch.arange(num_key)):
        raise RuntimeError(f"{token}: the sweep did not label every key-frame point")
    return sweep


def _only_item(items):
    """Collate of a batch of one: the dataset item itself, arrays untouched."""
    return items[0]


def _items(dataset, indices: Sequence[int], workers: int):
    """(index, item) of ``indices`` in order, loaded ahead by ``workers`` processes (0: inline)."""
    if workers == 0:
        return ((i, dataset[i]) for i in indices)
    loader = DataLoader(Subset(dataset, list(indices)), batch_size=1, num_workers=workers,
                        collate_fn=_only_item)
    return zip(indices, loader)


def stream_samples(runtime: StreamingRuntime, dataset, indices: Sequence[int], out: str,
                   on_item: Optional[ItemCallback] = None, workers: int = 0) -> List[Dict]:
    """Streams the dataset items ``indices`` and writes their results into ``out``.

    Writes ``detection_results.json`` (exactly these samples' tokens), ``lidarseg/<split>`` and
    ``panoptic/<split>``; returns one latency record per sector (sample token, sector, stages).
    ``on_item(index, item)`` may return an ``on_sector`` callback for that item's sweep.
    ``workers`` processes load the items ahead of the streaming.
    """
    from polarstream.eval.detection_results import lidar_detections_to_results, write_detection_results
    from polarstream.eval.evaluate import DETECTION_RESULTS_NAME
    from polarstream.eval.segmentation_results import write_lidarseg, write_panoptic

    os.makedirs(out, exist_ok=True)
    detections, latencies, tokens = {}, [], []
    context = runtime.config.context.value
    for i, item in tqdm(_items(dataset, indices, workers), total=len(indices),
                        desc=f"stream n={runtime.num_sectors} {context}", unit="sample"):
        token = item["sample_token"]
        sweep = stream_item(runtime, item, on_item(i, item) if on_item is not None else None)
        found = sweep.detections
        detections[token] = lidar_detections_to_results(
            token, item["global_from_lidar"], found.boxes.double().numpy(),
            found.velocities.double().numpy(), found.labels.numpy(), found.scores.double().numpy())
        write_lidarseg(out, dataset.split, item["lidar_token"], sweep.labels.numpy())
        write_panoptic(out, dataset.split, item["lidar_token"], sweep.panoptic.numpy())
        latencies += [{"sample_token": token, "sector": s, **t.as_dict()}
                      for s, t in zip(sweep.sectors, sweep.timings)]
        tokens.append(token)
    write_detection_results(os.path.join(out, DETECTION_RESULTS_NAME), detections, tokens)
    return latencies


def stream_nsweeps(requested: Optional[int], config: ModelConfig, options: Dict) -> int:
    """Sweeps per cloud to stream ``config``'s network with: ``requested`` (``--nsweeps``), else
    the ``nsweeps`` of its training ``options``
    (:func:`polarstream.models.shipped_weights.training_options`), else 1 for STROBE's sweep
    memory and 10 for every other network."""
    if requested is not None:
        if requested < 1:
            raise ValueError(f"--nsweeps must be >= 1, got {requested}")
        return requested
    if options.get("nsweeps") is not None:
        return int(options["nsweeps"])
    return default_nsweeps(config)


def streaming_dataset(dataroot: str, version: str, split: str, config: ModelConfig, nsweeps: int,
                      cache_dir: Optional[str] = None, nusc=None) -> LidarKeyframeDataset:
    """The key frames of a split as ``config``'s network streams them: ``nsweeps`` sweeps per
    cloud, and the cloud one sweep earlier when it reads the previous sweep (bidirectional
    context, STROBE's memory)."""
    return LidarKeyframeDataset(dataroot, version, split, nsweeps=nsweeps,
                                with_previous=config.uses_previous_sweep, cache_dir=cache_dir,
                                nusc=nusc)


class StreamScores(NamedTuple):
    """metrics: the ``evaluate_all`` summary; latency: the ``latency_summary``; records: one
    latency record per sector; samples: the dataset indices streamed."""

    metrics: Dict
    latency: Dict[str, float]
    records: List[Dict]
    samples: List[int]


def stream_and_score(model: PolarStreamModel, nusc, dataset, indices: Sequence[int], out: str,
                     device: torch.device, on_item: Optional[ItemCallback] = None,
                     max_points: Optional[Union[int, str]] = None,
                     compile_step: bool = False) -> StreamScores:
    """Streams ``dataset[i]`` for ``i`` in ``indices`` (n sectors and context of
    ``model.config``), writes the results folder ``out`` (with ``latency.json``) and scores
    exactly those key frames with the devkit (the whole split through ``nusc`` itself).
    ``max_points`` (and ``compile_step``): stream in the runtime's static mode
    (``StreamingRuntime``)."""
    from polarstream.eval.evaluate import evaluate_all

    indices = list(indices)
    if not indices:
        raise ValueError("no sample to stream")
    runtime = StreamingRuntime(model, device, max_points=max_points, compile_step=compile_step)
    records = stream_samples(runtime, dataset, indices, out, on_item)
    latency = write_latency(out, records, device.type, model.config.num_sectors,
                            model.config.context, dataset.nsweeps)
    scored = nusc
    if len(indices) < len(dataset):
        scored = SampleSubsetView(nusc, sample_tokens(dataset, indices))
    return StreamScores(evaluate_all(scored, out, dataset.split), latency, records, indices)


def sample_tokens(dataset, indices: Sequence[int]) -> List[str]:
    return [dataset.samples[i]["sample_token"] for i in indices]


def check_device(device: str) -> None:
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda but no CUDA device is available")


def with_streaming(model: PolarStreamModel, num_sectors: int,
                   context: ContextMode) -> PolarStreamModel:
    """The same weights run with another sector count and context mode."""
    streamed = PolarStreamModel(model.config.with_streaming(num_sectors, context))
    streamed.load_state_dict(model.state_dict())
    return streamed
