"""Streaming a folder of lidar sweeps (no nuScenes tables) through the runtime, as a deployment
receives them: every sweep in time order, accumulated with its earlier sweeps as the network was
trained, sliced into sectors by azimuth, streamed; per sweep its boxes (JSON) and the labels of
its own points (npz) are written. Formats, units and frames: :mod:`polarstream.data.point_files`.
"""

import json
import os
from functools import partial
from typing import Iterator, NamedTuple, Optional

import numpy as np

from polarstream.data.classes import DETECTION_CLASSES
from polarstream.data.point_files import (folder_layout, folder_sweep_records, read_point_file,
                                          read_poses, sweep_files)
from polarstream.data.sweeps import accumulate
from polarstream.streaming.dataset_stream import SectorCallback, stream_cloud
from polarstream.streaming.runtime import StreamingRuntime, SweepResult


class FolderSweep(NamedTuple):
    """One sweep of a folder: ``name`` (its file's stem), ``points [N, 5]`` float32 (x, y, z,
    intensity, time_lag) accumulated over it and up to nsweeps - 1 earlier sweeps in its frame
    (its own ``num_own`` points first, in file order) and its ``pose [4, 4]`` world_from_lidar."""

    name: str
    points: np.ndarray
    num_own: int
    pose: np.ndarray


def folder_sweeps(folder: str, poses: Optional[str] = None, layout: str = "auto",
                  nsweeps: int = 10, sweep_period: float = 0.05,
                  min_distance: float = 1.0) -> Iterator[FolderSweep]:
    """The sweeps of ``folder`` in name order (``poses``: a poses file, None for a static sensor;
    ``sweep_period``: seconds between sweeps, for the time lags; ``min_distance``: earlier
    sweeps' points within it of their sensor, in x and y, are dropped, as in training)."""
    if nsweeps < 1 or not sweep_period > 0:
        raise ValueError("nsweeps must be >= 1 and sweep_period > 0")
    files = sweep_files(folder)
    world_from_lidar = read_poses(poses, len(files))
    loader = partial(read_point_file, layout=folder_layout(files, layout))
    for index, path in enumerate(files):
        records = folder_sweep_records(files, world_from_lidar, index, nsweeps, sweep_period)
        points, sizes = accumulate("", records, np.eye(4), 0.0, min_distance, loader=loader)
        name = os.path.basename(path).split(".")[0]
        yield FolderSweep(name, points, int(sizes[0]), world_from_lidar[index])


def sweep_boxes_json(name: str, pose: np.ndarray, result: SweepResult) -> dict:
    """The kept boxes of a sweep in its lidar frame: centre (m), size (l, w, h in m), yaw (rad,
    from x towards y), velocity (m/s, x and y), score and class name."""
    found = result.detections
    boxes = found.boxes.double().numpy()
    velocities = found.velocities.double().numpy()
    return {"sweep": name, "world_from_lidar": pose.tolist(), "boxes": [
        {"id": int(i), "centre": b[:3].tolist(), "size": b[3:6].tolist(), "yaw": float(b[6]),
         "velocity": v.tolist(), "score": float(s), "class": DETECTION_CLASSES[int(c)]}
        for i, b, v, s, c in zip(result.box_ids.tolist(), boxes, velocities,
                                 found.scores.double().numpy(), found.labels.numpy())]}


def own_point_labels(result: SweepResult, num_own: int):
    """``labels [num_own]`` uint8 (1..16) and ``panoptic [num_own]`` int32 (label * 1000 +
    instance) of the sweep's own points in file order."""
    labels = np.zeros(num_own, np.uint8)
    panoptic = np.zeros(num_own, np.int32)
    rows = result.point_indices.numpy()
    labels[rows] = result.labels.numpy()
    panoptic[rows] = result.panoptic.numpy()
    return labels, panoptic


def stream_sweep(runtime: StreamingRuntime, sweep: FolderSweep, out: str,
                 on_sector: Optional[SectorCallback] = None) -> SweepResult:
    """Streams ``sweep`` and writes ``out/boxes/<name>.json`` and ``out/labels/<name>.npz``
    (``labels``, ``panoptic``)."""
    result = stream_cloud(runtime, sweep.points, sweep.num_own, sweep.pose, on_sector)
    for folder in ("boxes", "labels"):
        os.makedirs(os.path.join(out, folder), exist_ok=True)
    with open(os.path.join(out, "boxes", f"{sweep.name}.json"), "w") as f:
        json.dump(sweep_boxes_json(sweep.name, sweep.pose, result), f)
    labels, panoptic = own_point_labels(result, sweep.num_own)
    np.savez_compressed(os.path.join(out, "labels", f"{sweep.name}.npz"), labels=labels,
                        panoptic=panoptic)
    return result
