"""Range-stratified normalization (DESIGN.md §4): batch or group norm per band of range columns.

``x [B, C, H, W]`` is cut along W (range) into ``num_strata`` equal bands. Affine parameters are
per (stratum, channel), ``[S, C]``. ``mode="batch"`` normalizes with statistics over (batch, H,
band) per (stratum, channel) and keeps running statistics like ``BatchNorm2d``; ``mode="group"``
normalizes each sample with statistics over (channel group, H, band). One native pass computes the
statistics ((count, mean, M2) accumulators merged per band, stable for large means), one pass
normalizes, applies the affine and an optional ReLU; the backward is one reduction pass
(``sum(dy)``, ``sum(dy * (x - mean))`` per (stratum, channel)) and one elementwise pass.
"""

from typing import Optional

import torch
from torch._prims_common import suggest_memory_format

from polarstream.ops._library import ops


def range_stratified_norm(x: torch.Tensor, weight: Optional[torch.Tensor],
                          bias: Optional[torch.Tensor], running_mean: Optional[torch.Tensor],
                          running_var: Optional[torch.Tensor], num_strata: int, training: bool,
                          momentum: float = 0.1, eps: float = 1e-5, mode: str = "batch",
                          num_groups: int = 1, relu: bool = False) -> torch.Tensor:
    """Normalizes ``x [B, C, H, W]`` per band of ``W / num_strata`` range columns.

    ``weight``, ``bias``: ``[S, C]`` or None (identity affine). ``running_mean``,
    ``running_var``: ``[S, C]`` or None, ``mode="batch"`` only.

    mode="batch": with ``training`` (or without running statistics) the statistics of the batch
    are used and, when running statistics are given in training, updated in place as
    ``running = (1 - momentum) * running + momentum * batch`` with the unbiased batch variance
    (``momentum`` is the factor; ``nn`` modules turn ``momentum=None`` into a cumulative average).
    Otherwise the running statistics are used. mode="group": per-sample statistics over
    ``num_groups`` channel groups, H and the band (no running statistics).

    ``relu=True`` fuses a ReLU after the affine. Returns x's shape, dtype and memory format;
    fp16/bf16 inputs use fp32 statistics. Differentiable with respect to x, weight and bias.
    """
    if mode not in ("batch", "group"):
        raise ValueError(f"mode must be 'batch' or 'group', got {mode!r}")
    if (running_mean is None) != (running_var is None):
        raise ValueError("running_mean and running_var must be given together")
    if x.dim() != 4:
        raise ValueError(f"x must be [B, C, H, W], got shape {tuple(x.shape)}")
    if mode == "group":
        if running_mean is not None:
            raise ValueError("running statistics are only used with mode='batch'")
        out, _, _, _ = ops.range_stratified_norm_train(x, weight, bias, num_strata, num_groups,
                                                       True, eps, relu)
        return out
    channels = x.shape[1]
    if running_mean is not None:
        for name, t in (("running_mean", running_mean), ("running_var", running_var)):
            if tuple(t.shape) != (num_strata, channels):
                raise ValueError(f"{name} must be [num_strata, C] = [{num_strata}, {channels}], "
                                 f"got {tuple(t.shape)}")
    if training or running_mean is None:
        out, mean, _, var = ops.range_stratified_norm_train(x, weight, bias, num_strata, channels,
                                                            False, eps, relu)
        if training and running_mean is not None:
            count = x.numel() // max(channels * num_strata, 1)
            if count == 1:
                raise ValueError("expected more than 1 value per (stratum, channel) when training, "
                                 f"got input of shape {tuple(x.shape)}")
            if count > 1:
                _update_running(running_mean, running_var, mean[0], var[0], count, momentum)
        return out
    stats = stats_dtype(x)
    mean = running_mean.detach().to(stats).unsqueeze(0)
    invstd = torch.rsqrt(running_var.detach().to(stats) + eps).unsqueeze(0)
    return ops.range_stratified_norm_apply(x, mean, invstd, weight, bias, num_strata, relu)


@torch.no_grad()
def _update_running(running_mean, running_var, mean, var, count, momentum):
    running_mean.lerp_(mean.to(running_mean.dtype), momentum)
    running_var.lerp_((var * (count / (count - 1))).to(running_var.dtype), momentum)


def _stats_shape(x, num_strata, num_groups, per_sample):
    return (x.shape[0] if per_sample else 1, num_strata, num_groups)


def stats_dtype(x: torch.Tensor) -> torch.dtype:
    """dtype of the statistics (and affine parameters) the kernels use for ``x``."""
    return torch.float64 if x.dtype == torch.float64 else torch.float32


@torch.library.register_fake("polarstream::range_stratified_norm_train")
def _(x, weight, bias, num_strata, num_groups, per_sample, eps, relu):
    stats = x.new_empty(_stats_shape(x, num_strata, num_groups, per_sample), dtype=stats_dtype(x))
    out = torch.empty_like(x, memory_format=suggest_memory_format(x))
    return out, stats, torch.empty_like(stats), torch.empty_like(stats)


