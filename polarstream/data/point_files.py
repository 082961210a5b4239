"""Lidar sweeps from a folder of point files (no nuScenes tables): readers, poses, sweep records.

Units and frames: x, y, z in metres in the sensor's own frame (x forward, y left, z up, as the
nuScenes lidar frame), intensity as the sensor reports it (the networks were trained on the
nuScenes range 0-255; KITTI's 0-1 reflectance is scaled by 255), one file per sweep, the files
in name order being the sweeps in time order.

Formats:

- ``.bin``: float32 rows, ``nuscenes`` layout (x, y, z, intensity, ring) or ``kitti`` layout
  (x, y, z, intensity in 0-1); ``auto`` takes the one layout that fits every file's size;
- ``.npy``: a float ``[N, 4]`` (x, y, z, intensity) or ``[N, 5]`` array (the fifth column is
  ignored);
- ``.pcd``: point cloud data with fields x, y, z and intensity, ``DATA ascii`` or ``binary``.

Poses: none (a static sensor), or a file with one ``world_from_lidar`` per sweep: ``.npy``
``[S, 4, 4]``, or text with 16 (a 4x4) or 12 (a 3x4, KITTI odometry) numbers per line.
"""

import os
from typing import Dict, List, Optional

import numpy as np

from polarstream.data.frames import is_rigid_pose

POINT_SUFFIXES = (".bin", ".npy", ".pcd")
BIN_LAYOUTS = {"nuscenes": 5, "kitti": 4}
KITTI_INTENSITY_SCALE = 255.0
_PCD_TYPES = {("F", 4): np.float32, ("F", 8): np.float64, ("U", 1): np.uint8,
              ("U", 2): np.uint16, ("U", 4): np.uint32, ("I", 1): np.int8, ("I", 2): np.int16,
              ("I", 4): np.int32}


def sweep_files(folder: str) -> List[str]:
    """The point files of ``folder`` (one suffix of :data:`POINT_SUFFIXES`), sorted by name."""
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"{folder}: no such folder of point files")
    names = sorted(n for n in os.listdir(folder) if n.endswith(POINT_SUFFIXES))
    suffixes = {os.path.splitext(n)[1] for n in names}
    if not names:
        raise ValueError(f"{folder} holds no point files ({', '.join(POINT_SUFFIXES)})")
    if len(suffixes) > 1:
        raise ValueError(f"{folder} mixes point file formats {sorted(suffixes)}: keep one")
    return [os.path.join(folder, n) for n in names]


def _fitting_layouts(size: int) -> List[str]:
    return [name for name, columns in BIN_LAYOUTS.items() if size % (4 * columns) == 0]


def folder_layout(files: List[str], layout: str = "auto") -> str:
    """The ``.bin`` layout of every file in ``files``: ``layout`` itself (checked against each
    file's size), or for ``auto`` the one layout that fits the sizes of all of them."""
    if layout not in ("auto", *BIN_LAYOUTS):
        raise ValueError(f"layout must be auto, {' or '.join(BIN_LAYOUTS)}, got {layout!r}")
    bins = [f for f in files if f.endswith(".bin")]
    if not bins:
        return layout
    fits = set(BIN_LAYOUTS) if layout == "auto" else {layout}
    for path in bins:
        fitting = set(_fitting_layouts(os.path.getsize(path))) & fits
        if not fitting:
            raise ValueError(f"{path}: {os.path.getsize(path)} bytes is not a whole number of "
                             + (f"{layout} rows" if layout != "auto" else "rows of either layout")
                             + " (nuscenes: 5 float32 per point, kitti: 4)")
        fits = fitting
    if len(fits) > 1:
        raise ValueError("the .bin sizes fit both the nuscenes (5 float32 per point) and the kitti "
                         "(4) layout: pass --layout")
    return fits.pop()


def _read_bin(path: str, layout: str) -> np.ndarray:
    layout = folder_layout([path], layout)
    rows = np.fromfile(path, dtype=np.float32).reshape(-1, BIN_LAYOUTS[layout])[:, :4].copy()
    if layout == "kitti":
        rows[:, 3] *= KITTI_INTENSITY_SCALE
    return rows


def _read_npy(path: str) -> np.ndarray:
    array = np.load(path, allow_pickle=False)
    if array.ndim != 2 or array.shape[1] not in (4, 5) or not np.issubdtype(array.dtype, np.number):
        raise ValueError(f"{path}: expected a numeric [N, 4] or [N, 5] array (x, y, z, intensity"
                         f"[, ignored]), got {array.dtype} {array.shape}")
    return array[:, :4].astype(np.float32)


