"""The streaming runtime: sectors in, per-sector and per-sweep detections and labels out.

Usage::

    runtime = StreamingRuntime(model)          # model.config gives n and the context mode
    for sweep in stream:
        for sector, points in sweep:           # sectors in increasing order, any may be missing
            result = runtime.process_sector(points, sector, ego_pose)
        sweep_result = runtime.end_sweep()

Defined behaviour for imperfect streams:

- a sector with no points runs like any other (its canvas is empty) and keeps the state going;
- a missing sector (index jumps from j to i > j + 1): the next sector has no trailing context
  and the missing rows of this sweep's maps are zeros for the next sweep's leading edges; a
  baseline's LSTM state goes on from sector j, and its sweep memory holds nothing (reads zeros)
  for the missing sectors, in this sweep and as the next sweep's previous one;
- a dropped sweep (never fed): the previous sweep is the last one ended, warped by the ego
  motion between its pose and the new one;
- ``reset()`` forgets everything (the next sweep has no previous sweep);
- a sector with no point inside the grid runs like an empty one (its points get the labels of
  the clamped cells);
- sector indices that are not integers or do not increase within a sweep, a second pose within
  one sweep, a pose that is not a finite rigid transform, or points that are not ``[N, 5]`` raise
  ``ValueError`` before anything changes;
- a point with any non-finite value (x, y, z, intensity or time lag) is dropped from the pillars,
  so it cannot reach a feature, this sweep's maps or the next sweep's context; it still gets a
  label: that of its cell, or of the clamped cell at the origin's side when x or y is not finite;
- every call either succeeds or raises with the stream's state as it was before the call (the
  sector then counts as missing).
"""

import math
import operator
from typing import Callable, List, NamedTuple, Optional, Tuple, Union

import numpy as np
import torch

from polarstream import ops
from polarstream.data.frames import close_to, is_rigid_pose
from polarstream.data.sectors import rotate_xy, sector_angle
from polarstream.models import ContextMode, NMSMode, PanopticFusion, PolarStreamModel
from polarstream.models.registry import memory_state
from polarstream.models.geometry import grid_at_stride
from polarstream.models.postprocess import (BoundedSweepDetections, Detections,
                                            PanopticFusionTable, SweepDetections,
                                            decode_detections, panoptic_ids)
from polarstream.streaming.context import StreamContext
from polarstream.streaming.host_copy import HostPack
from polarstream.streaming.rollback import StateSnapshot
from polarstream.streaming.static_sector import StaticSector
from polarstream.streaming.timing import SWEEP_PERIOD_MS, SectorTiming, StageTimer

MAX_INSTANCES = 999  # panoptic instance ids are 1..999
AUTO_MAX_POINTS = "auto"  # max_points of a static mode that sizes its buffers itself
INITIAL_MAX_POINTS = 1 << 14  # its first capacity (the first sector grows it as it needs)


class SectorResult(NamedTuple):
    """Outputs of one sector (CPU tensors, sweep frame).

    added: boxes kept by the stateful NMS from this sector, with ``added_ids [A]``;
    removed_ids [R]: ids of earlier boxes this sector removed; labels [N] int64 in 1..16 for the
    sector's points in input order; timing: per-stage milliseconds.
    """

    sector: int
    added: Detections
    added_ids: torch.Tensor
    removed_ids: torch.Tensor
    labels: torch.Tensor
    timing: SectorTiming


class SweepResult(NamedTuple):
    """Outputs of one sweep (CPU tensors, sweep frame).

    detections: the kept boxes in rank order, ``box_ids [K]`` their stable ids; point_indices [M]:
    rows (ascending) of the key-frame points delivered; labels [M] in 1..16; panoptic [M] =
    label * 1000 + instance; sectors: the sector indices that arrived; timings: one per sector;
    ego_motion: [1, 3] (dx, dy, dyaw) to the previous sweep's frame (None for a stream's first);
    dropped: (pillars, points) of the sweep dropped for lack of pillar capacity
    (``PillarConfig.max_pillars``), counted on the device and read here.
    """

    detections: Detections
    box_ids: torch.Tensor
    point_indices: torch.Tensor
    labels: torch.Tensor
    panoptic: torch.Tensor
    sectors: List[int]
    timings: List[SectorTiming]
    ego_motion: Optional[torch.Tensor]
    dropped: Tuple[int, int] = (0, 0)


