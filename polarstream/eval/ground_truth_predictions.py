"""Ground truth written as predictions through the normal loading and writing path.

Loading (devkit tables -> lidar frame) and writing (lidar frame -> devkit formats) are each other's
inverse, so the devkit must score these files 1.0 on every metric; any frame or format mistake in
the chain shows up as a lower score.
"""
import os

import numpy as np

from polarstream.data.dataset import LidarKeyframeDataset
from polarstream.eval.detection_results import lidar_detections_to_results, write_detection_results
from polarstream.eval.evaluate import DETECTION_RESULTS_NAME
from polarstream.eval.segmentation_results import write_lidarseg, write_panoptic


def write_ground_truth_predictions(dataset: LidarKeyframeDataset, results_dir: str) -> str:
    """Write the dataset's ground truth as detection, lidarseg and panoptic predictions of its split.

    Boxes without any lidar/radar point are left out (the devkit drops such ground truth, so a box
    there would be a false positive); points whose ground truth is 'ignore' are predicted as class 1
    (the evaluators skip them).
    """
    os.makedirs(results_dir, exist_ok=True)
    results = {}
    for entry in dataset.samples:
        visible = entry['num_box_points'] > 0
        results[entry['sample_token']] = lidar_detections_to_results(
            entry['sample_token'], entry['global_from_lidar'], entry['boxes'][visible],
            entry['velocities'][visible], entry['labels'][visible], np.ones(int(visible.sum())))
    write_detection_results(os.path.join(results_dir, DETECTION_RESULTS_NAME), results,
                            [e['sample_token'] for e in dataset.samples])
    for i, entry in enumerate(dataset.samples):
        labels = dataset.keyframe_labels(i)
        if 'seg_labels' in labels:
            seg = labels['seg_labels']
            write_lidarseg(results_dir, dataset.split, entry['lidar_token'], np.where(seg > 0, seg, 1))
        if 'panoptic_labels' in labels:
            panoptic = labels['panoptic_labels']
            write_panoptic(results_dir, dataset.split, entry['lidar_token'], np.where(panoptic >= 1000, panoptic, 1000))
    return results_dir
