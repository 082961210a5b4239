"""Context padding with plain ops: ``torch.cat`` + ``F.pad``, warped rows by bilinear indexing.

:class:`PlainStreamContext` keeps exactly the runtime's state (it is a
:class:`~polarstream.streaming.context.StreamContext`: trailing rows, this sweep's and the
previous sweep's conv inputs) and only replaces how the padded conv input is assembled.
"""

from typing import Optional

import torch
import torch.nn.functional as F

from polarstream.models.config import ContextMode
from polarstream.ops import PolarGrid
from polarstream.streaming.context import StreamContext


def plain_warped_row(prev_map: torch.Tensor, row: int, ego: torch.Tensor,
                     grid: PolarGrid) -> torch.Tensor:
    """Row ``row`` (modulo H) of the current frame sampled from ``prev_map [B, C, H, W]``.

    ``ego [B, 3]`` = (dx, dy, dyaw) with ``p_prev = R(dyaw) p_cur + (dx, dy)``. Each cell centre
    is moved into the previous frame, its azimuth change and new range give the fractional
    (row, col) in the previous map (cell-centre convention), and the four neighbours are blended;
    rows wrap with period H, columns outside ``[0, W)`` read zero. Returns ``[B, C, 1, W]``.
    """
    b, c, h, w = prev_map.shape
    row = row % h
    dr, dtheta = grid.cell_size
    dtype, device = prev_map.dtype, prev_map.device
    theta = torch.tensor(grid.azimuth_bounds[0] + grid.azimuth_offset, dtype=dtype, device=device) \
        + (row + 0.5) * torch.tensor(dtheta, dtype=dtype, device=device)
    col = torch.arange(w, dtype=dtype, device=device)
    rho = grid.range_bounds[0] + (col + 0.5) * dr                      # [W]
    ego = ego.to(dtype)
    dx, dy, yaw = ego[:, 0:1], ego[:, 1:2], ego[:, 2:3]                # [B, 1]
    ct, st = torch.cos(theta), torch.sin(theta)
    qx = rho * torch.cos(yaw) + (dx * ct + dy * st)                    # [B, W]
    qy = rho * torch.sin(yaw) + (dy * ct - dx * st)
    u = row + torch.atan2(qy, qx) / dtheta
    v = (col + (torch.sqrt(qx * qx + qy * qy) - rho) / dr).clamp(-2.0, w + 1.0)
    u0, v0 = torch.floor(u), torch.floor(v)
    fu, fv = u - u0, v - v0
    r0 = torch.remainder(u0.long(), h)
    r1 = torch.remainder(r0 + 1, h)
    c0 = v0.long()
    flat = prev_map.reshape(b, c, h * w)
    out = prev_map.new_zeros(b, c, w)
    for rows, wu in ((r0, 1 - fu), (r1, fu)):
        for cols, wv in ((c0, 1 - fv), (c0 + 1, fv)):
            valid = (cols >= 0) & (cols < w)
            index = (rows * w + cols.clamp(0, w - 1)).unsqueeze(1).expand(b, c, w)
            weight = (wu * wv * valid).unsqueeze(1)
            out = out + weight * torch.gather(flat, 2, index)
    return out.unsqueeze(2)


class PlainStreamContext(StreamContext):
    """The runtime's context state; the padded input is built with ``torch.cat`` + ``F.pad``."""

    def _store(self, layer: int, x: torch.Tensor) -> None:
        """Writes ``x`` into this sweep's map of conv ``layer`` at once (no commit step)."""
        b, c, h, w = x.shape
        shape = (b, c, h * self.num_sectors, w)
        buffer = self.current[layer]
        if buffer is None or tuple(buffer.shape) != shape or buffer.dtype != x.dtype:
            buffer = self.current[layer] = x.new_zeros(shape)
        buffer[:, :, self.sector * h:(self.sector + 1) * h] = x

    def _plain_warped(self, layer: int, row: int) -> torch.Tensor:
        prev = self.previous[layer]
        ego = self.ego if self.ego is not None else prev.new_zeros(prev.shape[0], 3)
        return plain_warped_row(prev, row, ego, self.layer_grids[layer])

    # Kept out of torch.compile graphs: its state is per-sector Python, which would make a
    # compiled backbone recompile for every sector index.
    @torch.compiler.disable
    def __call__(self, layer: int, x: torch.Tensor) -> torch.Tensor:
        """Padded input ``[B, C, h + 2, W + 2]`` of conv ``layer`` for ``x [B, C, h, W]``."""
        if self.mode == ContextMode.NONE:
            return F.pad(x, (1, 1, 1, 1))
        h = x.shape[2]
        trailing: Optional[torch.Tensor] = self.trailing[layer]
        leading: Optional[torch.Tensor] = None
        if self.mode == ContextMode.BIDIRECTIONAL:
            self._store(layer, x)
            if self.has_previous:
                leading = self._plain_warped(layer, (self.sector + 1) * h)
                if self.sector == 0:
                    trailing = self._plain_warped(layer, -1)
        self.trailing[layer] = x[:, :, h - 1:].clone()
        zero_row = x.new_zeros(x.shape[0], x.shape[1], 1, x.shape[3])
        rows = torch.cat((zero_row if trailing is None else trailing, x,
                          zero_row if leading is None else leading), 2)
        return F.pad(rows, (1, 1))
