"""The detection head's output contract: the maps every detection head returns, which the
losses and the decoding read."""

from typing import NamedTuple

import torch


class DetectionMaps(NamedTuple):
    """Head outputs for a ``[h, w]`` head grid (stride 4), all ``[B, ch, h, w]``.

    heatmap: class logits (num_classes); offset: (dx, dy) metres from the cell centre; height: z;
    size: (log w, log l, log h); rotation: (sin, cos) of the yaw; velocity: (vx, vy). With
    ``rotation_invariant`` the yaw and velocity are relative to the centre's azimuth.
    """

    heatmap: torch.Tensor
    offset: torch.Tensor
    height: torch.Tensor
    size: torch.Tensor
    rotation: torch.Tensor
    velocity: torch.Tensor

    def regression(self) -> torch.Tensor:
        """``[B, 10, h, w]``: (dx, dy, z, log w, log l, log h, vx, vy, sin, cos)."""
        return torch.cat((self.offset, self.height, self.size, self.velocity, self.rotation), 1)
