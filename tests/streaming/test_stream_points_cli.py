"""``polarstream stream --points``: a folder of sweep files the synthetic world wrote, streamed
through a randomly initialised paper network (no --checkpoint)."""

import glob
import json
import os
import shutil

import numpy as np
import pytest
from PIL import Image

from polarstream.cli import main

FAST = ["--device", "cpu", "--sectors", "2", "--context", "none", "--nsweeps", "2"]


@pytest.fixture(scope="module")
def points_folder(tiny_dataroot, tmp_path_factory):
    """Two consecutive lidar sweeps of the tiny dataset, as 0000.bin and 0001.bin."""
    folder = tmp_path_factory.mktemp("points")
    sweeps = sorted(glob.glob(os.path.join(tiny_dataroot, "sweeps", "LIDAR_TOP", "*.bin")))[:2]
    for k, path in enumerate(sweeps):
        shutil.copy(path, folder / f"{k:04d}.bin")
    return str(folder)


def test_a_folder_streams_into_boxes_labels_and_pictures(points_folder, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["stream", "--points", points_folder, "--layout", "nuscenes", "--out", str(out),
                 "--picture", "png", *FAST]) == 0
    shown = capsys.readouterr().out.splitlines()
    for name in ("0000", "0001"):
        own = os.path.getsize(os.path.join(points_folder, f"{name}.bin")) // 20
        line = next(line for line in shown if line.startswith(f"{name}: "))
        assert line.startswith(f"{name}: {own} points") and line.endswith(f"{name}.png")
        boxes = json.load(open(out / "boxes" / f"{name}.json"))
        assert boxes["sweep"] == name and boxes["world_from_lidar"] == np.eye(4).tolist()
        assert f"{len(boxes['boxes'])} boxes" in line
        assert np.load(out / "labels" / f"{name}.npz")["labels"].shape == (own,)
        assert Image.open(out / "pictures" / f"{name}.png").size[0] > 300
    assert "latency (mean ms per sector)" in shown


def test_the_sweep_period_sets_the_capture_time(points_folder, tmp_path,
                                                                  capsys):
    # 2 sectors of a 0.1 s revolution: each is captured in 50 ms.
    assert main(["stream", "--points", points_folder, "--layout", "nuscenes", "--out",
                 str(tmp_path / "out"), "--sweep-period", "0.1", *FAST]) == 0
    shown = capsys.readouterr().out.splitlines()
    capture = next(line for line in shown if line.strip().startswith("capture"))
    assert float(capture.split()[-1]) == 50.0


def test_a_gif_shows_every_sector(points_folder, tmp_path):
    one = tmp_path / "one"
    one.mkdir()
    shutil.copy(os.path.join(points_folder, "0000.bin"), one / "0000.bin")
    assert main(["stream", "--points", str(one), "--layout", "nuscenes", "--out",
                 str(tmp_path / "out"), "--picture", "gif",
                 *FAST]) == 0
    assert Image.open(tmp_path / "out" / "pictures" / "0000.gif").n_frames == 2


def _one_line_error(capsys, *named):
    err = capsys.readouterr().err
    assert err.startswith("polarstream stream: error: ") and err.count("\n") == 1, err
    assert all(word in err for word in named) and "Traceback" not in err


def test_a_wrong_layout_is_a_clear_error(points_folder, tmp_path, capsys):
    # Three nuScenes rows (60 bytes) are no whole number of KITTI rows (16 bytes each).
    bad = tmp_path / "bad"
    bad.mkdir()
    rows = np.fromfile(os.path.join(points_folder, "0000.bin"), np.float32)[:15]
    rows.tofile(bad / "0000.bin")
    assert main(["stream", "--points", str(bad), "--layout", "kitti", "--out",
                 str(tmp_path / "out"), *FAST]) == 2
    _one_line_error(capsys, "0000.bin", "kitti")


def test_folder_options_without_points_and_both_sources_are_refused(points_folder, tmp_path,
                                                                    capsys):
    assert main(["stream", "--picture", "png", "--out", str(tmp_path), *FAST]) == 2
    _one_line_error(capsys, "--picture: only with --points")
    assert main(["stream", "--points", points_folder, "--cache-dir", str(tmp_path), "--out",
                 str(tmp_path), *FAST]) == 2
    _one_line_error(capsys, "--cache-dir: for a --dataroot dataset, not with --points")
    with pytest.raises(SystemExit):
        main(["stream", "--points", points_folder, "--dataroot", "data", "--out", str(tmp_path)])
    assert "not allowed with argument" in capsys.readouterr().err
