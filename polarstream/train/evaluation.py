"""Evaluation during training: stream a split through the runtime and score it with the devkit."""
import os
from typing import Dict, Optional

import torch
from torch.utils.data import DataLoader

from polarstream.data.dataset import LidarKeyframeDataset
from polarstream.eval.detection_results import lidar_detections_to_results, write_detection_results
from polarstream.eval.evaluate import DETECTION_RESULTS_NAME, evaluate_all
from polarstream.eval.segmentation_results import write_lidarseg, write_panoptic
from polarstream.models import PolarStreamModel
from polarstream.streaming.cli import stream_cloud
from polarstream.streaming.runtime import StreamingRuntime


def headline_metrics(summary: Dict) -> Dict[str, float]:
    """mAP, NDS, mIoU and PQ of an ``evaluate_all`` summary."""
    return {'mAP': summary['detection']['mAP'], 'NDS': summary['detection']['NDS'],
            'mIoU': summary['lidarseg']['mIoU'], 'PQ': summary['panoptic']['PQ']}


def _only_item(items):
    """Collate of a batch of one: the dataset item itself, arrays untouched."""
    return items[0]


class SplitEvaluator:
    """Holds the devkit tables and the split's dataset; ``evaluate(model, out_dir)`` streams every
    key frame (after its previous sweep when ``with_previous``: bidirectional context, STROBE),
    writes the results folder and returns the devkit summary (detection, lidarseg, panoptic).
    ``workers`` processes load the clouds ahead of the streaming."""

    def __init__(self, dataroot: str, version: str, split: str, nsweeps: int,
                 with_previous: bool, cache_dir: Optional[str] = None, workers: int = 0):
        from nuscenes import NuScenes
        self.split = split
        self.workers = workers
        self.nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
        self.dataset = LidarKeyframeDataset(dataroot, version, split, nsweeps=nsweeps,
                                            with_previous=with_previous,
                                            cache_dir=cache_dir, nusc=self.nusc)
        if len(self.dataset) == 0:
            raise ValueError(f'evaluation split {split!r} has no samples')

    @torch.no_grad()
    def evaluate(self, model: PolarStreamModel, out_dir: str, device: torch.device) -> Dict:
        """Scores a copy of ``model`` (in eval mode; the training model is left untouched)."""
        copy = PolarStreamModel(model.config).to(device)
        copy.load_state_dict(model.state_dict())
        runtime = StreamingRuntime(copy, device)
        with_previous = model.config.uses_previous_sweep
        os.makedirs(out_dir, exist_ok=True)
        detections = {}
        for item in DataLoader(self.dataset, batch_size=1, num_workers=self.workers,
                               collate_fn=_only_item):
            pose, token = item['global_from_lidar'], item['sample_token']
            runtime.reset()
            if with_previous and 'prev_points' in item:
                previous = item['prev_points']
                stream_cloud(runtime, previous, len(previous), pose @ item['prev_to_current'])
            sweep = stream_cloud(runtime, item['points'], item['num_keyframe_points'], pose)
            found = sweep.detections
            detections[token] = lidar_detections_to_results(
                token, pose, found.boxes.double().numpy(), found.velocities.double().numpy(),
                found.labels.numpy(), found.scores.double().numpy())
            write_lidarseg(out_dir, self.split, item['lidar_token'], sweep.labels.numpy())
            write_panoptic(out_dir, self.split, item['lidar_token'], sweep.panoptic.numpy())
        write_detection_results(os.path.join(out_dir, DETECTION_RESULTS_NAME), detections,
                                [s['sample_token'] for s in self.dataset.samples])
        return evaluate_all(self.nusc, out_dir, self.split)
