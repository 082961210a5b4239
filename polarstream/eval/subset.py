"""Score some key frames of a split with the devkit's own evaluators.

The devkit evaluators score every key frame of a split: DetectionEval takes the split's samples
from ``nusc.sample``, LidarSegEval and the panoptic evaluator walk each scene's sample chain from
``first_sample_token`` over ``next`` and check ``nbr_samples``. :class:`SampleSubsetView` is a
read-only view of a loaded ``NuScenes`` in which those three see only the chosen key frames; every
other table and method (annotations and their prev / next chains, so ground-truth velocities are
unchanged) is the loaded database itself.
"""

import copy
from typing import Dict, Iterable, List


class SampleSubsetView:
    """``nusc`` restricted to the key frames ``sample_tokens`` (any subset of any scenes).

    ``sample`` lists only the chosen samples (in database order); ``get('scene', t)`` gives a copy
    whose ``first_sample_token``, ``last_sample_token`` and ``nbr_samples`` describe the chosen
    samples of that scene (``''`` / 0 when it has none) and ``get('sample', t)`` a copy whose
    ``prev`` / ``next`` link the chosen samples of its scene in time order.
    """

    def __init__(self, nusc, sample_tokens: Iterable[str]):
        chosen = list(dict.fromkeys(sample_tokens))
        known = {s['token'] for s in nusc.sample}
        unknown = [t for t in chosen if t not in known]
        if unknown:
            raise ValueError(f'{len(unknown)} sample tokens are not in the database, e.g. {unknown[0]}')
        if not chosen:
            raise ValueError('no sample chosen')
        self._nusc = nusc
        wanted = set(chosen)
        self.sample = [s for s in nusc.sample if s['token'] in wanted]
        self._scenes: Dict[str, Dict] = {}
        self._samples: Dict[str, Dict] = {}
        for scene in nusc.scene:
            kept = [t for t in _scene_chain(nusc, scene) if t in wanted]
            record = copy.copy(scene)
            record.update(first_sample_token=kept[0] if kept else '',
                          last_sample_token=kept[-1] if kept else '', nbr_samples=len(kept))
            self._scenes[scene['token']] = record
            for k, token in enumerate(kept):
                sample = copy.copy(nusc.get('sample', token))
                sample.update(prev=kept[k - 1] if k > 0 else '',
                              next=kept[k + 1] if k + 1 < len(kept) else '')
                self._samples[token] = sample

    def get(self, table_name: str, token: str) -> Dict:
        if table_name == 'scene' and token in self._scenes:
            return self._scenes[token]
        if table_name == 'sample' and token in self._samples:
            return self._samples[token]
        return self._nusc.get(table_name, token)

    def __getattr__(self, name: str):
        if name == '_nusc':  # not set yet (e.g. while copying): no recursion
            raise AttributeError(name)
        return getattr(self._nusc, name)


def _scene_chain(nusc, scene: Dict) -> List[str]:
    """Sample tokens of ``scene`` in time order."""
    tokens, token = [], scene['first_sample_token']
    while token:
        tokens.append(token)
        token = nusc.get('sample', token)['next']
    return tokens
