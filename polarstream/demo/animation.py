"""Bird's-eye views of one streamed sweep: a GIF of its sectors arriving and a PNG of the result.

Everything is in the sweep's LIDAR_TOP frame (metres, seen from above). Points are coloured by
their 16-class label with the devkit's class colours; a box takes the colour of the segmentation
class of the same name (every detection class is one).
"""

import math
from typing import List, NamedTuple, Optional, Sequence

import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch, Wedge  # noqa: E402
from PIL import Image  # noqa: E402

from polarstream.data.classes import (DETECTION_CLASSES, category_mapper, seg_class_colors,  # noqa: E402
                                      seg_class_names)
from polarstream.data.sectors import THETA_MIN, sector_width  # noqa: E402

BACKGROUND = '#f2f2f2'
POINT_SIZE = 0.7


class Palette(NamedTuple):
    """names [17] of the challenge classes (0 = ignore), point_colors [17, 3] and box_colors
    [10, 3] (detection class order) as RGB floats in [0, 1]."""

    names: List[str]
    point_colors: np.ndarray
    box_colors: np.ndarray


def devkit_palette() -> Palette:
    mapper = category_mapper()
    names = seg_class_names(mapper)
    colors = seg_class_colors(mapper) / 255.0
    index = {name: i for i, name in names.items()}
    return Palette([names[i] for i in range(len(names))], colors,
                   np.stack([colors[index[name]] for name in DETECTION_CLASSES]))


class SectorFrame(NamedTuple):
    """What one sector added to the sweep.

    indices [K]: rows of the sector's key-frame points in the cloud, xy [K, 2] and labels [K]
    (1..16) their positions and predicted classes; boxes [A, 7], box_labels [A], box_scores [A],
    box_ids [A]: the boxes the stateful NMS kept from the sector; removed_ids [R]: earlier boxes it
    removed; runtime_ms / end_to_end_ms: its latency.
    """

    sector: int
    indices: np.ndarray
    xy: np.ndarray
    labels: np.ndarray
    boxes: np.ndarray
    box_labels: np.ndarray
    box_scores: np.ndarray
    box_ids: np.ndarray
    removed_ids: np.ndarray
    runtime_ms: float
    end_to_end_ms: float


class SweepPrediction(NamedTuple):
    """The finished sweep: labels [M] of its M key-frame points (cloud order) and the boxes kept
    at its end (boxes [K, 7], box_labels [K], box_scores [K], box_ids [K], ascending ids)."""

    labels: np.ndarray
    boxes: np.ndarray
    box_labels: np.ndarray
    box_scores: np.ndarray
    box_ids: np.ndarray


class SweepRecorder:
    """An ``on_sector`` callback (``polarstream.streaming.dataset_stream.stream_cloud``) that keeps a
    :class:`SectorFrame` per sector of one sweep of ``cloud [N, 5]`` (its first
    ``num_keyframe`` rows are the key frame's points)."""

    def __init__(self, cloud: np.ndarray, num_keyframe: int):
        self.cloud = np.asarray(cloud)
        self.num_keyframe = num_keyframe
        self.frames: List[SectorFrame] = []

    def __call__(self, indices: np.ndarray, result) -> None:
        keyframe = indices < self.num_keyframe
        added = result.added
        self.frames.append(SectorFrame(
            result.sector, indices[keyframe], self.cloud[indices[keyframe], :2],
            result.labels.numpy()[keyframe], added.boxes.double().numpy(), added.labels.numpy(),
            added.scores.double().numpy(), result.added_ids.numpy(), result.removed_ids.numpy(),
            result.timing.runtime, result.timing.end_to_end))

    def prediction(self) -> SweepPrediction:
        """The sweep's result rebuilt from its sectors: every box added and never removed, and
        the labels of every key-frame point (0 for points of sectors that never arrived)."""
        labels = np.zeros(self.num_keyframe, dtype=np.int64)
        boxes = {}
        for frame in self.frames:
            labels[frame.indices] = frame.labels
            for k, box_id in enumerate(frame.box_ids.tolist()):
                boxes[box_id] = (frame.boxes[k], frame.box_labels[k], frame.box_scores[k])
            for box_id in frame.removed_ids.tolist():
                boxes.pop(box_id, None)
        ids = sorted(boxes)
        return SweepPrediction(labels, np.array([boxes[i][0] for i in ids]).reshape(-1, 7),
                               np.array([boxes[i][1] for i in ids], dtype=np.int64),
                               np.array([boxes[i][2] for i in ids], dtype=np.float64),
                               np.array(ids, dtype=np.int64))