def _pcd_header(stream, path: str) -> Dict[str, List[str]]:
    header = {}
    while True:
        line = stream.readline()
        if not line:
            raise ValueError(f"{path}: PCD header ends without a DATA line")
        words = line.decode("ascii", "replace").split()
        if not words or words[0].startswith("#"):
            continue
        header[words[0].upper()] = words[1:]
        if words[0].upper() == "DATA":
            return header


def _read_pcd(path: str) -> np.ndarray:
    with open(path, "rb") as stream:
        header = _pcd_header(stream, path)
        body = stream.read()
    fields = header.get("FIELDS", [])
    missing = [f for f in ("x", "y", "z", "intensity") if f not in fields]
    if missing:
        raise ValueError(f"{path}: PCD fields {fields} lack {missing}")
    counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
    if any(c != 1 for c in counts):
        raise ValueError(f"{path}: PCD fields with COUNT > 1 are not supported")
    points = int(header.get("POINTS", header.get("WIDTH", ["0"]))[0])
    kind = header["DATA"][0].lower()
    if kind == "ascii":
        table = np.loadtxt(body.decode("ascii").splitlines(), ndmin=2, dtype=np.float64)
        if table.shape != (points, len(fields)) and points:
            raise ValueError(f"{path}: PCD says {points} points of {len(fields)} fields, the data "
                             f"holds {table.shape}")
        columns = {f: table[:, i] for i, f in enumerate(fields)}
    elif kind == "binary":
        try:
            dtype = np.dtype([(f, _PCD_TYPES[(t.upper(), int(s))]) for f, t, s in
                              zip(fields, header["TYPE"], header["SIZE"])])
        except KeyError as error:
            raise ValueError(f"{path}: unsupported PCD field type {error}") from None
        if len(body) < points * dtype.itemsize:
            raise ValueError(f"{path}: PCD data is shorter than {points} points")
        table = np.frombuffer(body[:points * dtype.itemsize], dtype=dtype)
        columns = {f: table[f] for f in fields}
    else:
        raise ValueError(f"{path}: PCD DATA {kind!r} is not supported (ascii or binary)")
    return np.column_stack([columns[f] for f in ("x", "y", "z", "intensity")]).astype(np.float32)


def read_point_file(path: str, layout: str = "auto") -> np.ndarray:
    """``[N, 4]`` float32 x, y, z, intensity of one sweep file (see the module docstring);
    ``layout`` applies to ``.bin`` files (:func:`folder_layout` decides it for a folder)."""
    suffix = os.path.splitext(path)[1]
    if suffix == ".bin":
        return _read_bin(path, layout)
    if suffix == ".npy":
        return _read_npy(path)
    if suffix == ".pcd":
        return _read_pcd(path)
    raise ValueError(f"{path}: not a point file ({', '.join(POINT_SUFFIXES)})")


def read_poses(path: Optional[str], count: int) -> np.ndarray:
    """``[count, 4, 4]`` float64 world_from_lidar per sweep; identity for ``path`` None."""
    if path is None:
        return np.tile(np.eye(4), (count, 1, 1))
    if path.endswith(".npy"):
        poses = np.load(path, allow_pickle=False).astype(np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise ValueError(f"{path}: expected an [S, 4, 4] array of poses, got {poses.shape}")
    else:
        rows = np.loadtxt(path, ndmin=2, dtype=np.float64)
        if rows.shape[1] not in (12, 16):
            raise ValueError(f"{path}: expected 12 (3x4) or 16 (4x4) numbers per line, got "
                             f"{rows.shape[1]}")
        poses = np.tile(np.eye(4), (len(rows), 1, 1))
        poses[:, :rows.shape[1] // 4] = rows.reshape(len(rows), -1, 4)
    if len(poses) != count:
        raise ValueError(f"{path}: {len(poses)} poses for {count} sweeps (one per sweep file)")
    if not all(is_rigid_pose(pose) for pose in poses):
        raise ValueError(f"{path}: every pose must be a finite rigid transform (orthonormal "
                         "rotation, last row 0 0 0 1)")
    return poses


def folder_sweep_records(files: List[str], poses: np.ndarray, index: int, nsweeps: int,
                         sweep_period: float) -> List[Dict]:
    """The records of sweep ``index`` and up to ``nsweeps - 1`` earlier ones, newest first, in
    the form :func:`polarstream.data.sweeps.accumulate` reads (``path``, ``lidar_from_sweep``
    into sweep ``index``'s frame, ``time_lag`` = sweeps back x ``sweep_period`` seconds)."""
    current_from_world = np.linalg.inv(poses[index])
    return [{"path": files[k], "lidar_from_sweep": current_from_world @ poses[k],
             "time_lag": (index - k) * sweep_period}
            for k in range(index, max(index - nsweeps, -1), -1)]
