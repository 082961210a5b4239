"""Class-balanced grouping and sampling (CBGS): samples holding rare classes are repeated so that
every detection class contributes about the same number of samples per epoch."""
from typing import List, Sequence

import numpy as np
from torch.utils.data import Sampler


def class_balanced_indices(sample_classes: Sequence[np.ndarray], num_classes: int,
                           rng: np.random.Generator) -> np.ndarray:
    """One epoch of CBGS sample indices.

    :param sample_classes: per sample, the class indices of its (visible) boxes.
    For each class c present in the data, draw len(S_c) * (1/C) / (len(S_c) / sum_c' len(S_c'))
    samples (with replacement) from S_c, the samples that hold c; C = number of present classes.
    """
    holders: List[List[int]] = [[] for _ in range(num_classes)]
    for i, classes in enumerate(sample_classes):
        for c in np.unique(np.asarray(classes, dtype=np.int64)):
            if not 0 <= c < num_classes:
                raise ValueError(f'sample {i}: class {c} outside 0..{num_classes - 1}')
            holders[c].append(i)
    present = [h for h in holders if h]
    if not present:
        raise ValueError('no sample holds any box: class-balanced sampling needs boxes')
    total = sum(len(h) for h in present)
    per_class = int(total / len(present))
    return np.concatenate([rng.choice(h, size=per_class, replace=True) for h in present]).astype(np.int64)


class ClassBalancedSampler(Sampler):
    """Sampler yielding a fresh shuffled CBGS epoch on each iteration (seeded by seed and epoch)."""

    def __init__(self, sample_classes: Sequence[np.ndarray], num_classes: int, seed: int = 0):
        self.sample_classes = [np.asarray(c) for c in sample_classes]
        self.num_classes = num_classes
        self.seed = seed
        self.epoch = 0
        self._length = len(class_balanced_indices(self.sample_classes, num_classes, np.random.default_rng(0)))

    def set_epoch(self, epoch: int):
        self.epoch = epoch

    def __len__(self):
        return self._length

    def __iter__(self):
        rng = np.random.default_rng([self.seed, self.epoch])
        indices = class_balanced_indices(self.sample_classes, self.num_classes, rng)
        return iter(rng.permutation(indices).tolist())


def visible_box_classes(dataset) -> List[np.ndarray]:
    """Per sample of a LidarKeyframeDataset, the classes of its boxes with at least one point (from the index)."""
    return [entry['labels'][entry['num_box_points'] > 0] for entry in dataset.samples]
