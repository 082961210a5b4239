"""Training batches: epoch-seeded augmented sectors, and a collate function that also builds the
detection targets (in the DataLoader workers, so the training step never loops over objects)."""
from typing import Dict, List, Optional, Tuple, Union

import numpy as np
import torch
from torch.utils.data import Dataset

from polarstream.data.augment import GlobalAugmentation
from polarstream.data.collate import collate_sectors, slice_item
from polarstream.models.config import ModelConfig
from polarstream.models.geometry import grid_at_stride
from polarstream.models.heads.targets import DetectionTargets, detection_targets
from polarstream.streaming.runtime import ego_motion

# Columns of the sector features (r, theta, z, x, y, intensity, time_lag) the model reads:
# x, y, z, intensity, time_lag.
MODEL_POINT_COLUMNS = (3, 4, 2, 5, 6)


def model_points(features: torch.Tensor) -> torch.Tensor:
    """Canonical-frame sector features ``[N, 7]`` -> model input points ``[N, 5]``."""
    return features[:, MODEL_POINT_COLUMNS]


class EpochAugmentedSectors(Dataset):
    """A key-frame dataset augmented (optionally) and sliced into ``num_sectors`` sectors.

    The augmentation of item i in epoch e is drawn from ``default_rng([seed, e, i])``, so every
    epoch sees new augmentations and a resumed run sees exactly the ones it would have seen.
    Index it with ``(e, i)`` (the keys of :class:`~polarstream.train.sampler.RunBatches`, so
    that loader workers serving several epochs augment for the right one) or with ``i``, which
    takes the epoch from the ``epoch`` attribute.
    """

    def __init__(self, base: Dataset, num_sectors: int,
                 augmentation: Optional[GlobalAugmentation], seed: int):
        self.base = base
        self.num_sectors = num_sectors
        self.augmentation = augmentation
        self.seed = seed
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, key: Union[int, Tuple[int, int]]) -> Dict:
        epoch, i = key if isinstance(key, tuple) else (self.epoch, key)
        item = self.base[i]
        if self.augmentation is not None:
            item = self.augmentation(item, np.random.default_rng([self.seed, epoch, i]))
        return slice_item(item, self.num_sectors)


def stack_sector_targets(targets: List[DetectionTargets]) -> DetectionTargets:
    """Per-sector targets (each with B samples) -> one set with ``S * B`` rows, sector-major;
    the box dimension is padded to the largest K (padding is masked out)."""
    k = max(t.mask.shape[1] for t in targets)

    def pad(tensor: torch.Tensor) -> torch.Tensor:
        extra = k - tensor.shape[1]
        if extra == 0:
            return tensor
        return torch.cat((tensor, tensor.new_zeros((tensor.shape[0], extra) + tensor.shape[2:])), 1)

    return DetectionTargets(torch.cat([t.heatmap for t in targets]),
                            torch.cat([pad(t.regression) for t in targets]),
                            torch.cat([pad(t.cells) for t in targets]),
                            torch.cat([pad(t.mask) for t in targets]))


def ego_from_prev_to_current(prev_to_current: torch.Tensor) -> torch.Tensor:
    """``[B, 3]`` float64 (dx, dy, dyaw) current -> previous frame from ``[B, 4, 4]``
    current_from_prev (on the host)."""
    eye = np.eye(4)
    return torch.cat([ego_motion(m, eye) for m in prev_to_current.double().numpy()])


class TrainingCollate:
    """``collate_sectors`` plus ``targets``: the detection targets of every sector, stacked
    sector-major (row ``s * B + b`` is sample b of sector s); per sector ``seg_rows`` int64,
    the rows of the points with a segmentation label (the key frame's labelled points, those the
    loss scores: the others need no logits); and with a previous sweep
    ``prev_ego`` ``[B, 3]`` (:func:`ego_from_prev_to_current`), computed here on the host so that
    the training step never reads a pose back from the device."""

    def __init__(self, config: ModelConfig):
        self.head_grid = grid_at_stride(config.sector_grid, config.head_stride)
        self.num_classes = config.detection.num_classes
        self.rotation_invariant = config.detection.rotation_invariant
        self.loss = config.loss

    def __call__(self, items: List[Dict]) -> Dict:
        batch = collate_sectors(items)
        batch['targets'] = stack_sector_targets([
            detection_targets(s['boxes'], s['velocities'], s['labels'], s['mask'], self.head_grid,
                              self.num_classes, self.rotation_invariant, self.loss)
            for s in batch['sectors']])
        for sector in batch['sectors']:
            sector['seg_rows'] = torch.from_numpy(np.flatnonzero(sector['seg_labels'].numpy() > 0))
        if 'prev_to_current' in batch:
            batch['prev_ego'] = ego_from_prev_to_current(batch['prev_to_current'])
        return batch


def batch_to_device(batch: Dict, device: torch.device) -> Dict:
    """The tensors of a training batch moved to ``device`` (``meta`` stays on the host)."""
    def move(value):
        if isinstance(value, torch.Tensor):
            return value.to(device, non_blocking=True)
        if isinstance(value, DetectionTargets):
            return DetectionTargets(*(move(v) for v in value))
        if isinstance(value, list):
            return [move(v) for v in value]
        if isinstance(value, dict):
            return {key: move(v) for key, v in value.items()}
        return value

    return {key: value if key == 'meta' else move(value) for key, value in batch.items()}
