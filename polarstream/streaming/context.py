"""Context-padding state of a stream (DESIGN.md §3): trailing rows and the previous sweep's maps.

For every backbone 3x3 conv ``l`` the state holds

- ``trailing[l]``: the last input row ``[B, C, 1, W]`` of conv ``l`` in the sector just processed
  (trailing and bidirectional modes);
- ``current[l]`` / ``previous[l]``: the conv's full-sweep input ``[B, C, H_l, W_l]`` of this sweep
  (filled sector by sector as it streams) and of the previous sweep (bidirectional mode). At the
  end of a sweep the two buffers swap, so nothing is recomputed and nothing grows.

A sector's conv inputs are kept as the backbone pads them and written into the state by
``commit()``, once the whole sector succeeded (every conv's rows in one ``store_sector_rows_``
call): a sector that fails before its commit leaves the state as it was. A skipped sector
leaves zeros in ``current`` and no trailing row for the next sector. For inference: the stores
refuse tensors that require grad.
"""

from typing import List, Optional, Sequence

import torch

from polarstream import ops
from polarstream.models.config import ContextMode
from polarstream.ops import PolarGrid


class StreamContext:
    """Per-conv state plus the padding callback the backbone uses for one sector."""

    def __init__(self, mode: ContextMode, grid: PolarGrid, num_sectors: int,
                 conv_strides: Sequence[int]):
        self.mode = ContextMode(mode)
        self.num_sectors = num_sectors
        self.layer_grids = [grid.downsampled(s) for s in conv_strides]
        self._sector_ids: Optional[torch.Tensor] = None  # 0 .. n - 1 on the maps' device
        self.reset()

    def reset(self) -> None:
        """Forgets everything: the next sector starts a stream (no previous sweep)."""
        count = len(self.layer_grids)
        self.trailing: List[Optional[torch.Tensor]] = [None] * count
        self.current: List[Optional[torch.Tensor]] = [None] * count
        self.previous: List[Optional[torch.Tensor]] = [None] * count
        self.has_previous = False
        self.ego: Optional[torch.Tensor] = None
        self.sector = -1
        self.last_sector = -1
        self._rows: Optional[List[torch.Tensor]] = None
        self._inputs: List[Optional[torch.Tensor]] = [None] * count

    def begin_sector(self, sector: int, ego: Optional[torch.Tensor]) -> None:
        """Prepares sector ``sector`` of the current sweep; ``ego [B, 3]`` current -> previous."""
        if sector != self.last_sector + 1:
            self.trailing = [None] * len(self.trailing)
            self._zero_rows(range(self.last_sector + 1, sector))
        self.sector = self.last_sector = sector
        self.ego = ego
        self._rows = None  # the sector's rows of the previous sweep, read at its first conv
        self._inputs = [None] * len(self.layer_grids)  # the conv inputs, kept until commit()

    def commit(self) -> None:
        """Keeps the sector's conv inputs (call once the whole sector succeeded): their last
        rows become the next sector's trailing rows and, in bidirectional mode, their rows of
        this sweep's maps are written; every conv's in one native call."""
        layers = [layer for layer, x in enumerate(self._inputs) if x is not None]
        if not layers:
            return
        inputs = [self._inputs[layer] for layer in layers]
        trailing = [self._buffer(self.trailing, layer, False) for layer in layers]
        maps = ([self._buffer(self.current, layer, True) for layer in layers]
                if self.mode == ContextMode.BIDIRECTIONAL else [])
        ops.store_sector_rows_(trailing, maps, inputs, self._sector_index(inputs[0].device))
        self._inputs = [None] * len(self.layer_grids)

    def end_sweep(self) -> None:
        """Zeros the rows of sectors that never arrived and makes this sweep the previous one."""
        self._zero_rows(range(self.last_sector + 1, self.num_sectors))
        if self.mode == ContextMode.BIDIRECTIONAL and self.current[0] is not None:
            self.previous, self.current = self.current, self.previous
            self.has_previous = True
        self.trailing = [None] * len(self.trailing)
        self.sector = self.last_sector = -1

    def set_previous(self, maps: Sequence[torch.Tensor]) -> None:
        """Uses ``maps[l]`` (full-sweep conv inputs, e.g. from ``CircularPadding``) as the
        previous sweep."""
        if len(maps) != len(self.layer_grids):
            raise ValueError(f"expected {len(self.layer_grids)} maps, got {len(maps)}")
        for layer, (m, grid) in enumerate(zip(maps, self.layer_grids)):
            if tuple(m.shape[2:]) != tuple(grid.shape):
                raise ValueError(f"map {layer} has shape {tuple(m.shape)}, expected H, W = "
                                 f"{grid.shape}")
        self.previous = [m.detach().clone() for m in maps]
        self.has_previous = True

    def nbytes(self) -> int:
        """Bytes held by the state tensors."""
        return sum(t.numel() * t.element_size()
                   for t in self.trailing + self.current + self.previous if t is not None)

    def _zero_rows(self, sectors) -> None:
        for buffer in self.current:
            if buffer is None:
                continue
            rows = buffer.shape[2] // self.num_sectors
            for s in sectors:
                buffer[:, :, s * rows:(s + 1) * rows] = 0

    def _previous_rows(self, layer: int, like: torch.Tensor) -> torch.Tensor:
        """``[B, C, R, W]`` of conv ``layer``: the previous sweep's rows that pad this sector
        (row 0 the leading edge, row 1 in sector 0 the seam), warped by the ego motion; every
        conv's at once (``ops.sector_context_rows``), at the sector's first conv."""
        if self._rows is None:
            first = self.previous[0]
            ego = self.ego if self.ego is not None else first.new_zeros(first.shape[0], 3)
            # ego keeps its precision: the op computes positions in the maps' accumulation type.
            self._rows = ops.sector_context_rows(self.previous, self._sector_index(first.device),
                                                 ego, self.layer_grids, self.num_sectors,
                                                 seam=self.sector == 0)
        return self._rows[layer].to(like.dtype)

    def __call__(self, layer: int, x: torch.Tensor) -> torch.Tensor:
        """Padded input of conv ``layer`` for sector ``self.sector``'s input ``x [B, C, h, W]``."""
        if self.mode == ContextMode.NONE:
            return ops.context_pad(x, None, None)
        return ops.context_pad(x, *self._edges(layer, x))

    def halo(self, layer: int, padded: torch.Tensor, relu_input: Optional[torch.Tensor] = None,
             relu_bias: Optional[torch.Tensor] = None) -> torch.Tensor:
        """The same for the input ``relu(relu_input + relu_bias)`` written into the interior of
        ``padded`` with the edges, or (without ``relu_input``) already there (only the edges are
        written)."""
        if self.mode == ContextMode.NONE:
            return ops.fill_context_halo_(padded, relu_input=relu_input, relu_bias=relu_bias)
        edges = self._edges(layer, ops.padded_interior(padded))  # the input is kept, not read
        return ops.fill_context_halo_(padded, *edges, relu_input=relu_input, relu_bias=relu_bias)

    def _edges(self, layer: int, x: torch.Tensor):
        """(trailing, leading) rows of conv ``layer``'s input ``x``; keeps x for ``commit``."""
        trailing = self.trailing[layer]
        leading = None
        if self.mode == ContextMode.BIDIRECTIONAL and self.has_previous:
            rows = self._previous_rows(layer, x)
            leading = rows[:, :, :1]
            if self.sector == 0:
                trailing = rows[:, :, 1:]
        self._inputs[layer] = x
        return trailing, leading

    def _sector_index(self, device: torch.device) -> torch.Tensor:
        """This sector's index as an int64 tensor on ``device``: a view of a table made once,
        so that no sector copies a number from the host (a synchronising copy on a GPU)."""
        if self._sector_ids is None or self._sector_ids.device != device:
            self._sector_ids = torch.arange(self.num_sectors, device=device)
        return self._sector_ids[self.sector]

    def _buffer(self, buffers: List[Optional[torch.Tensor]], layer: int,
                sweep_rows: bool) -> torch.Tensor:
        """``buffers[layer]`` for the kept input ``[B, C, h, W]`` of ``layer``: ``[B, C, 1, W]``,
        or ``[B, C, n * h, W]`` with ``sweep_rows``; allocated (zeros) when missing or of another
        shape or dtype."""
        x = self._inputs[layer]
        b, c, h, w = x.shape
        shape = (b, c, self.num_sectors * h if sweep_rows else 1, w)
        buffer = buffers[layer]
        if buffer is None or tuple(buffer.shape) != shape or buffer.dtype != x.dtype:
            buffer = buffers[layer] = x.new_zeros(shape)
        return buffer
