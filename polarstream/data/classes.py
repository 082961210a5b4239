"""Class vocabularies and the devkit mappings between them.

Three vocabularies meet here:

* the 32 official nuScenes categories with their official ``index`` (raw lidarseg labels);
* the 10 detection classes (devkit ``category_to_detection_name``), in the project's order;
* the 16 lidarseg challenge classes (devkit ``LidarsegClassMapper``), index 0 = ignore.

The official category indices are the order of the devkit's own category colour map, so no table
is copied here; the 32 -> 16 table always comes from ``LidarsegClassMapper``.
"""
from types import SimpleNamespace
from typing import Dict

import numpy as np
from nuscenes.eval.detection.constants import DETECTION_NAMES
from nuscenes.eval.lidarseg.utils import LidarsegClassMapper
from nuscenes.utils.color_map import get_colormap

# Project order of the 10 detection classes (model output channel c is DETECTION_CLASSES[c]).
DETECTION_CLASSES = ('car', 'truck', 'construction_vehicle', 'bus', 'trailer', 'barrier',
                     'motorcycle', 'bicycle', 'pedestrian', 'traffic_cone')
assert set(DETECTION_CLASSES) == set(DETECTION_NAMES), 'detection classes must match the devkit'

NUM_SEG_CLASSES = 17  # 16 challenge classes + ignore (0)


def official_category_indices() -> Dict[str, int]:
    """Official nuScenes category name -> raw lidarseg index (0..31), in the devkit's order."""
    return {name: index for index, name in enumerate(get_colormap())}


def category_mapper(nusc=None) -> LidarsegClassMapper:
    """The devkit's 32 -> 16 class mapper.

    :param nusc: a loaded ``NuScenes``; without one the mapper is built on the official indices.
    """
    if nusc is None:
        nusc = SimpleNamespace(lidarseg_name2idx_mapping=official_category_indices())
    return LidarsegClassMapper(nusc)


def raw_to_seg_lookup(mapper: LidarsegClassMapper) -> np.ndarray:
    """Lookup table (256,) int64: raw lidarseg index -> 16-class challenge index (0 = ignore)."""
    lookup = np.zeros(256, dtype=np.int64)
    for raw_index, seg_index in mapper.fine_idx_2_coarse_idx_mapping.items():
        lookup[raw_index] = seg_index
    return lookup


def seg_class_names(mapper: LidarsegClassMapper) -> Dict[int, str]:
    """16-class challenge index -> name (0 = 'ignore')."""
    return {index: name for name, index in mapper.coarse_name_2_coarse_idx_mapping.items()}


def seg_class_colors(mapper: LidarsegClassMapper) -> np.ndarray:
    """RGB colours (17, 3) uint8 of the challenge classes, from the devkit."""
    names = seg_class_names(mapper)
    return np.array([mapper.coarse_colormap[names[i]] for i in range(len(names))], dtype=np.uint8)
