"""The runtime's static mode: the sector network as one :class:`SectorStep` over fixed buffers,
captured in CUDA graphs on a GPU (``StreamingRuntime(model, max_points=P)``).

Every shape is fixed by the point capacity ``P`` of a sector and the config: a sector's points are
written into a ``[P, 5]`` buffer, and the step sees the rows past the sector's point count (an
input, like the sector index) as NaN (dropped like any non-finite point, so the canvas is the
same as with the sector's own points); the context state lives in buffers the step reads and
writes in place:

- ``maps[0]``, ``maps[1]``: per conv, the full-sweep inputs of two sweeps; the step reads the
  previous sweep's (``maps[parity]``) and writes its rows of the current one (``maps[1 - parity]``),
  and ``end_sweep`` flips ``parity`` instead of copying;
- ``trailing[0]``, ``trailing[1]``: per conv, two sets of a sector's last input row; the step
  reads the preceding sector's from set ``side`` and writes its own into the other, and the
  side flips once the whole sector succeeded (with an NMS, with the NMS's own buffer set, whose
  ``side`` it is; else in ``commit()``), so a failing sector leaves the context as it was
  (streaming/rollback.py) and nothing is copied.

With ``nms`` (a :class:`~polarstream.ops.BoundedStatefulNMS`, the runtime's union or fixed
NMS), the step also rotates the sector's points into its canonical frame and the candidates back
into the sweep frame (cosine and sine from a device table indexed by the sector), and runs the
NMS update into the other buffer set: :meth:`StaticSector.run_with_nms` is then the whole sector,
points in, kept boxes and labels out.

On CUDA the step is captured once per map parity, kind of sector (sector 0, which pads with the
previous sweep's seam row, and every other sector) and side, in CUDA graphs that share
one memory pool, and replayed for every sector: no launch overhead and no host synchronisation
inside the step. The same class runs on the CPU without graphs (same buffers), which is how CI
tests it. Its boxes, ids and labels are those of the staged runtime; the floats agree up to
rounding (the pillar net's matrix products see ``max_points`` rows instead of the sector's N). It
implements the interface of :class:`~polarstream.streaming.context.StreamContext` that the
runtime uses (``reset``, ``begin_sector``, ``commit``, ``end_sweep``, ``nbytes``), with the same
semantics for missing sectors and sweeps.
"""

import math
from typing import Dict, List, NamedTuple, Optional, Tuple

import numpy as np
import torch

from polarstream import ops
from polarstream.data.sectors import sector_angle
from polarstream.models.config import ContextMode
from polarstream.models.inference.model import InferencePolarStream
from polarstream.models.inference.sector_step import SectorStep, SectorStepOutput
from polarstream.models.inference.stages import stage
from polarstream.models.postprocess import Detections
from polarstream.ops import BoundedStatefulNMS, BoundedUpdate
from polarstream.streaming.host_copy import HostPack, Packed, pack_bytes


class StaticSectorOutput(NamedTuple):
    """One sector's results (copies, so that the next sector may run before they are read):
    the top-k ``candidates`` (canonical frame, those under the score threshold included),
    ``labels [N]`` of its points, ``pillar_stats [4]`` (see SectorStepOutput)."""

    candidates: Detections
    labels: torch.Tensor
    pillar_stats: torch.Tensor


class StaticSectorUpdate(NamedTuple):
    """One sector of :meth:`StaticSector.run_with_nms`: the top-k ``candidates`` in the sweep
    frame (those under the score threshold included), the NMS ``update``
    (:class:`~polarstream.ops.BoundedUpdate`), ``labels [N]`` of the points and
    ``pillar_stats [4]``. On a GPU all of them are the step's own buffers, and ``host`` is their
    copy to the host, already queued (:class:`~polarstream.streaming.host_copy.HostPack` of the
    candidates, the update, the labels of all ``max_points`` rows and the stats, in this order,
    packed inside the step); None on the CPU. ``xy [N, 2]``: the points' x, y in the sweep frame,
    rows of the step's sweep buffer (:attr:`StaticSector.sweep_xy`, rewritten when this sector
    of the next sweep runs)."""

    candidates: Detections
    update: BoundedUpdate
    labels: torch.Tensor
    pillar_stats: torch.Tensor
    host: Optional[HostPack]
    xy: torch.Tensor


