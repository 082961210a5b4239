"""``SectorStep``: one streaming sector as a function of tensors alone, for ``torch.export``.

The streaming runtime keeps its state in Python objects and branches on it (is there a previous
sweep? is this sector 0?). ``SectorStep`` is the same sector with that state passed in and out
as tensors, so that it exports as one graph (``polarstream export --format aoti``) and a caller in
another language (``examples/cpp/stream_sectors.cpp``) keeps the state:

- ``trailing[l]`` ``[1, C_l, 1, W_l]``: the last input row of 3x3 conv ``l`` in the sector just
  processed; zeros when there is none (a stream's or a sweep's first sector, a missing sector);
- ``previous[l]`` ``[1, C_l, H_l, W_l]``: conv ``l``'s full-sweep input of the previous sweep
  (bidirectional context); zeros when there is none;
- ``ego [1, 3]`` float64: (dx, dy, dyaw) from this sweep's frame to the previous one's (zeros
  when there is none).

Zeros stand for "no context" exactly: a missing padding source is zeros, and the bilinear
warp of a zero map is zero. The outputs are this sector's conv inputs (the caller stores them
into this sweep's maps and keeps their last rows as the next trailing rows), the top
``top_k`` candidates in the canonical frame of sector 0 (the caller rotates them to the sweep
frame, drops those with ``score <= score_threshold`` and runs the stateful NMS), and each
point's segmentation label.
"""

from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

import torch
from torch import nn

from polarstream import ops
from polarstream.models.config import ContextMode, MemoryMode
from polarstream.models.geometry import grid_at_stride
from polarstream.models.inference.stages import stage
from polarstream.models.postprocess.decode import Detections, centre_table, decode_top_k
from polarstream.models.polarstream_model import SectorNetwork


class SectorStepOutput(NamedTuple):
    """Outputs of :class:`SectorStep` for N points, K = ``top_k`` candidates and L convs.

    boxes [K, 7], velocities [K, 2], scores [K], labels [K] int64: the candidates in the
    canonical frame, or in the step's ``frame`` when it was given (rank order, every one of
    them, including those under the score threshold); point_labels [N] int64 in 1..16;
    pillar_stats [4] int64: (pillars kept, points kept, pillars dropped for lack of capacity,
    points dropped with them); conv_inputs: L tensors ``[1, C_l, h_l, W_l]``.
    ``SectorStep.forward`` returns them flattened in this order.
    """

    boxes: torch.Tensor
    velocities: torch.Tensor
    scores: torch.Tensor
    labels: torch.Tensor
    point_labels: torch.Tensor
    pillar_stats: torch.Tensor
    conv_inputs: List[torch.Tensor]

    @classmethod
    def of(cls, outputs: Sequence[torch.Tensor]) -> "SectorStepOutput":
        """The named outputs of ``SectorStep.forward``'s flat tuple."""
        return cls(*outputs[:6], list(outputs[6:]))


def pillar_stats(index) -> torch.Tensor:
    """``[4]`` int64 (pillars kept, points kept, pillars dropped, points dropped) of a bounded
    index (its ``stats``) or of an exact one (nothing dropped)."""
    stats = getattr(index, "stats", None)
    if stats is not None:
        return stats
    return torch.tensor([index.coords.shape[0], index.order.shape[0], 0, 0],
                        device=index.coords.device)


class StepPadding:
    """The backbone's padding callback from tensor state (module docstring); records the conv
    inputs. ``first_sector`` tells whether ``sector`` is 0 when the caller knows it (True or
    False: the seam is computed only for sector 0, with no select); None decides on the device
    (one graph for every sector, what ``torch.export`` records)."""

    def __init__(self, mode: ContextMode, layer_grids, sector: torch.Tensor, ego: torch.Tensor,
                 trailing: Sequence[torch.Tensor], previous: Sequence[torch.Tensor],
                 first_sector: Optional[bool] = None, num_sectors: int = 1):
        self.mode = mode
        self.layer_grids = layer_grids
        self.num_sectors = num_sectors
        self.sector = sector
        self.ego = ego
        self.trailing = trailing
        self.previous = previous
        self.first_sector = first_sector
        self.conv_inputs: List[torch.Tensor] = []
        self._cached: Dict[object, torch.Tensor] = {}  # per step: small index tensors

    def __call__(self, layer: int, x: torch.Tensor) -> torch.Tensor:
        self.conv_inputs.append(x)
        if self.mode == ContextMode.NONE:
            return ops.context_pad(x, None, None)
        return ops.context_pad(x, *self._edges(layer, x))

    def halo(self, layer: int, padded: torch.Tensor, relu_input: Optional[torch.Tensor] = None,
             relu_bias: Optional[torch.Tensor] = None) -> torch.Tensor:
        """The same for the input ``relu(relu_input + relu_bias)`` written into the interior of
        ``padded`` with the edges (or, without ``relu_input``, already there)."""
        x = ops.padded_interior(padded)
        self.conv_inputs.append(x)
        if self.mode == ContextMode.NONE:
            return ops.fill_context_halo_(padded, relu_input=relu_input, relu_bias=relu_bias)
        return ops.fill_context_halo_(padded, *self._edges(layer, x), relu_input=relu_input,
                                      relu_bias=relu_bias)

    def _once(self, key, make) -> torch.Tensor:
        """``make()``, computed on the first call of the step for ``key`` and reused."""
        if key not in self._cached:
            self._cached[key] = make()
        return self._cached[key]

    def _edges(self, layer: int, x: torch.Tensor):
        trailing, leading = self.trailing[layer], None
        if self.mode == ContextMode.BIDIRECTIONAL:
            # every conv's rows of the previous sweep at once, on the first conv's call: the
            # next sector's first row (leading edge) and, for sector 0, the last row (seam)
            rows = self._once("rows", lambda: ops.sector_context_rows(
                self.previous, self.sector, self.ego, self.layer_grids, self.num_sectors,
                seam=self.first_sector is not False))[layer].to(x.dtype)
            leading = rows[:, :, :1]
            if self.first_sector is not False:
                seam = rows[:, :, 1:]
                if self.first_sector:
                    trailing = seam
                else:
                    is_first = self._once("is_first", lambda: self.sector == 0)
                    trailing = torch.where(is_first, seam, trailing)
        return trailing, leading