def box_outline(box: Sequence[float]) -> np.ndarray:
    """BEV outline ``[7, 2]`` of a box (x, y, z, l, w, h, yaw): the closed footprint (5 points),
    then the heading tick from the centre to the middle of the front edge."""
    x, y, _, length, width, _, yaw = (float(v) for v in box[:7])
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[length, width], [length, -width], [-length, -width], [-length, width],
                      [length, width], [0.0, 0.0], [length, 0.0]]) / 2
    return np.column_stack([x + c * local[:, 0] - s * local[:, 1],
                            y + s * local[:, 0] + c * local[:, 1]])


def _draw_box(ax, box, color) -> list:
    outline = box_outline(box)
    footprint, = ax.plot(outline[:5, 0], outline[:5, 1], color=color, linewidth=1.3)
    tick, = ax.plot(outline[5:, 0], outline[5:, 1], color=color, linewidth=1.3)
    return [footprint, tick]


def grid_reach(grid) -> float:
    """Metres from the sensor that a pillar grid reaches along x and y (the drawings' extent):
    the outer range of a ``PolarGrid``, the largest ``|x|`` or ``|y|`` bound of a
    ``CartesianGrid``."""
    if grid.polar:
        return float(grid.range_bounds[1])
    return float(max(abs(bound) for bound in grid.x_bounds + grid.y_bounds))


def _bev_axes(ax, extent: float) -> None:
    ax.set_facecolor(BACKGROUND)
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_aspect('equal')
    ax.set_xlabel('x (m, LIDAR_TOP)')
    ax.set_ylabel('y (m)')


def _class_legend(fig, palette: Palette, extra=()) -> None:
    handles = [Patch(color=palette.point_colors[i], label=palette.names[i])
               for i in range(1, len(palette.names))]
    fig.legend(handles=handles + list(extra), loc='center right', fontsize=7, frameon=False)


def _rgb(fig) -> Image.Image:
    fig.canvas.draw()
    return Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())


def sector_wedge(sector: int, num_sectors: int, radius: float) -> Wedge:
    """The azimuth band of ``sector`` (DESIGN.md §1) as a highlighted wedge."""
    start = THETA_MIN + sector * sector_width(num_sectors)
    end = start + sector_width(num_sectors)
    return Wedge((0.0, 0.0), radius, math.degrees(start), math.degrees(end), facecolor='#ffe066',
                 alpha=0.35, edgecolor='#b08800', linewidth=1.0, zorder=0)


