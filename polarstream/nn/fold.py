"""Folding batch norms (range-stratified or plain) into the conv or linear before them, for
inference."""

import copy
from typing import Optional, Tuple, Union

import torch
from torch import nn

from polarstream.nn.band_affine_conv import BandAffineConv2d
from polarstream.nn.range_stratified_conv import RangeStratifiedConv2d
from polarstream.nn.range_stratified_norm import RangeStratifiedBatchNorm2d


def _scale_and_shift(norm: nn.Module,
                     layer_bias: Optional[torch.Tensor]) -> Tuple[torch.Tensor, torch.Tensor]:
    """``(scale, shift)`` of an eval-mode norm with running statistics (shape ``[C]``, or
    ``[S, C]`` for a range-stratified norm), folding the bias of the layer before it.

    ``scale = weight / sqrt(running_var + eps)`` and ``shift = bias - running_mean * scale +
    layer_bias * scale``; a missing weight counts as 1, a missing bias as 0. ``layer_bias``
    (``[C]`` or ``[S, C]``) broadcasts over the strata.
    """
    scale = torch.rsqrt(norm.running_var + norm.eps)
    if norm.weight is not None:
        scale = scale * norm.weight
    shift = -norm.running_mean * scale
    if norm.bias is not None:
        shift = shift + norm.bias
    if layer_bias is not None:
        shift = shift + layer_bias * scale
    return scale, shift


@torch.no_grad()
def fold_into_conv(conv: Union[nn.Conv2d, RangeStratifiedConv2d],
                   norm: RangeStratifiedBatchNorm2d) -> nn.Module:
    """Returns a module equal to ``norm(conv(x))`` with ``norm`` in eval (and its ReLU, if any).

    The norm's per-(stratum, channel) scale is ``weight / sqrt(running_var + eps)`` and its shift
    ``bias - running_mean * scale`` (plus the conv's bias times the scale).

    - :class:`RangeStratifiedConv2d`: the scale multiplies band s's kernel and the shift becomes
      band s's bias; the result is one stratified conv (followed by ``nn.ReLU`` for ``norm.relu``).
    - ``nn.Conv2d`` (any stride, padding or groups; its output W must split into the norm's
      strata): the kernel stays shared and the result is a :class:`BandAffineConv2d`, the dense
      conv plus one fused per-band scale, shift and ReLU pass.

    The inputs are not modified.
    """
    if not isinstance(norm, RangeStratifiedBatchNorm2d) or norm.running_mean is None:
        raise ValueError("norm must be a RangeStratifiedBatchNorm2d with running statistics")
    if not isinstance(conv, (nn.Conv2d, RangeStratifiedConv2d)):
        raise TypeError(f"conv must be nn.Conv2d or RangeStratifiedConv2d, got {type(conv).__name__}")
    s = norm.num_strata
    if isinstance(conv, RangeStratifiedConv2d) and conv.num_strata != s:
        raise ValueError(f"conv has {conv.num_strata} strata, norm has {s}")
    out_channels = conv.weight.shape[1] if isinstance(conv, RangeStratifiedConv2d) else conv.out_channels
    if out_channels != norm.num_features:
        raise ValueError(f"conv has {out_channels} output channels, norm has {norm.num_features}")
    scale, shift = _scale_and_shift(norm, conv.bias)
    dtype = conv.weight.dtype
    if isinstance(conv, nn.Conv2d):
        shared = copy.deepcopy(conv)
        shared.bias = None
        return BandAffineConv2d(shared, scale.to(dtype), shift.to(dtype), norm.relu)
    folded = RangeStratifiedConv2d(conv.in_channels, out_channels, conv.kernel_size, s, bias=True)
    folded = folded.to(device=conv.weight.device, dtype=dtype)
    folded.weight.copy_(conv.weight * scale.to(dtype)[:, :, None, None, None])
    folded.bias.copy_(shift.to(dtype))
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
    scale, shift = _scale_and_shift(norm, layer.bias)
    shape = [1] * layer.weight.dim()
    shape[channel_dim] = out_channels
    folded = copy.deepcopy(layer)
    folded.weight.copy_(layer.weight * scale.to(layer.weight.dtype).view(shape))
    folded.bias = nn.Parameter(shift.to(layer.weight.dtype))
    return folded
