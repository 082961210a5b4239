"""How the backbone pads the azimuth edges of each 3x3 conv input (DESIGN.md §3).

The backbone calls ``padding(layer, x)`` before its 3x3 conv number ``layer`` with the conv's
input ``x [B, C, H, W]`` and uses the result ``[B, C, H + 2, W + 2]`` with no further padding.
Range edges are always zero. :class:`ZeroPadding` and :class:`CircularPadding` serve a full sweep
(or an isolated sector); the streaming runtime has its own padding that reads and writes its state.

A padding may also offer ``halo(layer, padded, relu_input=None, relu_bias=None)``: the same for
the input ``relu(relu_input + relu_bias)`` of a conv (``relu_bias [C]`` or none), written into the
interior of ``padded`` (``ops.padded_buffer``) together with the edges, or, without
``relu_input``, for an input its producer already wrote there (only the edges are filled). The
inference backbone then writes each conv's ReLU straight into the next conv's padded input
(:func:`padded_relu`): one pass instead of a ReLU and ``context_pad``'s copy of the whole input
(and on a GPU instead of the conv's separate bias add too).
"""

from typing import List, Optional, Protocol

import torch

from polarstream import ops


class Padding(Protocol):
    def __call__(self, layer: int, x: torch.Tensor) -> torch.Tensor:
        """Padded input ``[B, C, H + 2, W + 2]`` of 3x3 conv ``layer`` for its input ``x``."""


def padded_relu(padding: Padding, layer: int, y: torch.Tensor,
                bias: Optional[torch.Tensor] = None) -> torch.Tensor:
    """``padding(layer, relu(y + bias[:, None, None]))`` (no bias: ``relu(y)``): with a padding
    that offers ``halo``, the sum and the ReLU are written into the interior of the padded buffer
    with its edges (the same values, no copy)."""
    halo = getattr(padding, "halo", None)
    if halo is None:
        return padding(layer, torch.relu(y if bias is None else y + bias[:, None, None]))
    return halo(layer, ops.padded_buffer(y.shape, y), relu_input=y, relu_bias=bias)


class ConvInputs:
    """The input of every backbone 3x3 conv of one sweep, ``maps[layer]`` ``[B, C, H_l, W_l]``."""

    def __init__(self):
        self.maps: List[Optional[torch.Tensor]] = []

    def store(self, layer: int, x: torch.Tensor) -> None:
        while len(self.maps) <= layer:
            self.maps.append(None)
        self.maps[layer] = x.detach()


class ZeroPadding:
    """Zero padding on every side: a full sweep without wrap-around, or a sector alone."""

    def __call__(self, layer: int, x: torch.Tensor) -> torch.Tensor:
        return ops.context_pad(x, None, None)

    def halo(self, layer: int, padded: torch.Tensor, relu_input: Optional[torch.Tensor] = None,
             relu_bias: Optional[torch.Tensor] = None) -> torch.Tensor:
        return ops.fill_context_halo_(padded, relu_input=relu_input, relu_bias=relu_bias)


class CircularPadding:
    """A full sweep with circular padding along azimuth (the row above row 0 is row H-1).

    With ``record`` the conv inputs are kept, e.g. to serve as a stream's previous sweep.
    """

    def __init__(self, record: Optional[ConvInputs] = None):
        self.record = record

    def __call__(self, layer: int, x: torch.Tensor) -> torch.Tensor:
        if self.record is not None:
            self.record.store(layer, x)
        return ops.context_pad(x, x[:, :, -1:], x[:, :, :1])

    def halo(self, layer: int, padded: torch.Tensor, relu_input: Optional[torch.Tensor] = None,
             relu_bias: Optional[torch.Tensor] = None) -> torch.Tensor:
        if relu_input is not None:  # the edges come from the interior: it is written first
            ops.fill_context_halo_(padded, relu_input=relu_input, relu_bias=relu_bias)
        x = ops.padded_interior(padded)
        if self.record is not None:
            self.record.store(layer, x)
        return ops.fill_context_halo_(padded, x[:, :, -1:], x[:, :, :1])
