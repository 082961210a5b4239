"""Context padding of a sector's conv input (DESIGN.md §3): ``context_pad`` and ``warped_rows``,
and the sector step's forms of them for every conv at once (``sector_context_rows``,
``store_sector_rows_``).

Before every 3x3 conv of the backbone a sector ``[B, C, H, W]`` (H azimuth rows, W range columns)
gets ``pad_rows`` rows above row 0 from the preceding sector (``trailing``), ``pad_rows`` rows below
row H-1 from the following sector of the previous sweep (``leading``, warped into the current frame
by :func:`warped_rows`) and ``pad_cols`` zero columns on both range sides.
See docs/context_padding.md for the conventions of ``ego``, ``rows`` and the azimuth seam.
"""

from typing import List, Optional, Sequence, Union

import torch
from torch._prims_common import suggest_memory_format

from polarstream.ops._library import ops
from polarstream.ops.grids import PolarGrid


def context_pad(x: torch.Tensor, trailing: Optional[torch.Tensor] = None,
                leading: Optional[torch.Tensor] = None, pad_rows: int = 1,
                pad_cols: int = 1) -> torch.Tensor:
    """Padded conv input ``[B, C, H + 2 * pad_rows, W + 2 * pad_cols]`` of ``x [B, C, H, W]``.

    Output rows ``[0, pad_rows)`` are ``trailing [B, C, pad_rows, W]``, rows
    ``[pad_rows, pad_rows + H)`` are ``x`` and the last ``pad_rows`` rows are
    ``leading [B, C, pad_rows, W]``; a missing source and the ``pad_cols`` range columns on each
    side are zeros. Sources must share x's dtype (fp16, bf16, fp32, fp64) and device; the output
    is channels_last when x is. Differentiable with respect to x and both sources (the
    autograd formula is registered in C++, csrc/autograd/context_pad.cpp, so that an eager call
    stays out of Python).
    """
    return ops.context_pad(x, trailing, leading, pad_rows, pad_cols)


def padded_buffer(x_shape: Sequence[int], like: torch.Tensor, pad_rows: int = 1,
                  pad_cols: int = 1) -> torch.Tensor:
    """An uninitialised ``[B, C, H + 2 * pad_rows, W + 2 * pad_cols]`` buffer for an input of
    shape ``x_shape`` ``[B, C, H, W]`` in ``like``'s dtype, device and memory format, to be filled
    as :func:`context_pad`'s output: its interior (:func:`padded_interior`) by the producer of
    the input, its edges by :func:`fill_context_halo_`."""
    b, c, h, w = x_shape
    return torch.empty((b, c, h + 2 * pad_rows, w + 2 * pad_cols), dtype=like.dtype,
                       device=like.device, memory_format=suggest_memory_format(like))


def padded_interior(padded: torch.Tensor, pad_rows: int = 1, pad_cols: int = 1) -> torch.Tensor:
    """The view ``[B, C, H, W]`` of ``padded``'s interior (where :func:`context_pad` puts x)."""
    h, w = padded.shape[2] - 2 * pad_rows, padded.shape[3] - 2 * pad_cols
    return padded[:, :, pad_rows:pad_rows + h, pad_cols:pad_cols + w]


