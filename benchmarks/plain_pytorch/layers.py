"""Plain functional versions of the model's layers, reading the weights of its modules (eval)."""

import torch
import torch.nn.functional as F
from torch import nn

from polarstream.nn import RangeStratifiedBatchNorm2d, RangeStratifiedConv2d


def batch_norm(x: torch.Tensor, norm: nn.Module) -> torch.Tensor:
    """``norm`` (BatchNorm1d / 2d) in eval mode: running statistics."""
    return F.batch_norm(x, norm.running_mean, norm.running_var, norm.weight, norm.bias, False,
                        0.0, norm.eps)


def conv(x: torch.Tensor, module: nn.Conv2d) -> torch.Tensor:
    """``module``'s convolution with its own stride and padding."""
    return F.conv2d(x, module.weight, module.bias, module.stride, module.padding)


def stratified_conv(x: torch.Tensor, module: RangeStratifiedConv2d) -> torch.Tensor:
    """Range-stratified conv as a loop over the S bands of ``x [B, C, H, W]`` along W: band s
    convolves its columns plus ``k // 2`` halo columns of the zero-padded map with kernel s."""
    halo = module.kernel_size // 2
    band = x.shape[3] // module.num_strata
    padded = F.pad(x, (halo, halo, halo, halo))
    outputs = []
    for s in range(module.num_strata):
        window = padded[:, :, :, s * band:(s + 1) * band + 2 * halo]
        bias = None if module.bias is None else module.bias[s]
        outputs.append(F.conv2d(window, module.weight[s], bias))
    return torch.cat(outputs, 3)


def stratified_norm(x: torch.Tensor, module: nn.Module) -> torch.Tensor:
    """Range-stratified norm as a loop over the bands of ``x [B, C, H, W]``: ``F.batch_norm``
    with the band's running statistics, or ``F.group_norm`` per band; ReLU when the module
    fuses one."""
    band = x.shape[3] // module.num_strata
    outputs = []
    for s in range(module.num_strata):
        part = x[:, :, :, s * band:(s + 1) * band]
        weight = None if module.weight is None else module.weight[s]
        bias = None if module.bias is None else module.bias[s]
        if isinstance(module, RangeStratifiedBatchNorm2d):
            part = F.batch_norm(part, module.running_mean[s], module.running_var[s], weight, bias,
                                False, 0.0, module.eps)
        else:
            part = F.group_norm(part, module.num_groups, weight, bias, module.eps)
        outputs.append(part)
    y = torch.cat(outputs, 3)
    return torch.relu(y) if module.relu else y