def write_sweep_gif(frames: Sequence[SectorFrame], num_sectors: int, radius: float, path: str,
                    title: str, palette: Optional[Palette] = None, min_score: float = 0.3,
                    frame_ms: int = 700, last_frame_ms: int = 2500, dpi: int = 80) -> str:
    """One GIF frame per sector as it arrives: the points so far by predicted class, the boxes
    kept so far with score >= ``min_score`` (boxes the stateful NMS removes disappear), the
    arriving sector's wedge, and the sector's latency in the title."""
    if not frames:
        raise ValueError('no sector to animate')
    palette = palette or devkit_palette()
    fig, ax = plt.subplots(figsize=(8.6, 6.6), dpi=dpi)
    fig.subplots_adjust(left=0.09, right=0.78, top=0.88, bottom=0.08)
    _bev_axes(ax, radius)
    _class_legend(fig, palette)
    fig.suptitle(title, fontsize=9)
    drawn, wedge, images = {}, None, []
    for frame in frames:
        ax.scatter(frame.xy[:, 0], frame.xy[:, 1], s=POINT_SIZE, linewidths=0,
                   c=palette.point_colors[frame.labels], zorder=1)
        for box_id in frame.removed_ids.tolist():
            for artist in drawn.pop(box_id, []):
                artist.remove()
        for box, label, score, box_id in zip(frame.boxes, frame.box_labels, frame.box_scores,
                                             frame.box_ids.tolist()):
            if score >= min_score:
                drawn[box_id] = _draw_box(ax, box, palette.box_colors[label])
        if wedge is not None:
            wedge.remove()
        wedge = ax.add_patch(sector_wedge(frame.sector, num_sectors, radius))
        ax.set_title(f'sector {frame.sector + 1}/{num_sectors}: {frame.runtime_ms:.1f} ms runtime, '
                     f'{frame.end_to_end_ms:.1f} ms end to end; {len(drawn)} boxes with score '
                     f'>= {min_score:g}', fontsize=8)
        images.append(_rgb(fig))
    plt.close(fig)
    shared = images[-1].quantize(colors=96, method=Image.Quantize.MEDIANCUT)
    frames_p = [image.quantize(palette=shared, dither=Image.Dither.NONE) for image in images]
    durations = [frame_ms] * (len(frames_p) - 1) + [last_frame_ms]
    frames_p[0].save(path, save_all=True, append_images=frames_p[1:], duration=durations, loop=0,
                     optimize=True)
    return path


class SweepTruth(NamedTuple):
    """Ground truth of the sweep: labels [K] (1..16, 0 = ignore) of the key-frame points or None,
    and the boxes [G, 7] / box_labels [G] with at least one point."""

    labels: Optional[np.ndarray]
    boxes: np.ndarray
    box_labels: np.ndarray


def write_sweep_png(xy: np.ndarray, prediction: SweepPrediction, truth: Optional[SweepTruth],
                    radius: float, path: str, title: str, palette: Optional[Palette] = None,
                    min_score: float = 0.3, dpi: int = 90) -> str:
    """The finished sweep of key-frame points ``xy [M, 2]``: predicted classes and boxes
    (score >= ``min_score``) beside the ground-truth classes and boxes, or alone when ``truth``
    is None (a sweep without annotations)."""
    palette = palette or devkit_palette()
    panels = 1 if truth is None else 2
    fig, axes = plt.subplots(1, panels, figsize=(1.1 + 6.7 * panels, 6.8), dpi=dpi, squeeze=False)
    fig.subplots_adjust(left=0.05, right=1 - 1.75 / (1.1 + 6.7 * panels), top=0.88, bottom=0.08,
                        wspace=0.15)
    for ax in axes[0]:
        _bev_axes(ax, radius)
    pred_ax = axes[0, 0]
    pred_ax.scatter(xy[:, 0], xy[:, 1], s=POINT_SIZE, linewidths=0,
                    c=palette.point_colors[prediction.labels])
    shown = np.flatnonzero(prediction.box_scores >= min_score)
    for k in shown:
        _draw_box(pred_ax, prediction.boxes[k], palette.box_colors[prediction.box_labels[k]])
    pred_ax.set_title(f'prediction: point classes, {len(shown)} boxes with score >= {min_score:g}',
                      fontsize=9)
    if truth is not None:
        true_ax = axes[0, 1]
        truth_colors = (palette.point_colors[truth.labels] if truth.labels is not None
                        else np.full((len(xy), 3), 0.5))
        true_ax.scatter(xy[:, 0], xy[:, 1], s=POINT_SIZE, linewidths=0, c=truth_colors)
        for box, label in zip(truth.boxes, truth.box_labels):
            _draw_box(true_ax, box, palette.box_colors[label])
        true_ax.set_title(f'ground truth: point classes, {len(truth.boxes)} boxes with points',
                          fontsize=9)
    box_key = Line2D([], [], color='black', linewidth=1.3, label='box (class colour)\nand heading')
    _class_legend(fig, palette, [box_key])
    fig.suptitle(title, fontsize=10)
    fig.savefig(path)
    plt.close(fig)
    return path