def _rows_tensor(rows: Union[torch.Tensor, range]) -> torch.Tensor:
    """``[N]`` int64 rows of a sector's points from a tensor or a ``range`` of them."""
    return torch.arange(rows.start, rows.stop) if isinstance(rows, range) else rows


class _SectorPoints(NamedTuple):
    """A sector's key-frame points: rows, labels, x and y, panoptic ids (stateful fusion). With
    deferred results the labels come from the sector's ``pending`` result (its host copy) and,
    with a ``keyframe`` mask, rows, labels and xy are those of all the sector's points (None:
    every point is a key-frame point). The default rows (consecutive over the sectors fed) are
    a ``range``, made a tensor only when the sweep ends."""

    indices: Union[torch.Tensor, range]
    labels: Optional[torch.Tensor]
    xy: torch.Tensor
    panoptic: Optional[torch.Tensor]
    keyframe: Optional[torch.Tensor] = None
    pending: Optional["PendingSectorResult"] = None

    def nbytes(self) -> int:
        """Bytes it holds: its tensors and its pending result's host copy; with deferred results
        ``xy`` are rows of the static mode's sweep buffer, counted with the context."""
        own = (self.indices if isinstance(self.indices, torch.Tensor) else None, self.labels,
               self.panoptic, self.keyframe, self.xy if self.pending is None else None)
        pending = 0 if self.pending is None else self.pending.nbytes()
        return pending + sum(t.numel() * t.element_size() for t in own if t is not None)

    def keyframe_indices(self) -> torch.Tensor:
        rows = _rows_tensor(self.indices)
        return rows if self.keyframe is None else rows[self.keyframe]

    def keyframe_labels(self) -> torch.Tensor:
        labels = self.labels if self.pending is None else self.pending.point_labels()
        return labels if self.keyframe is None else labels[self.keyframe]

    def keyframe_xy(self) -> torch.Tensor:
        return self.xy if self.keyframe is None else self.xy[self.keyframe.to(self.xy.device)]


class PendingSectorResult:
    """A :class:`SectorResult` of the static mode that is read only when one of its fields is
    asked for; ``sector`` is known at once. On a GPU its fixed-size tensors (candidates, the NMS
    update with its counts, the point labels, the pillar stats) are packed into one buffer of
    bytes inside the step and start copying to pinned host memory as soon as the sector is
    queued (``host``, a :class:`~polarstream.streaming.host_copy.HostPack`, behind the step on
    the same stream), so the first access waits for one event and then only slices on the host;
    nothing blocks before that (the packed labels are those of all ``max_points`` rows; the
    first ``labels.shape[0]`` are the sector's). On the CPU (``host`` None) it holds the step's
    own tensors. The runtime's ``end_sweep`` reads the labels and stats from the same host copy
    (:meth:`point_labels`, :meth:`pillar_stats`)."""

    _FIELDS = ("added", "added_ids", "removed_ids", "labels", "timing")

    def __init__(self, sector: int, candidates: Detections, update, labels: torch.Tensor,
                 stats: torch.Tensor, timing: Callable[[], SectorTiming],
                 host: Optional[HostPack] = None):
        self.sector = sector
        self._tensors: Optional[tuple] = None if host is not None else (*candidates, *update,
                                                                         labels, stats)
        self._num_candidates = len(candidates)
        self._num_points = labels.shape[0]
        self._timing = timing
        self._packed = host
        self._copied: Optional[torch.cuda.Event] = None
        if host is not None and labels.is_cuda:
            self._copied = torch.cuda.Event()
            self._copied.record(torch.cuda.current_stream(labels.device))
        self._host: Optional[tuple] = None
        self._result: Optional[SectorResult] = None

    def _host_tensors(self) -> tuple:
        """Every tensor of the sector on the host (waits for the copy once); the labels are
        those of the sector's points (the step's buffer holds ``max_points``)."""
        if self._host is None:
            if self._packed is not None:
                if self._copied is not None:
                    self._copied.synchronize()
                *head, labels, stats = self._packed.unpack()
                self._host = (*head, labels[:self._num_points], stats)
            else:  # the CPU's own tensors
                self._host = self._tensors
            self._tensors = self._packed = None
        return self._host

    def point_labels(self) -> torch.Tensor:
        """``[N]`` int64 labels of the sector's points, on the host."""
        return self._host_tensors()[-2]

    def pillar_stats(self) -> torch.Tensor:
        """``[4]`` int64 pillar stats of the sector (SectorStepOutput), on the host."""
        return self._host_tensors()[-1]

    def nbytes(self) -> int:
        """Bytes this result holds (its host copy, or the tensors it is made of)."""
        if self._host is None and self._packed is not None:
            return self._packed.nbytes()
        tensors = self._host if self._host is not None else self._tensors
        return sum(t.numel() * t.element_size() for t in tensors)

    def result(self) -> SectorResult:
        """The plain :class:`SectorResult` (CPU tensors)."""
        if self._result is None:
            host, k = self._host_tensors(), self._num_candidates
            added, added_ids, removed_ids, counts = host[k:k + 4]
            _, removed, num_added = counts.tolist()
            index = added[:num_added]
            self._result = SectorResult(
                self.sector, Detections(*(t.index_select(0, index) for t in host[:k])),
                added_ids[:num_added], removed_ids[:removed], self.point_labels(), self._timing())
        return self._result

    def __getattr__(self, name: str):
        if name in PendingSectorResult._FIELDS:
            return getattr(self.result(), name)
        raise AttributeError(name)


