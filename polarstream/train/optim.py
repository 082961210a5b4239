"""AdamW with a one-cycle schedule (DESIGN.md §2.13) and gradient clipping."""
import torch
from torch import nn

from polarstream.train.options import OptimConfig


def build_optimizer(model: nn.Module, config: OptimConfig) -> torch.optim.AdamW:
    """AdamW over every parameter, beta1 starting at ``max_momentum``; on a GPU the fused
    implementation (a few kernels for all parameters, instead of several per parameter)."""
    parameters = list(model.parameters())
    fused = bool(parameters) and all(p.is_cuda for p in parameters)
    return torch.optim.AdamW(parameters, lr=config.lr / config.div_factor,
                             betas=(config.max_momentum, 0.99), weight_decay=config.weight_decay,
                             fused=fused or None)


def build_schedule(optimizer: torch.optim.Optimizer, config: OptimConfig,
                   total_steps: int) -> torch.optim.lr_scheduler.OneCycleLR:
    """One-cycle lr (cosine) and momentum over ``total_steps`` optimiser steps."""
    if total_steps < 2:
        raise ValueError(f'the one-cycle schedule needs at least 2 steps, got {total_steps}')
    return torch.optim.lr_scheduler.OneCycleLR(
        optimizer, max_lr=config.lr, total_steps=total_steps, pct_start=config.pct_start,
        div_factor=config.div_factor, base_momentum=config.base_momentum,
        max_momentum=config.max_momentum, cycle_momentum=True)


def clip_gradients(model: nn.Module, max_norm: float) -> torch.Tensor:
    """Clips the global gradient norm to ``max_norm``; returns the norm before clipping."""
    return torch.nn.utils.clip_grad_norm_(model.parameters(), max_norm)
