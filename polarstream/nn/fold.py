"""Folding a range-stratified batch norm into the conv before it, for inference."""

from typing import Union

import torch
from torch import nn

from polarstream.nn.range_stratified_conv import RangeStratifiedConv2d
from polarstream.nn.range_stratified_norm import RangeStratifiedBatchNorm2d


@torch.no_grad()
def fold_into_conv(conv: Union[nn.Conv2d, RangeStratifiedConv2d],
                   norm: RangeStratifiedBatchNorm2d) -> nn.Module:
    """Returns a :class:`RangeStratifiedConv2d` equal to ``norm(conv(x))`` with ``norm`` in eval.

    The norm's per-(stratum, channel) scale ``weight / sqrt(running_var + eps)`` multiplies band
    s's kernel and its shift enters band s's bias, so the result costs one stratified conv. A plain
    ``nn.Conv2d`` must have an odd square kernel, stride 1, padding ``k // 2``, dilation 1, one
    group and zero padding; its kernel is copied into every band. With ``norm.relu`` the result is
    followed by a ReLU. The inputs are not modified.
    """
    if not isinstance(norm, RangeStratifiedBatchNorm2d) or norm.running_mean is None:
        raise ValueError("norm must be a RangeStratifiedBatchNorm2d with running statistics")
    s = norm.num_strata
    if isinstance(conv, RangeStratifiedConv2d):
        if conv.num_strata != s:
            raise ValueError(f"conv has {conv.num_strata} strata, norm has {s}")
        weight, bias, k = conv.weight, conv.bias, conv.kernel_size
    elif isinstance(conv, nn.Conv2d):
        k = conv.kernel_size[0]
        plain = (conv.kernel_size == (k, k) and k % 2 == 1 and conv.stride == (1, 1)
                 and conv.padding == (k // 2, k // 2) and conv.dilation == (1, 1)
                 and conv.groups == 1 and conv.padding_mode == "zeros")
        if not plain:
            raise ValueError("conv must have an odd square kernel, stride 1, padding k // 2, "
                             f"dilation 1, one group and zero padding, got {conv}")
        weight = conv.weight.unsqueeze(0).expand(s, -1, -1, -1, -1)
        bias = None if conv.bias is None else conv.bias.unsqueeze(0).expand(s, -1)
    else:
        raise TypeError(f"conv must be nn.Conv2d or RangeStratifiedConv2d, got {type(conv).__name__}")
    if weight.shape[1] != norm.num_features:
        raise ValueError(f"conv has {weight.shape[1]} output channels, norm has {norm.num_features}")
    scale = torch.rsqrt(norm.running_var + norm.eps)
    if norm.weight is not None:
        scale = scale * norm.weight
    shift = -norm.running_mean * scale
    if norm.bias is not None:
        shift = shift + norm.bias
    if bias is not None:
        shift = shift + bias * scale
    folded = RangeStratifiedConv2d(weight.shape[2], weight.shape[1], k, s, bias=True)
    folded = folded.to(device=weight.device, dtype=weight.dtype)
    folded.weight.copy_(weight * scale.to(weight.dtype)[:, :, None, None, None])
    folded.bias.copy_(shift.to(weight.dtype))
    return nn.Sequential(folded, nn.ReLU()) if norm.relu else folded
