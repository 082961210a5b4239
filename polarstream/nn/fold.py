"""Folding batch norms (range-stratified or plain) into the conv or linear before them, for
inference."""

import copy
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


_NORM_OF_LAYER = {nn.Linear: nn.BatchNorm1d, nn.Conv2d: nn.BatchNorm2d,
                  nn.ConvTranspose2d: nn.BatchNorm2d}


@torch.no_grad()
def fold_batch_norm(layer: Union[nn.Linear, nn.Conv2d, nn.ConvTranspose2d],
                    norm: Union[nn.BatchNorm1d, nn.BatchNorm2d]) -> nn.Module:
    """Returns a copy of ``layer`` (with a bias) equal to ``norm(layer(x))`` with ``norm`` in eval.

    ``nn.Linear`` pairs with ``nn.BatchNorm1d``, ``nn.Conv2d`` and ``nn.ConvTranspose2d`` (one
    group) with ``nn.BatchNorm2d``; the norm needs running statistics. Output channel c's weights
    are scaled by ``weight[c] / sqrt(running_var[c] + eps)`` and the shift enters its bias. The
    inputs are not modified.
    """
    expected = _NORM_OF_LAYER.get(type(layer))
    if expected is None:
        raise TypeError("layer must be nn.Linear, nn.Conv2d or nn.ConvTranspose2d, got "
                        f"{type(layer).__name__}")
    if type(norm) is not expected:
        raise TypeError(f"{type(layer).__name__} folds with {expected.__name__}, got "
                        f"{type(norm).__name__}")
    if norm.running_mean is None or norm.running_var is None:
        raise ValueError("norm has no running statistics (track_running_stats=False uses batch "
                         "statistics in eval mode and cannot be folded)")
    transposed = type(layer) is nn.ConvTranspose2d
    if transposed and layer.groups != 1:
        raise ValueError(f"a grouped ConvTranspose2d cannot be folded, got {layer}")
    channel_dim = 1 if transposed else 0
    out_channels = layer.weight.shape[channel_dim]
    if out_channels != norm.num_features:
        raise ValueError(f"layer has {out_channels} output channels, norm has {norm.num_features}")
    scale = torch.rsqrt(norm.running_var + norm.eps)
    if norm.weight is not None:
        scale = scale * norm.weight
    shift = -norm.running_mean * scale
    if norm.bias is not None:
        shift = shift + norm.bias
    if layer.bias is not None:
        shift = shift + layer.bias * scale
    shape = [1] * layer.weight.dim()
    shape[channel_dim] = out_channels
    folded = copy.deepcopy(layer)
    folded.weight.copy_(layer.weight * scale.to(layer.weight.dtype).view(shape))
    folded.bias = nn.Parameter(shift.to(layer.weight.dtype))
    return folded
