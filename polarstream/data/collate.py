"""Sector-sliced samples and their batching for a torch DataLoader."""
from typing import Dict, List, Optional

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from polarstream.data.augment import GlobalAugmentation
from polarstream.data.sectors import slice_boxes, slice_points


class SectorDataset(Dataset):
    """Wraps a LidarKeyframeDataset: optional augmentation (before slicing), then n sectors.

    Item = the base item plus ``sectors`` (list of n dicts: features (Ni, 7) float32, indices (Ni,),
    seg_labels (Ni,) int64 -- the key-frame label of each point, -1 for points of older sweeps --,
    boxes (Ki, 7), velocities (Ki, 2), labels (Ki,), box_indices (Ki,)), and ``prev_sectors``
    (features, indices) for the previous cloud when the base item has one.
    seed: None draws fresh augmentation randomness per call; an int makes item i reproducible.
    """

    def __init__(self, base: Dataset, num_sectors: int, augmentation: Optional[GlobalAugmentation] = None,
                 seed: Optional[int] = None):
        self.base = base
        self.num_sectors = num_sectors
        self.augmentation = augmentation
        self.seed = seed

    def __len__(self):
        return len(self.base)

    def __getitem__(self, i: int) -> Dict:
        item = self.base[i]
        if self.augmentation is not None:
            rng = np.random.default_rng(None if self.seed is None else [self.seed, i])
            item = self.augmentation(item, rng)
        return slice_item(item, self.num_sectors)


def slice_item(item: Dict, num_sectors: int) -> Dict:
    """Add the per-sector point and box sets to an item (see SectorDataset)."""
    out = dict(item)
    key_labels = item.get('seg_labels')
    sectors = []
    box_sectors = slice_boxes(item['boxes'], item['velocities'], num_sectors)
    for points, boxes in zip(slice_points(item['points'], num_sectors), box_sectors):
        seg = np.full(len(points.indices), -1, dtype=np.int64)
        if key_labels is not None:
            is_key = points.indices < item['num_keyframe_points']
            seg[is_key] = key_labels[points.indices[is_key]]
        sectors.append({'features': points.features, 'indices': points.indices, 'seg_labels': seg,
                        'boxes': boxes.boxes, 'velocities': boxes.velocities,
                        'labels': item['labels'][boxes.indices], 'box_indices': boxes.indices})
    out['sectors'] = sectors
    if 'prev_points' in item:
        out['prev_sectors'] = [{'features': s.features, 'indices': s.indices}
                               for s in slice_points(item['prev_points'], num_sectors)]
    return out


def _cat_points(samples: List[List[Dict]]) -> List[Dict]:
    """Per sector: features (sum Ni, 7), batch_index and point index (sum Ni,), (+ seg_labels)."""
    out = []
    for i in range(len(samples[0])):
        parts = [s[i] for s in samples]
        entry = {'features': torch.from_numpy(np.concatenate([p['features'] for p in parts])),
                 'batch_index': torch.cat([torch.full((len(p['indices']),), b, dtype=torch.int64)
                                           for b, p in enumerate(parts)]),
                 'indices': torch.from_numpy(np.concatenate([p['indices'] for p in parts]).astype(np.int64))}
        if 'seg_labels' in parts[0]:
            entry['seg_labels'] = torch.from_numpy(np.concatenate([p['seg_labels'] for p in parts]))
        out.append(entry)
    return out


def _pad_boxes(sector_boxes: List[Dict]) -> Dict:
    """Per-sample boxes of one sector padded to (B, Kmax, ...) with a validity mask (B, Kmax)."""
    kmax = max(1, max(len(s['boxes']) for s in sector_boxes))
    batch = len(sector_boxes)
    boxes, velocities = torch.zeros(batch, kmax, 7), torch.zeros(batch, kmax, 2)
    labels, mask = torch.full((batch, kmax), -1, dtype=torch.int64), torch.zeros(batch, kmax, dtype=torch.bool)
    for b, s in enumerate(sector_boxes):
        k = len(s['boxes'])
        boxes[b, :k] = torch.from_numpy(np.asarray(s['boxes'], np.float32))
        velocities[b, :k] = torch.from_numpy(np.asarray(s['velocities'], np.float32))
        labels[b, :k] = torch.from_numpy(np.asarray(s['labels'], np.int64))
        mask[b, :k] = True
    return {'boxes': boxes, 'velocities': velocities, 'labels': labels, 'mask': mask}


def collate_sectors(batch: List[Dict]) -> Dict:
    """Batch SectorDataset items.

    Returns ``sectors``: per sector a dict of features (P, 7), batch_index (P,), indices (P,)
    (row in its sample's ``points``), seg_labels (P,) and padded boxes/velocities/labels/mask;
    ``prev_sectors`` (features, batch_index, indices) and ``prev_to_current`` (B, 4, 4) when every
    item has a previous cloud; ``num_points`` and ``num_keyframe_points`` (B,); ``meta``: per sample
    sample_token, lidar_token, global_from_lidar (4, 4) and augmentation (4, 4) if any.
    """
    if not batch:
        raise ValueError('empty batch')
    num_sectors = len(batch[0]['sectors'])
    if any(len(item['sectors']) != num_sectors for item in batch):
        raise ValueError('all items of a batch need the same number of sectors')
    sectors = _cat_points([item['sectors'] for item in batch])
    for i, entry in enumerate(sectors):
        entry.update(_pad_boxes([item['sectors'][i] for item in batch]))
    out = {'sectors': sectors,
           'num_points': torch.tensor([len(item['points']) for item in batch]),
           'num_keyframe_points': torch.tensor([item['num_keyframe_points'] for item in batch]),
           'meta': [{key: item[key] for key in ('sample_token', 'lidar_token', 'global_from_lidar', 'augmentation')
                     if key in item} for item in batch]}
    if all('prev_sectors' in item for item in batch):
        out['prev_sectors'] = _cat_points([item['prev_sectors'] for item in batch])
        out['prev_to_current'] = torch.from_numpy(np.stack([item['prev_to_current'] for item in batch]))
    return out


def make_dataloader(dataset: Dataset, batch_size: int, shuffle: bool = False, num_workers: int = 0,
                    sampler=None, pin_memory: Optional[bool] = None, drop_last: bool = False) -> DataLoader:
    """DataLoader over a SectorDataset with ``collate_sectors``; pinned memory when CUDA is available."""
    if pin_memory is None:
        pin_memory = torch.cuda.is_available()
    return DataLoader(dataset, batch_size=batch_size, shuffle=shuffle and sampler is None, sampler=sampler,
                      num_workers=num_workers, collate_fn=collate_sectors, pin_memory=pin_memory,
                      drop_last=drop_last, persistent_workers=num_workers > 0)
