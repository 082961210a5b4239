"""Evaluation during training: stream a split through the runtime and score it with the devkit."""
from typing import Dict, Optional

import torch

from polarstream.data.dataset import LidarKeyframeDataset
from polarstream.eval.evaluate import check_split_scenes, evaluate_all
from polarstream.models import PolarStreamModel
from polarstream.streaming.dataset_stream import stream_samples
from polarstream.streaming.runtime import StreamingRuntime


class SplitEvaluator:
    """Holds the devkit tables and the split's dataset; ``evaluate(model, out_dir)`` streams every
    key frame (after its previous sweep when ``with_previous``: bidirectional context, STROBE),
    writes the results folder and returns the devkit summary (detection, lidarseg, panoptic).
    ``workers`` processes load the clouds ahead of the streaming; ``split_option`` names the
    option that chose ``split`` in the error of a split the devkit cannot score."""

    def __init__(self, dataroot: str, version: str, split: str, nsweeps: int,
                 with_previous: bool, cache_dir: Optional[str] = None, workers: int = 0,
                 split_option: str = 'split'):
        from nuscenes import NuScenes
        self.split = split
        self.workers = workers
        self.nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
        check_split_scenes(self.nusc, split, name=split_option)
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
        stream_samples(runtime, self.dataset, range(len(self.dataset)), out_dir,
                       workers=self.workers)
        return evaluate_all(self.nusc, out_dir, self.split)
