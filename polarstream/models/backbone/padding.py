"""How the backbone pads the azimuth edges of each 3x3 conv input (DESIGN.md §3).

The backbone calls ``padding(layer, x)`` before its 3x3 conv number ``layer`` with the conv's
input ``x [B, C, H, W]`` and uses the result ``[B, C, H + 2, W + 2]`` with no further padding.
Range edges are always zero. :class:`ZeroPadding` and :class:`CircularPadding` serve a full sweep
(or an isolated sector); the streaming runtime has its own padding that reads and writes its state.
"""

from typing import List, Optional, Protocol

import torch

from polarstream import ops


class Padding(Protocol):
    def __call__(self, layer: int, x: torch.Tensor) -> torch.Tensor:
        """Padded input ``[B, C, H + 2, W + 2]`` of 3x3 conv ``layer`` for its input ``x``."""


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
