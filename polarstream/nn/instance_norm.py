"""The inference form of an instance norm: a batch of one normalised as a batch."""

import copy

import torch
import torch.nn.functional as F
from torch import nn


class InferenceInstanceNorm2d(nn.Module):
    """``nn.InstanceNorm2d`` ``norm`` (without running statistics) on ``[B, C, H, W]``.

    A batch of one (the streaming runtime's) is normalised with ``F.batch_norm``'s batch
    statistics, which over one sample are the instance statistics: one norm in the input's memory
    format, where torch's instance norm makes the input contiguous, repeats the affine parameters
    per sample and normalises a ``[1, B * C, H, W]`` view (on a GPU two copies and two repeats
    more). Other batches, and planes of a single value (which both refuse), run torch's instance
    norm.
    """

    def __init__(self, norm: nn.InstanceNorm2d):
        super().__init__()
        if type(norm) is not nn.InstanceNorm2d or norm.track_running_stats:
            raise TypeError("expected an nn.InstanceNorm2d without running statistics, got "
                            f"{norm}")
        self.eps = norm.eps
        self.weight = copy.deepcopy(norm.weight)
        self.bias = copy.deepcopy(norm.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 4 and x.shape[0] == 1 and x.shape[2] * x.shape[3] > 1:
            return F.batch_norm(x, None, None, self.weight, self.bias, True, 0.0, self.eps)
        return F.instance_norm(x, None, None, self.weight, self.bias, True, 0.0, self.eps)

    def extra_repr(self) -> str:
        return f"{self.weight.shape[0] if self.weight is not None else '?'}, eps={self.eps}"
