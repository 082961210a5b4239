"""Which key frames of a split the demo and the exporter stream and score (with
``polarstream.streaming.dataset_stream.stream_and_score``), and the demo's defaults."""

import itertools
from typing import Dict, List, Optional

# Key frames the demo streams by default on each device: about a minute of a 2-core CPU with
# the paper network (docs/demo.md); the exporter scores both sets for the demo to compare with.
DEMO_SAMPLES = {'cpu': 6, 'cuda': 24}
# Sectors of the untrained network of ``polarstream demo --random-init``.
RANDOM_INIT_SECTORS = 4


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
