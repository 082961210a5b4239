"""Stream some or all key frames of a split through a model and score them with the devkit."""

import itertools
from typing import Dict, List, NamedTuple, Optional, Sequence

import torch

from polarstream.demo.eval_subset import SampleSubsetView
from polarstream.models import PolarStreamModel
from polarstream.streaming.cli import ItemCallback, stream_samples, write_latency
from polarstream.streaming.runtime import StreamingRuntime


# Key frames the demo streams by default (a few minutes of a 2-core CPU with the paper network).
DEMO_SAMPLES = 24


class StreamScores(NamedTuple):
    """metrics: the ``evaluate_all`` summary; latency: the ``latency_summary``; records: one
    latency record per sector; samples: the dataset indices streamed."""

    metrics: Dict
    latency: Dict[str, float]
    records: List[Dict]
    samples: List[int]


def spread_samples(dataset, max_samples: Optional[int]) -> List[int]:
    """Dataset indices to stream: all of them, or ``max_samples`` taken in turn from every scene
    (each scene's earliest key frames first), in dataset order."""
    if max_samples is not None and max_samples < 1:
        raise ValueError(f'--max-samples must be >= 1, got {max_samples}')
    if max_samples is None or max_samples >= len(dataset):
        return list(range(len(dataset)))
    scenes: Dict[str, List[int]] = {}
    for i, sample in enumerate(dataset.samples):
        scenes.setdefault(sample['scene_name'], []).append(i)
    chosen = []
    for rank in itertools.count():
        for indices in scenes.values():
            if rank < len(indices):
                chosen.append(indices[rank])
                if len(chosen) == max_samples:
                    return sorted(chosen)


def stream_and_score(model: PolarStreamModel, nusc, dataset, indices: Sequence[int], out: str,
                     device: torch.device, on_item: Optional[ItemCallback] = None) -> StreamScores:
    """Streams ``dataset[i]`` for ``i`` in ``indices`` (n sectors and context of
    ``model.config``), writes the results folder ``out`` and scores exactly those key frames."""
    from polarstream.eval.evaluate import evaluate_all

    indices = list(indices)
    if not indices:
        raise ValueError('no sample to stream')
    runtime = StreamingRuntime(model, device)
    records = stream_samples(runtime, dataset, indices, out, on_item)
    latency = write_latency(out, records, device.type, model.config.num_sectors,
                            model.config.context)
    scored = nusc
    if len(indices) < len(dataset):
        scored = SampleSubsetView(nusc, sample_tokens(dataset, indices))
    return StreamScores(evaluate_all(scored, out, dataset.split), latency, records, indices)


def sample_tokens(dataset, indices: Sequence[int]) -> List[str]:
    return [dataset.samples[i]['sample_token'] for i in indices]