class _StepResult(NamedTuple):
    """What one run of the step returns: the step's outputs and, with an NMS, the sweep-frame
    candidates, the NMS update and (on a GPU) the host-bound outputs packed into one buffer."""

    step: SectorStepOutput
    candidates: Optional[Detections]
    update: Optional[BoundedUpdate]
    packed: Optional[Packed]


class StaticSector:
    """:class:`SectorStep` of ``network`` over fixed buffers for sectors of at most
    ``max_points`` points on ``device`` (module docstring); ``graphs`` (default: on CUDA)
    captures the step in CUDA graphs; ``nms`` puts the rotations and the NMS update into the
    step; ``compile_step`` runs the SectorStep under ``torch.compile`` (compiled at its first
    run, before any capture, once for sector 0 and once for the others). ``grow``: a sector of
    more points grows the buffers to the next power of two (and the graphs are captured again)
    instead of raising ``ValueError``."""

    def __init__(self, network, max_points: int, device: torch.device,
                 graphs: Optional[bool] = None, nms: Optional[BoundedStatefulNMS] = None,
                 compile_step: bool = False, grow: bool = False):
        if isinstance(max_points, bool) or not isinstance(max_points, int) or max_points < 1:
            raise ValueError(f"max_points must be a positive integer, got {max_points!r}")
        self.grow = grow
        self.step = SectorStep(network).eval()
        # dynamic=False: every shape is fixed by max_points and the config
        self._network_step = (torch.compile(self.step, dynamic=False) if compile_step
                              else self.step)
        self.device = torch.device(device)
        self.graphs = self.device.type == "cuda" if graphs is None else graphs
        if self.graphs and not isinstance(network, InferencePolarStream):
            raise ValueError("CUDA graphs need the network's inference form "
                             "(polarstream.models.inference.inference_model): the trained "
                             "form's pillar index reads its sizes back to the host")
        if self.graphs and self.device.type != "cuda":
            raise ValueError("CUDA graphs need a CUDA device")
        self.num_sectors = self.step.config.num_sectors
        self.mode = self.step.mode
        self.point_dtype = point_dtype = getattr(network, "point_dtype",
                                                 next(network.parameters()).dtype)
        dtype = getattr(network, "dtype", point_dtype)
        on = dict(device=self.device)
        # The step's scalar inputs, written once per sector: the sector, the NMS update's cap
        # and the sector's point count (rows from it on are NaN for the step).
        self.inputs = torch.zeros(3, dtype=torch.long, **on)
        self.sector_index, self.cap, self.point_count = self.inputs.unbind()
        self._inputs_on_host = self.inputs.numpy() if self.device.type == "cpu" else None
        self.ego_motion = torch.zeros(1, 3, dtype=torch.float64, **on)
        shapes = self.step.layer_shapes() if self.mode != ContextMode.NONE else []
        # the state in the conv inputs' layout (channels_last for the inference form), so that
        # the rows read from it pad the inputs with no copy and the stores write in order
        layout = getattr(network.backbone, "memory_format", torch.contiguous_format)

        def zeros(*shape):
            return torch.zeros(shape, dtype=dtype, **on).contiguous(memory_format=layout)

        self.trailing = tuple([zeros(1, c, 1, w) for c, _, w in shapes] for _ in range(2))
        two = 2 if self.mode == ContextMode.BIDIRECTIONAL else 0
        self.maps = [[zeros(1, c, h, w) for c, h, w in shapes] for _ in range(two)]
        self._graphs: Dict[Tuple[int, bool, int], torch.cuda.CUDAGraph] = {}
        self._outputs: Dict[Tuple[int, bool, int], _StepResult] = {}
        self.nms = nms
        # with an NMS: pack the results for the host inside the step (where they are copied)
        self.pack_results = nms is not None and self.device.type == "cuda"
        # Per sector: cos, sin of the rotation into its canonical frame, then of the way back,
        # and that angle, in float64 (cast to the points' and the boxes' dtypes in the step).
        angles = [sector_angle(s, self.num_sectors) for s in range(self.num_sectors)]
        self._rotations = torch.tensor(
            [[math.cos(-a), math.sin(-a), math.cos(a), math.sin(a), a] for a in angles],
            dtype=torch.float64, **on)
        self._copy_stream = torch.cuda.Stream(self.device) if self.device.type == "cuda" else None
        self._allocate_points(max_points)
        self.reset()

    def _allocate_points(self, max_points: int) -> None:
        """The buffers sized by the point capacity: the step's points, with an NMS the
        sweep-frame x, y of every sector's points (written by the step), and on a GPU two
        pinned staging buffers for CPU points (each with the event of its last copy). Captured
        graphs read the buffers they were captured with, so they are dropped (captured again at
        their next run, compiled again with ``compile_step``), once the device no longer reads
        or writes the old buffers (their memory may go to the new ones, which the copy stream
        writes). The new graphs get a new memory pool: the old one is released with the last of
        its graphs, and the caching allocator refuses a capture into a released pool."""
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        self._graphs.clear()
        self._outputs.clear()
        self._pool = torch.cuda.graph_pool_handle() if self.graphs else None
        on = dict(device=self.device, dtype=self.point_dtype)
        self.max_points = max_points
        self.points = torch.full((max_points, 5), float("nan"), **on)
        self._point_rows = torch.arange(max_points, device=self.device).unsqueeze(1)
        self.sweep_xy = (torch.zeros(self.num_sectors, max_points, 2, **on)
                         if self.nms is not None else None)
        pinned_upload = self._copy_stream is not None
        self._pinned = ([torch.empty(max_points, 5, dtype=self.point_dtype, pin_memory=True)
                         for _ in range(2)] if pinned_upload else [])
        self._uploaded = [torch.empty(max_points, 5, **on) for _ in range(2)] if pinned_upload else []
        self._copied: List[Optional[torch.cuda.Event]] = [None, None]
        self._released: List[Optional[torch.cuda.Event]] = [None, None]
        self._slot = 0

    def _grow_to(self, count: int) -> None:
        """Room for ``count`` points: the point buffers of the next power of two at least
        ``count`` (the captured graphs dropped with the old ones). The sweep's earlier sectors
        keep their coordinates: the views of them already handed out hold the old buffer."""
        self._allocate_points(1 << (count - 1).bit_length())

    # --- the context interface of the runtime ---------------------------------------------

    def reset(self) -> None:
        """Forgets everything: the next sector starts a stream (no previous sweep)."""
        buffers = [*self.trailing[0], *self.trailing[1], *(m for maps in self.maps for m in maps)]
        if buffers:
            torch._foreach_zero_(buffers)
        self.ego_motion.zero_()
        self.parity = 0
        self.side = 0  # without an NMS: the trailing set the next sector reads
        self.sector = -1
        self.last_sector = -1

    def begin_sector(self, sector: int, ego: Optional[torch.Tensor]) -> None:
        """Prepares sector ``sector`` of the current sweep; ``ego [1, 3]`` current -> previous
        (None: no previous sweep), the sweep's: it is written at the sweep's first sector (after
        ``reset`` or ``end_sweep``) and kept for the others (no copy per sector)."""
        first_of_sweep = self.last_sector == -1
        if sector != self.last_sector + 1:
            for rows in self.trailing[self._side()]:
                rows.zero_()
            self._zero_rows(range(self.last_sector + 1, sector))
        self.sector = self.last_sector = sector
        if not first_of_sweep:
            return
        if ego is None:
            self.ego_motion.zero_()
        else:
            self.ego_motion.copy_(ego.reshape(1, 3))

    def end_sweep(self) -> None:
        """Zeros the rows of sectors that never arrived; this sweep becomes the previous one."""
        self._zero_rows(range(self.last_sector + 1, self.num_sectors))
        if self.mode == ContextMode.BIDIRECTIONAL:
            self.parity = 1 - self.parity
        if self.trailing[0]:  # both sets: the next sweep may start on either side
            torch._foreach_zero_([*self.trailing[0], *self.trailing[1]])
        self.sector = self.last_sector = -1

    def nbytes(self) -> int:
        """Bytes of the state buffers (both sweeps' maps, the trailing rows and, with an NMS,
        the sweep's point coordinates)."""
        buffers = [*self.trailing[0], *self.trailing[1], *(m for maps in self.maps for m in maps)]
        if self.sweep_xy is not None:
            buffers.append(self.sweep_xy)
        return sum(t.numel() * t.element_size() for t in buffers)

    # --- the sector ---------------------------------------------------------------------------

    def __call__(self, points: torch.Tensor) -> StaticSectorOutput:
        """Runs sector ``self.sector`` on its canonical-frame ``points [N, 5]``
        (N <= max_points)."""
        if self.nms is not None:
            raise RuntimeError("a StaticSector with an NMS runs whole sectors: run_with_nms()")
        count = self._stage(points)
        out = self._run(self.parity).step
        candidates = Detections(out.boxes.clone(), out.velocities.clone(), out.scores.clone(),
                                out.labels.clone())
        return StaticSectorOutput(candidates, out.point_labels[:count].clone(),
                                  out.pillar_stats.clone())

    def run_with_nms(self, points: torch.Tensor) -> StaticSectorUpdate:
        """Runs sector ``self.sector`` on its ``points [N, 5]`` in the sweep's lidar frame
        (N <= max_points), NMS update included; the NMS's current buffer set is then the one
        the step wrote."""
        if self.nms is None:
            raise RuntimeError("run_with_nms() needs a StaticSector built with an nms")
        count = self._stage(points, self.nms.cap_values[self.nms.next_update()])
        result = self._run(self.parity)
        self.nms.advance()
        host = HostPack(result.packed) if result.packed is not None else None
        return StaticSectorUpdate(result.candidates, result.update,
                                  result.step.point_labels[:count], result.step.pillar_stats,
                                  host, self.sweep_xy[self.sector, :count])

    def _stage(self, points: torch.Tensor, cap: int = 0) -> int:
        """Writes ``points`` and the scalar inputs (sector, NMS ``cap``, point count) into the
        step's input buffers (the latter through a NumPy view on the CPU, with one copy from
        pinned memory on a GPU); the count."""
        count = self._checked_count(points)
        self.points[:count].copy_(points)
        values = (self.sector, cap, count)
        if self._inputs_on_host is not None:  # the CPU: written through a NumPy view
            self._inputs_on_host[:] = values
        else:  # the pinned block is kept until the copy is done
            pinned = torch.from_numpy(np.array(values, dtype=np.int64)).pin_memory()
            self.inputs.copy_(pinned, non_blocking=True)
        return count

    def upload(self, points: torch.Tensor) -> torch.Tensor:
        """``points [N, 5]`` on the device in the network's point dtype. From the CPU to a GPU
        the copy goes through one of two pinned buffers on a copy stream of its own, so it runs
        while the previous sector still computes; nothing waits for the device (the host only
        waits, if at all, for the copy two sectors earlier from the same buffer)."""
        count = self._checked_count(points)
        if not self._pinned or points.device.type != "cpu":
            return points.to(self.device, self.points.dtype)
        slot = self._slot = 1 - self._slot
        if self._copied[slot] is not None:
            self._copied[slot].synchronize()
        self._pinned[slot][:count].copy_(points)
        target = self._uploaded[slot][:count]
        with torch.cuda.stream(self._copy_stream):
            if self._released[slot] is not None:  # the sector that last read this slot is done
                self._copy_stream.wait_event(self._released[slot])
            target.copy_(self._pinned[slot][:count], non_blocking=True)
            copied = self._copied[slot] = torch.cuda.Event()
            copied.record(self._copy_stream)
        torch.cuda.current_stream(self.device).wait_event(copied)
        return target

    def _checked_count(self, points: torch.Tensor) -> int:
        count = points.shape[0]
        if count > self.max_points:
            if not self.grow:
                raise ValueError(f"the sector has {count} points, more than max_points = "
                                 f"{self.max_points} of the runtime's static mode")
            self._grow_to(count)
        return count

    def commit(self) -> None:
        """Keeps this sector's last conv input rows as the next sector's trailing rows (call once
        the whole sector succeeded): without an NMS the side flips here (with one it flipped
        with the NMS update)."""
        if self.nms is None:
            self.side = 1 - self.side
        if self._uploaded:  # the sector's uploaded points may be overwritten after this
            released = self._released[self._slot] = torch.cuda.Event()
            released.record(torch.cuda.current_stream(self.device))

    def _body(self, parity: int, first: bool, side: int) -> _StepResult:
        with stage("points"):
            # rows past the sector's points hold an earlier sector's: NaN, dropped like any
            # non-finite point
            if self.nms is None:
                points = torch.where(self._point_rows < self.point_count, self.points,
                                     float("nan"))
            else:  # sweep frame -> the sector's canonical frame, the sweep-frame x, y kept
                points, xy = ops.sector_points(self.points, self.point_count, self.sector_index,
                                               self._rotations)
                self.sweep_xy.index_copy_(0, self.sector_index.reshape(1), xy[None])
                rotation = self._rotations.index_select(0, self.sector_index.reshape(1))[0]
        previous = self.maps[parity] if self.maps else []
        # with an NMS the candidates come in the sweep frame (canonical -> sweep: rotation[2:])
        frame = rotation[2:] if self.nms is not None else None
        out = SectorStepOutput.of(self._network_step(points, self.sector_index, self.ego_motion,
                                                     self.trailing[side], previous,
                                                     first_sector=first, frame=frame))
        if self.mode != ContextMode.NONE:  # every conv's rows for what follows, in one call
            with stage("store_rows"):
                current = self.maps[1 - parity] if self.maps else []
                ops.store_sector_rows_(self.trailing[1 - side], current, out.conv_inputs,
                                       self.sector_index)
        if self.nms is None:
            return _StepResult(out, None, None, None)
        with stage("nms"):
            candidates = Detections(out.boxes, out.velocities, out.scores, out.labels)
            update = self.nms.step_into(side, *candidates, self.cap)
        with stage("pack"):
            packed = (pack_bytes((*candidates, *update, out.point_labels, out.pillar_stats))
                      if self.pack_results else None)
        return _StepResult(out, candidates, update, packed)

    def _side(self) -> int:
        """The buffer set the next step reads (trailing rows, and the NMS state with an NMS)."""
        return self.nms.side if self.nms is not None else self.side

    def _run(self, parity: int) -> _StepResult:
        key = (parity, self.sector == 0, self._side())
        if not self.graphs:
            with torch.no_grad():
                return self._body(*key)
        with torch.cuda.device(self.device):  # the graph's device, whichever is current
            if key not in self._graphs:
                self._capture(key)
            self._graphs[key].replay()
        return self._outputs[key]

    def _capture(self, key: Tuple[int, bool, int]) -> None:
        """Captures the step of ``key`` = (parity, first sector, side) (warm-up on a side stream
        first). The captured run writes the current sector's rows and the other side's trailing
        rows and NMS buffer set, which the replay rewrites. The graphs share one pool: they
        never run at once, and every output a caller keeps is copied (or, in the runtime, queued
        for a copy) right after its replay, before another graph can reuse that memory."""
        stream = torch.cuda.Stream(self.device)
        stream.wait_stream(torch.cuda.current_stream(self.device))
        with torch.no_grad(), torch.cuda.stream(stream):
            for _ in range(2):
                self._body(*key)
        torch.cuda.current_stream(self.device).wait_stream(stream)
        graph = torch.cuda.CUDAGraph()
        with torch.no_grad(), torch.cuda.graph(graph, pool=self._pool):
            self._outputs[key] = self._body(*key)
        self._graphs[key] = graph

    def _zero_rows(self, sectors) -> None:
        if not self.maps:
            return
        for buffer in self.maps[1 - self.parity]:
            rows = buffer.shape[2] // self.num_sectors
            for s in sectors:
                buffer[:, :, s * rows:(s + 1) * rows] = 0
