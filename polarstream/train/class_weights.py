"""Class weights of the segmentation cross entropy from the training split's label counts."""
import numpy as np
import torch

from polarstream.eval.segmentation_results import NUM_CHALLENGE_CLASSES


def segmentation_label_counts(dataset) -> np.ndarray:
    """Points per challenge class 1..16 (``[16]`` int64) over the key frames of a
    ``LidarKeyframeDataset`` (0 = ignore is not counted); zeros when it has no lidarseg labels."""
    counts = np.zeros(NUM_CHALLENGE_CLASSES + 1, np.int64)
    for i in range(len(dataset)):
        labels = dataset.keyframe_labels(i).get('seg_labels')
        if labels is not None:
            counts += np.bincount(labels, minlength=NUM_CHALLENGE_CLASSES + 1)[:NUM_CHALLENGE_CLASSES + 1]
    return counts[1:]


def inverse_sqrt_frequency_weights(counts: np.ndarray) -> torch.Tensor:
    """``[16]`` float32 weights proportional to 1 / sqrt(class frequency), mean 1 over the present
    classes; absent classes get the largest present weight. All ones when nothing is counted."""
    counts = np.asarray(counts, np.float64)
    if counts.shape != (NUM_CHALLENGE_CLASSES,) or np.any(counts < 0):
        raise ValueError(f'counts must be {NUM_CHALLENGE_CLASSES} non-negative numbers')
    present = counts > 0
    if not present.any():
        return torch.ones(NUM_CHALLENGE_CLASSES)
    weights = np.zeros_like(counts)
    weights[present] = 1.0 / np.sqrt(counts[present] / counts.sum())
    weights[present] /= weights[present].mean()
    weights[~present] = weights[present].max()
    return torch.from_numpy(weights).float()
