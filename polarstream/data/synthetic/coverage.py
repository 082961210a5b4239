"""Which classes a split actually contains: the evaluators need every class present."""
import os
from typing import Dict

import numpy as np
from nuscenes import NuScenes
from nuscenes.eval.detection.utils import category_to_detection_name
from nuscenes.utils.data_io import load_bin_file

from polarstream.data.classes import DETECTION_CLASSES, category_mapper, raw_to_seg_lookup, seg_class_names
from polarstream.data.index import split_sample_tokens


def split_coverage(nusc: NuScenes, split: str) -> Dict:
    """Missing classes of a split.

    :return: {'missing_detection': detection classes without any box holding a lidar point,
              'missing_seg': 16-class names without any labelled key-frame point}.
    """
    mapper = category_mapper(nusc)
    lookup = raw_to_seg_lookup(mapper)
    with_points, seg_present = set(), set()
    for token in split_sample_tokens(nusc, split):
        sample = nusc.get('sample', token)
        for ann_token in sample['anns']:
            ann = nusc.get('sample_annotation', ann_token)
            name = category_to_detection_name(ann['category_name'])
            if name and ann['num_lidar_pts'] > 0:
                with_points.add(name)
        labels = load_bin_file(os.path.join(nusc.dataroot, nusc.get('lidarseg', sample['data']['LIDAR_TOP'])['filename']))
        seg_present.update(np.unique(lookup[labels]).tolist())
    names = seg_class_names(mapper)
    return {'missing_detection': [c for c in DETECTION_CLASSES if c not in with_points],
            'missing_seg': [names[i] for i in range(1, len(names)) if i not in seg_present]}