class SectorStep(nn.Module):
    """One sector of ``network`` (a :class:`SectorNetwork`, usually the inference form) with its
    streaming state as tensors (module docstring).

    ``forward(points [N, 5] canonical frame, sector [] int64, ego [1, 3] float64, trailing,
    previous, first_sector=None)`` returns the fields of :class:`SectorStepOutput` as one flat
    tuple (what ``torch.export`` and AOTInductor pass on; ``SectorStepOutput.of`` names them).
    ``first_sector`` (``sector == 0`` known to the caller) skips the previous sweep's seam row
    in every other sector; None, the exported form, selects it on the device. ``frame [3]``
    (cos, sin, angle) on the device returns the candidates turned by ``angle`` (the sweep frame
    of the sector) instead of in the canonical frame, decoded and turned in one launch.
    ``layer_shapes()`` gives ``(C_l, H_l, W_l)`` of every conv's full-sweep input, for the caller
    to allocate ``previous`` and the sweep's maps. A streaming baseline's memory is not
    supported.
    """

    def __init__(self, network: SectorNetwork):
        super().__init__()
        config = network.config
        if config.memory != MemoryMode.NONE:
            raise ValueError(f"a network with a streaming memory ({config.memory.value}) keeps "
                             "state SectorStep does not pass; only context padding is supported")
        self.network = network
        self.config = config
        self.mode = ContextMode(config.context) if config.grid.polar else ContextMode.NONE
        strides = network.backbone.conv_strides
        self.layer_grids = ([config.grid.downsampled(s) for s in strides] if config.grid.polar
                            else [])
        self.head_grid = grid_at_stride(config.sector_grid, config.head_stride)
        device = next(network.parameters()).device
        self.register_buffer("head_centres", centre_table(self.head_grid, device),
                             persistent=False)
        self._layer_shapes: Optional[List[tuple]] = None

    def layer_shapes(self) -> List[tuple]:
        """``(C_l, H_l, W_l)`` of every 3x3 conv's full-sweep input (from one probe sector, run
        on the first call)."""
        if self._layer_shapes is None:
            dtype = getattr(self.network, "point_dtype", next(self.network.parameters()).dtype)
            device = next(self.network.parameters()).device
            padding = StepPadding(ContextMode.NONE, [], None, None, [], [])
            with torch.no_grad():
                points = torch.zeros(1, 5, dtype=dtype, device=device)
                self.network.backbone(self.network.pillarize(points).canvas, padding)
            n = self.config.num_sectors
            self._layer_shapes = [(x.shape[1], x.shape[2] * n, x.shape[3])
                                  for x in padding.conv_inputs]
        return self._layer_shapes

    def forward(self, points: torch.Tensor, sector: torch.Tensor, ego: torch.Tensor,
                trailing: List[torch.Tensor], previous: List[torch.Tensor],
                first_sector: Optional[bool] = None,
                frame: Optional[torch.Tensor] = None) -> Tuple[torch.Tensor, ...]:
        padding = StepPadding(self.mode, self.layer_grids, sector, ego, trailing, previous,
                              first_sector, self.config.num_sectors)
        with stage("pillarize"):
            pillars = self.network.pillarize(points)
        with stage("backbone"):
            features = self.network.backbone(pillars.canvas, padding)
        with stage("heads"):
            maps, seg_logits = self.network.heads(features, pillars.canvas)
        with stage("decode"):
            candidates: Detections = decode_top_k(maps, self.head_grid, self.config.postprocess,
                                                  self.config.detection.rotation_invariant,
                                                  self.head_centres, frame)
        with stage("point_labels"):
            point_labels = ops.point_labels(points, pillars.index, seg_logits,
                                            self.config.sector_grid)
        return (*candidates, point_labels, pillar_stats(pillars.index), *padding.conv_inputs)
