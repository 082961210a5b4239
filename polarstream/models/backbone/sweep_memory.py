"""STROBE's multi-scale memory (paper §5.2) on Cartesian sector rectangles.

The memory holds, for each fused block b and each sector j, the fused output of block b for the
last time sector j was processed: ``current[b][j]`` for the sectors of this sweep,
``previous[b][j]`` for those of the previous sweep (both in the canonical frame of their sector). Before block b's
output of sector i moves on, the memory is read at every cell of sector i's rectangle, fused
(concat + 1x1 conv + BN + ReLU) and the result written to ``current[b][i]``.

Reading the cell with centre q (canonical frame of sector i), with p = R(i D) q in the sweep frame:

- if p's azimuth lies in a sector j < i, that sector was processed in this sweep: sample
  ``current[b][j]`` at R(-j D) p;
- else move p into the previous sweep's frame, p' = R(dyaw) p + (dx, dy) (the ego motion), find
  the sector j' of p' and sample ``previous[b][j']`` at R(-j' D) p'.

Sampling is bilinear at cell centres; taps outside a rectangle and sectors with nothing stored
(the first sweep of a stream, a sector that never arrived) read zeros. Sample positions within
1e-6 cell of a cell centre read that cell exactly, so with no ego motion a sector's own wedge
reads the previous sweep's map of the same sector bit for bit.
"""

from typing import Dict, List, Optional, Sequence, Tuple

import torch
from torch import nn

from polarstream.data.sectors import THETA_MIN, rotate_xy, sector_width
from polarstream.models.backbone.memory import block_stride
from polarstream.models.config import BackboneConfig, ModelConfig, SweepMemoryConfig
from polarstream.models.geometry import cell_centres, grid_at_stride
from polarstream.ops import CartesianGrid

SNAP = 1e-6  # cells


def sectors_of(xy: torch.Tensor, num_sectors: int) -> torch.Tensor:
    """Sector index (int64, same leading shape) of points ``xy [..., 2]`` by azimuth, the rule
    of :func:`polarstream.data.sectors.sector_of` (non-finite points: sector 0)."""
    theta = torch.atan2(xy[..., 1], xy[..., 0])
    index = torch.floor((theta - THETA_MIN) / sector_width(num_sectors))
    return torch.nan_to_num(index, nan=0.0).clamp(0, num_sectors - 1).long()


def _snapped(u: torch.Tensor) -> torch.Tensor:
    nearest = torch.round(u)
    return torch.where((u - nearest).abs() < SNAP, nearest, u)


