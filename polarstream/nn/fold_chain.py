"""Folding a chain of layers (conv / linear, norm, activation) into its inference form.

Every batch norm that follows a conv or linear is folded into it (``nn.BatchNorm1d/2d`` with
:func:`~polarstream.nn.fold_batch_norm`, range-stratified ones with
:func:`~polarstream.nn.fold_into_conv`). Norms with per-sample statistics cannot be folded and
are kept (group norms as they are, instance norms as
:class:`~polarstream.nn.instance_norm.InferenceInstanceNorm2d`; a range-stratified group norm
fuses a ReLU that follows it). A ReLU after a layer runs in place. Any other module raises, so a network with parts
this file does not know is never half converted.
Range-stratified convs become :class:`~polarstream.nn.BandConv2d`, their
kernels stored as the grouped conv they run.
"""

import copy
from typing import Iterable, Set

import torch
from torch import nn

from polarstream.nn import (BandConv2d, RangeStratifiedBatchNorm2d, RangeStratifiedConv2d,
                            RangeStratifiedGroupNorm, fold_batch_norm, fold_into_conv)
from polarstream.nn.instance_norm import InferenceInstanceNorm2d

LAYERS = (nn.Linear, nn.Conv2d, nn.ConvTranspose2d, RangeStratifiedConv2d)
BATCH_NORMS = (nn.BatchNorm1d, nn.BatchNorm2d)
# Copied and run as they are: norms with per-sample statistics (nothing to fold) and tanh. An
# instance norm without running statistics becomes InferenceInstanceNorm2d (torch's batch norm
# for a batch of one; as a range-stratified group norm of one stratum it had kept the
# channels_last layout, but that statistics pass took 51-56 us a sector on an H200, more than the
# kernels it replaced; benchmarks/RESULTS.md).
KEPT = (nn.InstanceNorm2d, nn.GroupNorm, nn.Tanh)


def fold_chain(modules: Iterable[nn.Module], where: str) -> nn.Sequential:
    """The inference form of ``modules`` run one after the other, as a new ``nn.Sequential``.

    ``where`` names the chain in error messages. The modules are not modified.
    """
    chain, out = list(modules), []
    i = 0
    while i < len(chain):
        module = chain[i]
        following = chain[i + 1] if i + 1 < len(chain) else None
        kind = type(module)
        if kind in LAYERS and type(following) in BATCH_NORMS:
            out.append(fold_batch_norm(module, following))
            i += 2
        elif kind in LAYERS and type(following) is RangeStratifiedBatchNorm2d:
            folded = fold_into_conv(module, following)
            out += list(folded) if isinstance(folded, nn.Sequential) else [folded]
            i += 2
        elif kind is RangeStratifiedGroupNorm:
            relu = type(following) is nn.ReLU
            out.append(with_relu(module, relu))
            i += 2 if relu else 1
        elif kind is nn.InstanceNorm2d and not module.track_running_stats:
            out.append(InferenceInstanceNorm2d(module))
            i += 1
        elif kind in LAYERS or kind in KEPT:
            out.append(copy.deepcopy(module))
            i += 1
        elif kind is nn.ReLU:
            out.append(nn.ReLU())
            i += 1
        elif kind in BATCH_NORMS or kind is RangeStratifiedBatchNorm2d:
            raise ValueError(f"{where}: {kind.__name__} at position {i} does not follow a conv "
                             "or linear layer, so it cannot be folded")
        else:
            raise TypeError(f"{where}: unsupported module {kind.__name__} at position {i}; the "
                            "inference form knows convs, linears, batch / range-stratified / "
                            "instance / group norms, ReLU and tanh")
    return nn.Sequential(*_relu_in_place([_inference_layer(m) for m in out]))


def _inference_layer(module: nn.Module) -> nn.Module:
    """A range-stratified conv as its :class:`BandConv2d`; any other module as it is."""
    return BandConv2d(module) if type(module) is RangeStratifiedConv2d else module


def with_relu(norm: RangeStratifiedGroupNorm, relu: bool) -> RangeStratifiedGroupNorm:
    """A copy of ``norm`` that also applies the ReLU following it when ``relu`` (fused)."""
    fused = copy.deepcopy(norm)
    fused.relu = norm.relu or relu
    return fused


def _relu_in_place(modules):
    """ReLUs after a layer that returns a new tensor overwrite it instead of allocating."""
    return [nn.ReLU(inplace=True) if type(m) is nn.ReLU and i > 0 else m
            for i, m in enumerate(modules)]


def parameter_dtype(module: nn.Module) -> torch.dtype:
    """The dtype of ``module``'s first parameter (all of an inference form's share it)."""
    return next(module.parameters()).dtype


def require_children(module: nn.Module, expected: Set[str], where: str) -> None:
    """Raises unless ``module``'s direct submodules are exactly ``expected``."""
    names = {name for name, _ in module.named_children()}
    if names != set(expected):
        unknown, missing = sorted(names - set(expected)), sorted(set(expected) - names)
        raise TypeError(f"{where} ({type(module).__name__}) has submodules the inference form "
                        f"does not know: unknown {unknown}, missing {missing}")


def require_type(module: nn.Module, kind: type, where: str) -> None:
    """Raises unless ``module`` is exactly a ``kind`` (a subclass may compute something else)."""
    if type(module) is not kind:
        raise TypeError(f"{where} must be {kind.__name__} for the inference form, got "
                        f"{type(module).__name__}")
