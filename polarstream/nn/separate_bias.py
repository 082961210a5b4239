"""A conv's bias added in the pass that applies its ReLU, or that converts its output, instead of
by the conv.

cuDNN's convs leave the bias to a separate add over the whole output (PyTorch adds it with
``add_``), so on a GPU the inference form runs such a conv without its bias and lets
``ops.fill_context_halo_(..., relu_input=y, relu_bias=bias)`` write ``relu(y + bias)`` where the
ReLU's output goes, and :func:`conv_output` add it in the pass that writes a head's map in its
output dtype and order: the same rounding, one pass over the output less. On a CPU the conv adds
its bias itself, with other rounding, so the convs keep it there.
"""

from typing import Optional, Union

import torch
import torch.nn.functional as F
from torch import nn

from polarstream import ops

Conv = Union[nn.Conv2d, nn.ConvTranspose2d]


def bias_in_relu_pass(x: torch.Tensor, choice: Optional[bool]) -> bool:
    """Whether a conv of ``x`` leaves its bias to the ReLU's pass: ``choice``, or when it is None
    on a GPU only."""
    return x.is_cuda if choice is None else choice


def conv_relu(conv: nn.Conv2d, x: torch.Tensor, separate: bool) -> torch.Tensor:
    """``relu(conv(x))``; with ``separate`` (and a bias) the conv runs without its bias and
    ``ops.fill_context_halo_`` with no halo writes ``relu(y + bias)`` in one pass (no add of its
    own)."""
    if not separate or conv.bias is None:
        return torch.relu_(conv(x))
    y = conv_without_bias(conv, x)
    return ops.fill_context_halo_(torch.empty_like(y), None, None, 0, 0, relu_input=y,
                                  relu_bias=conv.bias)


def conv_output(conv: nn.Conv2d, x: torch.Tensor, dtype: torch.dtype,
                separate: bool) -> torch.Tensor:
    """``conv(x).to(dtype, memory_format=torch.contiguous_format)``; with ``separate`` (and a
    bias) the conv runs without its bias and one pass adds it, in the conv's dtype as the conv's
    own add does, while it writes the contiguous ``dtype`` output."""
    if not separate or conv.bias is None:
        return conv(x).to(dtype, memory_format=torch.contiguous_format)
    y = conv_without_bias(conv, x)
    return torch.add(y, conv.bias.view(1, -1, 1, 1),
                     out=torch.empty(y.shape, dtype=dtype, device=y.device))


def conv_without_bias(conv: Conv, x: torch.Tensor) -> torch.Tensor:
    """``conv(x)`` without ``conv.bias`` (a plain or transposed 2-D conv with zero padding)."""
    if type(conv) is nn.ConvTranspose2d:
        return F.conv_transpose2d(x, conv.weight, None, conv.stride, conv.padding,
                                  conv.output_padding, conv.groups, conv.dilation)
    return F.conv2d(x, conv.weight, None, conv.stride, conv.padding, conv.dilation, conv.groups)