def ego_motion(previous_pose: np.ndarray, pose: np.ndarray) -> torch.Tensor:
    """``[1, 3]`` float64 (dx, dy, dyaw) of ``p_prev = R(dyaw) p_cur + (dx, dy)`` from two
    4x4 poses (world_from_lidar) of the previous and the current sweep."""
    prev_from_cur = np.linalg.solve(previous_pose, pose)
    yaw = math.atan2(prev_from_cur[1, 0], prev_from_cur[0, 0])
    return torch.tensor([[prev_from_cur[0, 3], prev_from_cur[1, 3], yaw]], dtype=torch.float64)


class StreamingRuntime:
    """Runs a :class:`PolarStreamModel` (in eval mode) on one lidar's stream of sectors.

    Owns all state: the context padding (:class:`StreamContext`), a baseline's memory state
    (the LSTM state of Han et al., reset every sweep, or STROBE's maps of this and the previous
    sweep), the sweep's stateful NMS, the previous sweep's pose and the sweep's per-point
    outputs. All of it is bounded by two sweeps. ``sweep_period_ms`` (one revolution of the
    lidar) sets each sector's capture time in its :class:`SectorTiming`.

    ``max_points``: the static mode (:mod:`polarstream.streaming.static_sector`). The network runs
    as one step over fixed buffers for sectors of at most that many points (more raise
    ``ValueError`` before anything changes), captured in CUDA graphs on a GPU; its boxes and
    labels are the staged mode's (floats up to rounding). ``max_points="auto"`` sizes the buffers
    itself: at the first sector and whenever a sector has more points than they hold, they grow
    to the next power of two and the step is captured again (that sector takes the capture
    time, and with ``compile_step`` the compile time too). Its timing reports the whole network as
    the backbone stage (pillarization is then the rotation into the canonical frame, heads 0).
    Not for a streaming baseline's memory. ``graphs`` (static mode; default: on CUDA) captures the
    step in CUDA graphs; off, the same kernels run eagerly (e.g. to profile them one by one).
    ``compile_step`` (static mode) compiles the step's network with ``torch.compile`` (Inductor
    fuses its elementwise operators into few kernels) before the graphs are captured; the first
    sectors then take the compile time (about a minute for the small network on a CPU).
    """

    def __init__(self, model: PolarStreamModel, device: Optional[torch.device] = None,
                 sweep_period_ms: float = SWEEP_PERIOD_MS,
                 max_points: Optional[Union[int, str]] = None,
                 graphs: Optional[bool] = None, compile_step: bool = False):
        config = model.config
        self.model = model.eval()
        self.config = config
        self.device = torch.device(device) if device is not None else next(model.parameters()).device
        # Points stay in float32 when the network runs in bf16 / fp16 (the inference form's
        # point_dtype): rounding coordinates to 8 bits of mantissa would move points to other pillars.
        self.dtype = getattr(model, "point_dtype", next(model.parameters()).dtype)
        self.num_sectors = config.num_sectors
        self.sector_grid = config.sector_grid
        self.head_grid = grid_at_stride(self.sector_grid, config.head_stride)
        self.static: Optional[StaticSector] = None
        if (graphs is not None or compile_step) and max_points is None:
            raise ValueError("graphs and compile_step apply to the static mode only: give "
                             "max_points too")
        # Deferred results: the static mode with an NMS that keeps its state on the device, run
        # inside the step.
        self.deferred = (max_points is not None
                         and config.postprocess.nms_mode in (NMSMode.UNION, NMSMode.FIXED)
                         and config.postprocess.panoptic_fusion != PanopticFusion.STATEFUL)
        self.detections = (BoundedSweepDetections(config.postprocess, config.num_sectors,
                                                  getattr(model, "output_dtype", self.dtype),
                                                  self.device)
                           if self.deferred else SweepDetections(config.postprocess))
        if isinstance(max_points, str) and max_points != AUTO_MAX_POINTS:
            raise ValueError(f"max_points must be a positive integer or {AUTO_MAX_POINTS!r}, got "
                             f"{max_points!r}")
        if max_points is not None:
            grow = max_points == AUTO_MAX_POINTS
            self.static = StaticSector(self.model, INITIAL_MAX_POINTS if grow else max_points,
                                       self.device, graphs,
                                       self.detections.nms if self.deferred else None,
                                       compile_step, grow)
            self.context = self.static
        elif config.grid.polar:
            self.context = StreamContext(config.context, config.grid, config.num_sectors,
                                         model.backbone.conv_strides)
        else:
            self.context = StreamContext(ContextMode.NONE, config.grid, config.num_sectors, ())
        self.memory = memory_state(config)
        self.fusion_table = PanopticFusionTable.from_devkit()
        self.timer = StageTimer(self.device, config.num_sectors, sweep_period_ms)
        self.reset()

    def reset(self) -> None:
        """Forgets the stream: context, memory, previous pose, and the current sweep."""
        self.context.reset()
        if self.memory is not None:
            self.memory.reset()
        self.previous_pose: Optional[np.ndarray] = None
        self._begin_sweep()

    def _begin_sweep(self) -> None:
        self.detections.reset()
        self.pose: Optional[np.ndarray] = None
        self.ego: Optional[torch.Tensor] = None
        self.last_sector = -1
        self.next_index = 0
        self.sector_points: List[_SectorPoints] = []
        self.sectors: List[int] = []
        self.timings: List[SectorTiming] = []
        # per sector: a tensor, or (deferred results) a function that reads it from the host copy
        self.pillar_stats: List = []
        self.stateful_instances = {}

    def _check_sector(self, points, sector, pose: np.ndarray) -> int:
        try:
            sector = operator.index(sector)
        except TypeError:
            raise ValueError(f"sector must be an integer, got {sector!r}") from None
        if not 0 <= sector < self.num_sectors:
            raise ValueError(f"sector {sector} is outside [0, {self.num_sectors})")
        if sector <= self.last_sector:
            raise ValueError(f"sector {sector} arrived after sector {self.last_sector} of the "
                             "same sweep; sectors must increase within a sweep (call end_sweep())")
        if points.dim() != 2 or points.shape[1] != 5:
            raise ValueError(f"points must be [N, 5] (x, y, z, intensity, time_lag), got "
                             f"{tuple(points.shape)}")
        if self.pose is not None and pose.shape == (4, 4) and (
                pose.tobytes() == self.pose.tobytes() or close_to(pose, self.pose, 1e-6)):
            return sector  # the sweep's pose, checked at its first sector
        if not is_rigid_pose(pose):
            raise ValueError("ego_pose must be a finite 4x4 world_from_lidar rigid transform "
                             "(orthonormal rotation, last row 0 0 0 1)")
        if self.pose is not None:
            raise ValueError("all sectors of a sweep must share the sweep's ego pose (the frame "
                             "of its points)")
        return sector

    @torch.no_grad()
    def process_sector(self, points, sector: int, ego_pose, indices=None,
                       keyframe=None) -> SectorResult:
        """Runs one sector.

        In the static mode with union or fixed NMS (and no stateful panoptic fusion) the result
        is a :class:`PendingSectorResult`: the same fields, read from the device when first
        asked for, so that streaming sectors never waits on the host.

        points [N, 5]: x, y, z, intensity, time_lag in the sweep's lidar frame (numpy or torch);
        ego_pose [4, 4]: world_from_lidar of that frame; indices [N]: rows of the points in the
        sweep's cloud (default: consecutive over the sectors fed); keyframe [N] bool: points that
        get labels in the sweep result (default: all). On any error the stream's state is left as
        it was before the call.
        """
        points = torch.as_tensor(points)
        pose = np.asarray(ego_pose, dtype=np.float64)
        sector = self._check_sector(points, sector, pose)
        snapshot = StateSnapshot(self, self.context, self.memory, self.detections,
                                 self.detections.nms)
        try:
            return self._run_sector(points, sector, pose, indices, keyframe)
        except BaseException:
            snapshot.restore()
            raise

    def _run_sector(self, points: torch.Tensor, sector: int, pose: np.ndarray, indices,
                    keyframe) -> SectorResult:
        n = points.shape[0]
        indices = (range(self.next_index, self.next_index + n) if indices is None
                   else torch.as_tensor(indices, dtype=torch.long).reshape(-1))
        keyframe = (None if keyframe is None
                    else torch.as_tensor(keyframe, dtype=torch.bool).reshape(-1))
        if len(indices) != n or (keyframe is not None and keyframe.shape[0] != n):
            raise ValueError("indices and keyframe must have one entry per point")
        if self.pose is None:
            self.pose = pose
            if self.previous_pose is not None:
                self.ego = ego_motion(self.previous_pose, pose).to(self.device)
        self.timer.start()
        if self.deferred:
            return self._run_deferred_sector(points, sector, indices, keyframe)
        rows = indices if keyframe is None else _rows_tensor(indices)[keyframe]
        if keyframe is None:
            keyframe = torch.ones(n, dtype=torch.bool)
        angle = sector_angle(sector, self.num_sectors)
        points = points.to(self.device, self.dtype)
        canonical = torch.cat((rotate_xy(points[:, :2], -angle), points[:, 2:]), 1)
        if self.static is None:
            candidates, labels, stats = self._staged_network(canonical, sector)
        else:
            candidates, labels, stats = self._static_network(canonical, sector)
            keep = candidates.scores > self.config.postprocess.score_threshold
            candidates = Detections(*(t[keep] for t in candidates))
        update = self.detections.update(candidates.rotated(angle))
        key = keyframe.to(self.device)
        panoptic = None
        if self.config.postprocess.panoptic_fusion == PanopticFusion.STATEFUL:
            panoptic = self._stateful_panoptic(points[key, :2], labels[key])
        result_labels = labels.cpu()
        added = Detections(*(t.cpu() for t in update.added))
        self.timer.mark()
        timing = self.timer.finish()
        self.sector_points.append(_SectorPoints(rows, result_labels[keyframe], points[key, :2],
                                                panoptic))
        self.sectors.append(sector)
        self.timings.append(timing)
        if stats is not None:
            self.pillar_stats.append(stats)
        self.context.commit()  # the sector succeeded: its context state is kept
        self.last_sector = sector
        self.next_index += n
        return SectorResult(sector, added, update.added_ids.cpu(), update.removed_ids.cpu(),
                            result_labels, timing)

    def _run_deferred_sector(self, points: torch.Tensor, sector: int,
                             indices: Union[torch.Tensor, range],
                             keyframe: Optional[torch.Tensor]) -> PendingSectorResult:
        """The static mode's sector with nothing read back: pinned upload, the step with its
        rotations and the bounded NMS (a graph replay on a GPU), and a result resolved when
        asked for. Its time is reported as the backbone's; the other stages' are 0."""
        points = self.static.upload(points)
        self.timer.mark()
        self.context.begin_sector(sector, self.ego)
        candidates, update, labels, stats, host, xy = self.static.run_with_nms(points)
        self.timer.mark()
        self.timer.skip(2)  # the heads and the postprocess ran inside the step
        timing = self.timer.finish_later()
        pending = PendingSectorResult(sector, candidates, update, labels, stats, timing, host)
        self.sector_points.append(_SectorPoints(indices, None, xy, None, keyframe, pending))
        self.sectors.append(sector)
        self.timings.append(timing)
        self.pillar_stats.append(pending.pillar_stats)
        self.context.commit()
        self.last_sector = sector
        self.next_index += points.shape[0]
        return pending

    def _staged_network(self, canonical: torch.Tensor, sector: int):
        """(candidates above the score threshold, point labels [N], pillar stats or None) of the
        network run stage by stage, the context padding from ``StreamContext``."""
        pillars = self.model.pillarize(canonical)
        stats = getattr(pillars.index, "stats", None)  # only the bounded index counts drops
        self.timer.mark()
        self.context.begin_sector(sector, self.ego)
        if self.memory is None:
            features = self.model.backbone(pillars.canvas, self.context)
        else:
            self.memory.begin_sector(sector, self.ego)
            features = self.model.backbone(pillars.canvas, self.context, self.memory)
        self.timer.mark()
        maps, seg_logits = self.model.heads(features, pillars.canvas)
        self.timer.mark()
        candidates = decode_detections(maps, self.head_grid, self.config.postprocess,
                                       self.config.detection.rotation_invariant)[0]
        labels = ops.point_labels(canonical, pillars.index, seg_logits, self.sector_grid)
        return candidates, labels, stats

    def _static_network(self, canonical: torch.Tensor, sector: int):
        """The same from the static mode's one step (a CUDA graph replay on a GPU): its time is
        reported as the backbone's, the pillarization's and the heads' are 0."""
        self.timer.mark()
        self.context.begin_sector(sector, self.ego)
        out = self.static(canonical)
        self.timer.mark()
        self.timer.skip(1)  # the heads ran inside the step
        return out.candidates, out.labels, out.pillar_stats

    def _stateful_panoptic(self, xy: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """Instance ids from the boxes kept so far; a box keeps its instance for the sweep."""
        kept, ids = self.detections.kept(), self.detections.kept_ids().tolist()
        for box_id in ids:
            if box_id not in self.stateful_instances and len(self.stateful_instances) < MAX_INSTANCES:
                self.stateful_instances[box_id] = len(self.stateful_instances) + 1
        instance = torch.tensor([self.stateful_instances.get(i, 0) for i in ids],
                                dtype=torch.long, device=kept.boxes.device)
        usable = instance > 0
        return panoptic_ids(xy, labels, kept.select(usable.nonzero().flatten()),
                            instance[usable], self.fusion_table,
                            self.config.postprocess.panoptic_score).cpu()

    def _dropped(self) -> Tuple[int, int]:
        if not self.pillar_stats:
            return (0, 0)
        stats = [s() if callable(s) else s for s in self.pillar_stats]
        pillars, points = torch.stack(stats).sum(0)[2:].tolist()
        return (pillars, points)

    def state_nbytes(self) -> int:
        """Bytes of tensors held between calls: context, memory, NMS state and the sweep's point
        outputs (with deferred results, the host copies they are read from)."""
        memory = 0 if self.memory is None else self.memory.nbytes()
        return (self.context.nbytes() + memory + self.detections.nbytes()
                + sum(p.nbytes() for p in self.sector_points))

    @torch.no_grad()
    def end_sweep(self) -> SweepResult:
        """Finishes the sweep: its boxes and the key-frame points' labels and panoptic ids."""
        if not self.sectors:
            raise RuntimeError("end_sweep() without any sector: a dropped sweep is simply not fed")
        kept = self.detections.kept()
        box_ids = self.detections.kept_ids()
        indices = torch.cat([p.keyframe_indices() for p in self.sector_points])
        labels = torch.cat([p.keyframe_labels() for p in self.sector_points])
        if self.config.postprocess.panoptic_fusion == PanopticFusion.STATEFUL:
            panoptic = torch.cat([p.panoptic for p in self.sector_points])
        else:
            xy = torch.cat([p.keyframe_xy() for p in self.sector_points])
            score_ok = kept.scores > self.config.postprocess.panoptic_score
            usable = score_ok.nonzero().flatten()[:MAX_INSTANCES]
            instance = torch.arange(1, usable.shape[0] + 1, device=kept.boxes.device)
            panoptic = panoptic_ids(xy, labels.to(xy.device), kept.select(usable), instance,
                                    self.fusion_table, self.config.postprocess.panoptic_score).cpu()
        # the default rows ascend over the sweep: a sort (and three gathers) only when they do not
        if indices.numel() > 1 and not bool((indices[1:] > indices[:-1]).all()):
            order = torch.argsort(indices)
            indices, labels, panoptic = indices[order], labels[order], panoptic[order]
        result = SweepResult(Detections(*(t.cpu() for t in kept)), box_ids.cpu(), indices,
                             labels, panoptic, list(self.sectors),
                             [t if isinstance(t, SectorTiming) else t() for t in self.timings],
                             None if self.ego is None else self.ego.cpu(), self._dropped())
        self.context.end_sweep()
        if self.memory is not None:
            self.memory.end_sweep()
        self.previous_pose = self.pose
        self._begin_sweep()
        return result