@torch.library.register_fake("polarstream::range_stratified_norm_apply")
def _(x, mean, invstd, weight, bias, num_strata, relu):
    return torch.empty_like(x, memory_format=suggest_memory_format(x))


@torch.library.register_fake("polarstream::range_stratified_norm_backward_reduce")
def _(grad_out, x, mean, out, num_strata):
    sums = mean.new_empty((mean.shape[0], num_strata, x.shape[1]))
    return sums, torch.empty_like(sums)


@torch.library.register_fake("polarstream::range_stratified_norm_backward_apply")
def _(grad_out, x, mean, out, k_dy, k_x, k_c, num_strata):
    return torch.empty_like(x, memory_format=suggest_memory_format(x))


def _per_channel(stats, channels):
    """[Nb, S, G] -> [Nb, S, C] (each group's value repeated over its channels)."""
    return stats.repeat_interleave(channels // stats.shape[2], dim=2)


def _group_sum(t, groups):
    """[Nb, S, C] -> [Nb, S, G]: sum over the channels of each group."""
    return t.reshape(t.shape[0], t.shape[1], groups, -1).sum(-1)


def _affine_weight(weight, like):
    return like.new_ones(like.shape[1:]) if weight is None else weight.to(like.dtype)


def _grad_affine(needs_w, needs_b, weight, bias, inv_c, sum_dy, sum_dy_xmu):
    grad_w = (inv_c * sum_dy_xmu).sum(0).to(weight.dtype) if needs_w and weight is not None else None
    grad_b = sum_dy.sum(0).to(bias.dtype) if needs_b and bias is not None else None
    return grad_w, grad_b


def _train_setup(ctx, inputs, output):
    x, weight, bias, num_strata, num_groups, per_sample, eps, relu = inputs
    out, mean, invstd, var = output
    ctx.mark_non_differentiable(mean, invstd, var)
    ctx.num_strata = num_strata
    ctx.save_for_backward(x, weight, bias, mean, invstd, out if relu else None)


def _train_backward(ctx, grad_out, _mean, _invstd, _var):
    x, weight, bias, mean, invstd, out = ctx.saved_tensors
    s = ctx.num_strata
    sum_dy, sum_dy_xmu = ops.range_stratified_norm_backward_reduce(grad_out, x, mean, out, s)
    channels, groups = x.shape[1], mean.shape[2]
    w = _affine_weight(weight, sum_dy)
    inv_c = _per_channel(invstd, channels)
    grad_x = None
    if ctx.needs_input_grad[0]:
        count = max(x.numel() // max(mean.numel(), 1), 1)
        mean_dxhat = _group_sum(w * sum_dy, groups) / count
        mean_dxhat_xhat = _group_sum(w * sum_dy_xmu, groups) * invstd / count
        grad_x = ops.range_stratified_norm_backward_apply(
            grad_out, x, mean, out, inv_c * w, -invstd * invstd * mean_dxhat_xhat,
            -invstd * mean_dxhat, s)
    grad_w, grad_b = _grad_affine(ctx.needs_input_grad[1], ctx.needs_input_grad[2], weight, bias,
                                  inv_c, sum_dy, sum_dy_xmu)
    return grad_x, grad_w, grad_b, None, None, None, None, None


def _apply_setup(ctx, inputs, output):
    x, mean, invstd, weight, bias, num_strata, relu = inputs
    ctx.num_strata = num_strata
    ctx.save_for_backward(x, mean, invstd, weight, bias, output if relu else None)


def _apply_backward(ctx, grad_out):
    x, mean, invstd, weight, bias, out = ctx.saved_tensors
    s = ctx.num_strata
    sum_dy, sum_dy_xmu = ops.range_stratified_norm_backward_reduce(grad_out, x, mean, out, s)
    channels, groups = x.shape[1], mean.shape[2]
    w = _affine_weight(weight, sum_dy)
    inv_c = _per_channel(invstd, channels)
    grad_x = grad_mean = grad_invstd = None
    if ctx.needs_input_grad[0]:
        zeros = torch.zeros_like(mean)
        grad_x = ops.range_stratified_norm_backward_apply(grad_out, x, mean, out, inv_c * w,
                                                          zeros, zeros, s)
    if ctx.needs_input_grad[1]:
        grad_mean = -_group_sum(inv_c * w * sum_dy, groups)
    if ctx.needs_input_grad[2]:
        grad_invstd = _group_sum(w * sum_dy_xmu, groups)
    grad_w, grad_b = _grad_affine(ctx.needs_input_grad[3], ctx.needs_input_grad[4], weight, bias,
                                  inv_c, sum_dy, sum_dy_xmu)
    return grad_x, grad_mean, grad_invstd, grad_w, grad_b, None, None


torch.library.register_autograd("polarstream::range_stratified_norm_train", _train_backward,
                                setup_context=_train_setup)
torch.library.register_autograd("polarstream::range_stratified_norm_apply", _apply_backward,
                                setup_context=_apply_setup)