def fill_context_halo_(padded: torch.Tensor, trailing: Optional[torch.Tensor] = None,
                       leading: Optional[torch.Tensor] = None, pad_rows: int = 1,
                       pad_cols: int = 1,
                       relu_input: Optional[torch.Tensor] = None,
                       relu_bias: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Writes the edges of ``padded [B, C, H + 2 * pad_rows, W + 2 * pad_cols]`` as
    :func:`context_pad` would (``trailing`` / ``leading [B, C, pad_rows, W]`` above and below the
    interior, zeros for a missing one and in the side columns); returns ``padded``. Without
    ``relu_input`` the interior is left as it is (written by the layer that produced the conv
    input: ``context_pad``'s copy of the whole input is saved); with ``relu_input [B, C, H, W]``
    the same call also writes the interior as ``torch.relu(relu_input)`` (a conv's ReLU and its
    output's padding in one pass), or with ``relu_bias [C]`` as ``torch.relu(relu_input +
    relu_bias[:, None, None])`` (the bias a conv leaves to a separate add on a GPU, with the same
    rounding). The sources must not overlap the interior when it is written.
    One native kernel per call, any strides; inference only (it raises for tensors that require
    grad); a bad shape raises ``ValueError``.
    """
    ops.fill_context_halo_(padded, trailing, leading, pad_rows, pad_cols, relu_input, relu_bias)
    return padded


def warped_rows(prev_map: torch.Tensor, rows: Union[torch.Tensor, Sequence[int]],
                ego: torch.Tensor, grid: PolarGrid) -> torch.Tensor:
    """Rows of the current frame sampled from the previous sweep's map ``prev_map [B, C, H, W]``.

    ``grid`` is the polar grid of ``prev_map``'s layer (``grid.shape == (H, W)``, e.g.
    ``PAPER_POLAR_GRID.downsampled(stride)``). ``rows [R]`` (int64, or a sequence of ints) are row
    indices of the current frame's full-sweep map at that layer, taken modulo H (so the rows after
    the last sector may be given as ``H, H + 1, ...``). ``ego [B, 3]`` is ``(dx, dy, dyaw)``, the
    rigid motion from current-frame to previous-frame coordinates:
    ``p_prev = R(dyaw) @ p_cur + (dx, dy)`` (metres, radians).

    Each output cell ``(b, :, k, col)`` is the bilinear sample of ``prev_map[b]`` at the position
    of the centre of current cell ``(rows[k], col)`` in the previous frame; rows wrap across the
    azimuth seam with period H, range taps outside ``[0, W)`` read zero. Returns
    ``[B, C, R, W]`` in prev_map's dtype and memory format, ready to be ``context_pad``'s
    ``leading``. Differentiable with respect to ``prev_map`` (the autograd formula is
    registered in C++, csrc/autograd/warped_rows.cpp).
    """
    if not isinstance(grid, PolarGrid):
        raise TypeError(f"grid must be a PolarGrid, got {type(grid).__name__}")
    if prev_map.dim() != 4 or tuple(prev_map.shape[2:]) != tuple(grid.shape):
        raise ValueError(f"prev_map must be [B, C, H, W] with (H, W) = grid.shape {grid.shape}, "
                         f"got {tuple(prev_map.shape)}")
    if not isinstance(rows, torch.Tensor):
        rows = torch.as_tensor(list(rows), dtype=torch.long, device=prev_map.device)
    low, high = _bounds(grid)
    return ops.warped_rows(prev_map, rows, ego, low, high, float(grid.azimuth_offset))


def sector_context_rows(prev_maps: Sequence[torch.Tensor], sector: torch.Tensor,
                        ego: torch.Tensor, grids: Sequence[PolarGrid], num_sectors: int,
                        seam: bool = False) -> List[torch.Tensor]:
    """The previous sweep's rows that pad sector ``sector`` at every conv, in one native call.

    ``prev_maps[l] [B, C_l, H_l, W_l]`` is conv l's full-sweep input of the previous sweep on
    ``grids[l]`` (the layers' grids differ in shape only), ``H_l = num_sectors * h_l``;
    ``sector`` one int64 on the maps' device; ``ego [B, 3]`` as in :func:`warped_rows`. Returns
    per layer ``[B, C_l, R, W_l]`` (R = 2 with ``seam``, else 1): row 0 is
    ``warped_rows(prev_maps[l], [(sector + 1) * h_l], ego, grids[l])`` (the next sector's first
    row: the leading edge), row 1 ``warped_rows(prev_maps[l], [-1], ...)`` (the last row: sector
    0's trailing edge at the azimuth seam), bit for bit. One kernel for up to 16 layers on a GPU,
    where the sector is read on the device (taken modulo ``num_sectors``; the CPU raises
    ``ValueError`` outside ``[0, num_sectors)``): a CUDA graph replays it for every sector.
    Inference only: it raises for tensors that require grad.
    """
    if len(grids) != len(prev_maps):
        raise ValueError(f"grids must hold one grid per map ({len(prev_maps)}), got {len(grids)}")
    for layer, (grid, prev_map) in enumerate(zip(grids, prev_maps)):
        if not isinstance(grid, PolarGrid):
            raise TypeError(f"grids[{layer}] must be a PolarGrid, got {type(grid).__name__}")
        if prev_map.dim() != 4 or tuple(prev_map.shape[2:]) != tuple(grid.shape):
            raise ValueError(f"prev_maps[{layer}] must be [B, C, H, W] with (H, W) = "
                             f"grids[{layer}].shape {grid.shape}, got {tuple(prev_map.shape)}")
        if _bounds(grid) != _bounds(grids[0]) or grid.azimuth_offset != grids[0].azimuth_offset:
            raise ValueError(f"grids[{layer}] covers another extent than grids[0]: the layers' "
                             "grids may differ in shape only")
    if not grids:
        raise ValueError("prev_maps must hold at least one map")
    low, high = _bounds(grids[0])
    return ops.sector_context_rows(list(prev_maps), sector, ego, low, high,
                                   float(grids[0].azimuth_offset), num_sectors, seam)


def store_sector_rows_(trailing: Sequence[torch.Tensor], maps: Sequence[torch.Tensor],
                       inputs: Sequence[torch.Tensor], sector: torch.Tensor) -> None:
    """Stores a sector's conv inputs for the context of what follows, every conv in one native
    call: ``trailing[l] [B, C_l, 1, W_l]`` gets the last row of ``inputs[l] [B, C_l, h_l, W_l]``
    (the next sector's trailing edge) and, unless ``maps`` is empty, rows
    ``[sector * h_l, (sector + 1) * h_l)`` of ``maps[l] [B, C_l, n * h_l, W_l]`` get the whole
    input (the next sweep's previous map). Any strides, one dtype and device; ``sector`` one
    int64 on that device. One kernel for up to 16 layers on a GPU, where the sector is read on
    the device (outside ``[0, n)`` no map row is written there; the CPU raises ``ValueError``).
    Outputs must not overlap the inputs. Inference only: it raises for tensors that require
    grad.
    """
    ops.store_sector_rows_(list(trailing), list(maps), list(inputs), sector)


def _bounds(grid: PolarGrid):
    return ([float(grid.range_bounds[0]), float(grid.azimuth_bounds[0])],
            [float(grid.range_bounds[1]), float(grid.azimuth_bounds[1])])


@torch.library.register_fake("polarstream::context_pad")
def _(x, trailing, leading, pad_rows, pad_cols):
    shape = (x.shape[0], x.shape[1], x.shape[2] + 2 * pad_rows, x.shape[3] + 2 * pad_cols)
    return x.new_empty(shape).contiguous(memory_format=suggest_memory_format(x))


@torch.library.register_fake("polarstream::warped_rows")
def _(prev_map, rows, ego, low, high, azimuth_offset):
    shape = (prev_map.shape[0], prev_map.shape[1], rows.shape[0], prev_map.shape[3])
    return prev_map.new_empty(shape).contiguous(memory_format=suggest_memory_format(prev_map))


@torch.library.register_fake("polarstream::warped_rows_backward")
def _(grad, rows, ego, low, high, azimuth_offset, height):
    shape = (grad.shape[0], grad.shape[1], height, grad.shape[3])
    return grad.new_empty(shape).contiguous(memory_format=suggest_memory_format(grad))


@torch.library.register_fake("polarstream::fill_context_halo_")
def _(padded, trailing, leading, pad_rows, pad_cols, relu_input=None, relu_bias=None):
    return None


@torch.library.register_fake("polarstream::sector_context_rows")
def _(prev_maps, sector, ego, low, high, azimuth_offset, num_sectors, seam):
    rows = 2 if seam else 1
    return [m.new_empty((m.shape[0], m.shape[1], rows, m.shape[3])).contiguous(
        memory_format=suggest_memory_format(m)) for m in prev_maps]


@torch.library.register_fake("polarstream::store_sector_rows_")
def _(trailing, maps, inputs, sector):
    return None