def bilinear_from_slots(slots: Sequence[Optional[torch.Tensor]], slot: torch.Tensor,
                        u: torch.Tensor, v: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """``[B, C, K]`` samples of maps ``slots[s] [B, C, h, w]`` (S >= 1 slots, None reads zeros).

    slot, u, v ``[B, K]``: for sample (b, k) the map ``slots[slot[b, k]]`` is read at column
    ``u`` and row ``v`` (cell-centre units: cell (r, c) is at u = c, v = r), bilinearly, taps
    outside the map reading zero. ``like [B, C, h, w]`` gives the shape, dtype and device.

    The maps are stacked to ``[C, B * S * h * w]`` and each of the four taps is one
    ``index_select`` at ``(b * S + slot) * h * w + row * w + col``: no host synchronisation,
    gradients reach every map, and autograd keeps only the indices, not the stack.
    """
    batch, channels, rows, cols = like.shape
    for source in slots:
        if source is not None and tuple(source.shape) != tuple(like.shape):
            raise ValueError(f"memory map {tuple(source.shape)} does not match the sector's "
                             f"{tuple(like.shape)}")
    dtype = next((m.dtype for m in slots if m is not None), like.dtype)
    zeros = like.new_zeros(like.shape, dtype=dtype)
    stacked = torch.stack([(zeros if m is None else m).transpose(0, 1) for m in slots], dim=2)
    flat = stacked.reshape(channels, batch * len(slots) * rows * cols)
    u, v = _snapped(u), _snapped(v)
    u0, v0 = torch.floor(u), torch.floor(v)
    au, av = u - u0, v - v0
    u0, v0 = u0.long(), v0.long()
    sample = torch.arange(batch, device=slot.device).unsqueeze(1)
    base = (sample * len(slots) + slot) * (rows * cols)
    taps = ((0, 0, (1 - au) * (1 - av)), (0, 1, au * (1 - av)), (1, 0, (1 - au) * av),
            (1, 1, au * av))
    total = None
    for dv, du, weight in taps:
        col, row = u0 + du, v0 + dv
        inside = (col >= 0) & (col < cols) & (row >= 0) & (row < rows)
        index = base + row.clamp(0, rows - 1) * cols + col.clamp(0, cols - 1)
        values = flat.index_select(1, index.reshape(-1)).view(channels, batch, -1)
        term = values * (weight * inside).to(flat.dtype)
        total = term if total is None else total + term
    return total.permute(1, 0, 2).to(like.dtype)


class SweepMemoryState:
    """The memory of one stream: per fused block, the maps of this sweep's and the previous
    sweep's sectors (at most 2 n maps per block), and the geometry of reading them.

    ``block_grids[b]`` is the canonical sector grid at block b's output stride. While training,
    the maps of this sweep stay in the autograd graph (the loss of sector i trains the sectors
    it reads); the previous sweep is whatever was stored when it ended.
    """

    def __init__(self, block_grids: Dict[int, CartesianGrid], num_sectors: int):
        self.block_grids = dict(block_grids)
        self.num_sectors = num_sectors
        self._points: Dict[tuple, Tuple[torch.Tensor, torch.Tensor]] = {}
        self.reset()

    @staticmethod
    def for_config(config: ModelConfig) -> "SweepMemoryState":
        """A fresh state for a stream of ``config``'s network (``config.sweep_memory.blocks``)."""
        grids = {b: grid_at_stride(config.sector_grid, block_stride(b))
                 for b in config.sweep_memory.blocks}
        return SweepMemoryState(grids, config.num_sectors)

    def _empty(self) -> Dict[int, List[Optional[torch.Tensor]]]:
        return {block: [None] * self.num_sectors for block in self.block_grids}

    def reset(self) -> None:
        """Forgets both sweeps: the next sweep starts a stream."""
        self.current = self._empty()
        self.previous = self._empty()
        self.sector = self.last_sector = -1
        self.ego: Optional[torch.Tensor] = None

    def begin_sector(self, sector: int, ego: Optional[torch.Tensor]) -> None:
        """Sector ``sector`` of this sweep comes next; ``ego [B or 1, 3]`` (dx, dy, dyaw) maps
        current to previous sweep coordinates (None: no motion)."""
        if not 0 <= sector < self.num_sectors or sector <= self.last_sector:
            raise ValueError(f"sector {sector} after sector {self.last_sector}: sectors must "
                             f"increase within a sweep and lie in [0, {self.num_sectors})")
        self.sector = self.last_sector = sector
        self.ego = ego

    def end_sweep(self) -> None:
        """This sweep becomes the previous one (sectors that never arrived hold nothing)."""
        self.previous, self.current = self.current, self._empty()
        self.sector = self.last_sector = -1
        self.ego = None

    def nbytes(self) -> int:
        maps = [m for sweep in (self.current, self.previous) for row in sweep.values()
                for m in row if m is not None]
        return sum(m.numel() * m.element_size() for m in maps)

    def _cell_points(self, block: int, device: torch.device):
        """Sweep-frame centres ``[K, 2]`` float64 of the current sector's cells and their
        sectors ``[K]`` (cached per block, sector and device)."""
        key = (block, self.sector, str(device))
        if key not in self._points:
            centres = cell_centres(self.block_grids[block], torch.float64, device)
            canonical = torch.stack((centres.x.reshape(-1), centres.y.reshape(-1)), 1)
            points = rotate_xy(canonical, self.sector * sector_width(self.num_sectors))
            self._points[key] = (points, sectors_of(points, self.num_sectors))
        return self._points[key]

    def _moved(self, points: torch.Tensor, batch: int) -> torch.Tensor:
        """``[B, K, 2]``: the points in the previous sweep's frame."""
        if self.ego is None:
            return points.expand(batch, -1, -1)
        ego = self.ego.to(points.device, torch.float64)
        if ego.dim() != 2 or ego.shape[1] != 3 or ego.shape[0] not in (1, batch):
            raise ValueError(f"ego motion must be [1 or {batch}, 3], got {tuple(ego.shape)}")
        cos, sin = torch.cos(ego[:, 2:3]), torch.sin(ego[:, 2:3])
        x, y = points[:, 0], points[:, 1]
        moved = torch.stack((cos * x - sin * y + ego[:, 0:1], sin * x + cos * y + ego[:, 1:2]), -1)
        return moved.expand(batch, -1, -1)

    def read(self, block: int, like: torch.Tensor) -> torch.Tensor:
        """The memory at every cell of the current sector for block ``block``, shaped like
        its output ``like [B, C, h, w]``."""
        if self.sector < 0:
            raise RuntimeError("begin_sector() must come before the memory is read")
        grid = self.block_grids[block]
        if tuple(like.shape[2:]) != tuple(grid.shape):
            raise ValueError(f"block {block} output {tuple(like.shape)} does not match its "
                             f"memory grid {grid.shape}")
        batch, n = like.shape[0], self.num_sectors
        points, owner = self._cell_points(block, like.device)
        moved = self._moved(points, batch)
        this_sweep = (owner < self.sector).unsqueeze(0)
        source_sector = torch.where(this_sweep, owner.unsqueeze(0), sectors_of(moved, n))
        source = torch.where(this_sweep.unsqueeze(2), points.expand_as(moved), moved)
        angle = -source_sector.double() * sector_width(n)
        cos, sin = torch.cos(angle), torch.sin(angle)
        x = cos * source[..., 0] - sin * source[..., 1]
        y = sin * source[..., 0] + cos * source[..., 1]
        dx, dy = grid.cell_size
        u = (x - grid.x_bounds[0]) / dx - 0.5
        v = (y - grid.y_bounds[0]) / dy - 0.5
        # slots: this sweep's sectors before this one, then the previous sweep's n sectors
        slot = torch.where(this_sweep, source_sector, source_sector + self.sector)
        slots = self.current[block][:self.sector] + self.previous[block]
        return bilinear_from_slots(slots, slot, u, v, like).reshape(like.shape)

    def write(self, block: int, fused: torch.Tensor) -> None:
        """Stores the current sector's fused output of block ``block``."""
        if self.sector < 0:
            raise RuntimeError("begin_sector() must come before the memory is written")
        self.current[block][self.sector] = fused


class SweepMemoryFusion(nn.Module):
    """``fusion(block, x, state)`` for :class:`RPNBackbone`: for each block of
    ``config.blocks``, ``x`` and the memory read there are concatenated and fused by a 1x1 conv
    + BN + ReLU; the result is written to the memory and goes on. ``state`` None reads zeros and
    keeps nothing (an isolated sector)."""

    def __init__(self, backbone: BackboneConfig, config: SweepMemoryConfig):
        super().__init__()
        self.blocks = tuple(config.blocks)
        eps, momentum = backbone.norm_eps, backbone.norm_momentum
        self.fuse = nn.ModuleList(
            nn.Sequential(nn.Conv2d(2 * backbone.channels[b], backbone.channels[b], 1, bias=False),
                          nn.BatchNorm2d(backbone.channels[b], eps=eps, momentum=momentum),
                          nn.ReLU())
            for b in self.blocks)

    def forward(self, block: int, x: torch.Tensor,
                state: Optional[SweepMemoryState]) -> torch.Tensor:
        if block not in self.blocks:
            return x
        memory = torch.zeros_like(x) if state is None else state.read(block, x).to(x.dtype)
        fused = self.fuse[self.blocks.index(block)](torch.cat((x, memory), dim=1))
        if state is not None:
            state.write(block, fused)
        return fused
