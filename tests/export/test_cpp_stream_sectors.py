"""The C++ deployment path: ``polarstream export --format aoti`` and
``examples/cpp/stream_sectors.cpp`` stream the synthetic validation frames as the Python runtime
does (docs/deployment.md gives the tolerance).

The C++ program is built by CMake (``.ci/run`` builds it into build/cmake; elsewhere set
``POLARSTREAM_CPP_BUILD``). Without it the test is skipped, unless ``POLARSTREAM_REQUIRE_CPP=1``
(as in CI), where its absence fails.
"""

import json
import os
import subprocess

import numpy as np
import pytest
import torch

from polarstream.cli import main as cli_main
from polarstream.data.classes import DETECTION_CLASSES
from polarstream.models.shipped_weights import load_any_model
from polarstream.streaming.dataset_stream import stream_cloud, streaming_dataset
from polarstream.streaming.runtime import StreamingRuntime
from model_fixtures import TRAINED_SMALL_WEIGHTS

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BUILD = os.environ.get("POLARSTREAM_CPP_BUILD", os.path.join(ROOT, "build", "cmake"))
PROGRAM = os.path.join(BUILD, "polarstream_stream_sectors")
# Tolerances of the C++ stream against the Python runtime (docs/deployment.md).
BOX_TOLERANCE = 1e-3      # metres and radians, on centre, size, yaw and velocity
SCORE_TOLERANCE = 1e-4
LABEL_AGREEMENT = 0.999   # share of points with the same label, per sweep


@pytest.fixture(scope="module")
def program():
    if not os.path.exists(PROGRAM):
        if os.environ.get("POLARSTREAM_REQUIRE_CPP") == "1":
            pytest.fail(f"{PROGRAM} was not built (cmake --build build/cmake)")
        pytest.skip(f"{PROGRAM} not built; see docs/deployment.md")
    return PROGRAM


@pytest.fixture(scope="module")
def package(tmp_path_factory):
    """The trained small network exported as a CPU float32 sector package."""
    path = str(tmp_path_factory.mktemp("package") / "sectors.pt2")
    assert cli_main(["export", "--format", "aoti", "--checkpoint", TRAINED_SMALL_WEIGHTS,
                     "--out", path, "--device", "cpu"]) == 0
    return path


def write_clouds(folder, items):
    """The items' clouds as <name>.bin float32 [N, 5] and their poses as poses.txt."""
    os.makedirs(folder)
    with open(os.path.join(folder, "poses.txt"), "w") as poses:
        for i, item in enumerate(items):
            item["points"].astype(np.float32).tofile(os.path.join(folder, f"{i:03d}.bin"))
            poses.write(" ".join(repr(float(v)) for v in item["global_from_lidar"].reshape(-1))
                        + "\n")


def matched(python_boxes, cpp_boxes):
    """Pairs each Python box with the C++ box of the same class nearest to it."""
    pairs = []
    for box in python_boxes:
        same = [b for b in cpp_boxes if b["class"] == box["class"]]
        assert same, f"no C++ box of class {box['class']}"
        pairs.append((box, min(same, key=lambda b: np.hypot(*np.subtract(b["centre"][:2],
                                                                         box["centre"][:2])))))
    return pairs


def test_cpp_stream_equals_the_python_runtime(program, package, tiny_dataroot, tiny_nusc,
                                              cache_dir, tmp_path):
    model = load_any_model(TRAINED_SMALL_WEIGHTS).model.eval()
    dataset = streaming_dataset(tiny_dataroot, "v1.0-mini", "mini_val", model.config, 10,
                                cache_dir, tiny_nusc)
    items = [dataset[i] for i in range(min(4, len(dataset)))]
    write_clouds(tmp_path / "clouds", items)
    run = subprocess.run([program, package, str(tmp_path / "clouds"), str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr

    runtime = StreamingRuntime(model)  # one stream over the consecutive key frames, as in C++
    for i, item in enumerate(items):
        points = item["points"].astype(np.float32)
        sweep = stream_cloud(runtime, points, len(points), item["global_from_lidar"])
        with open(tmp_path / "out" / f"{i:03d}.json") as f:
            cpp = json.load(f)
        found = sweep.detections
        python_boxes = [{"centre": b[:3], "size": b[3:6], "yaw": b[6], "velocity": v,
                         "score": s, "class": DETECTION_CLASSES[c]}
                        for b, v, s, c in zip(found.boxes.tolist(), found.velocities.tolist(),
                                              found.scores.tolist(), found.labels.tolist())]
        assert len(cpp["boxes"]) == len(python_boxes)
        for want, got in matched(python_boxes, cpp["boxes"]):
            for key in ("centre", "size", "velocity"):
                np.testing.assert_allclose(got[key], want[key], atol=BOX_TOLERANCE, err_msg=key)
            yaw = np.remainder(got["yaw"] - want["yaw"] + np.pi, 2 * np.pi) - np.pi
            assert abs(yaw) < BOX_TOLERANCE
            assert abs(got["score"] - want["score"]) < SCORE_TOLERANCE
        labels = np.load(tmp_path / "out" / f"{i:03d}.labels.npy")
        assert labels.shape == (len(points),) and labels.dtype == np.uint8
        assert labels.min() >= 1 and labels.max() <= 16
        agreement = np.mean(labels == sweep.labels.numpy())
        assert agreement >= LABEL_AGREEMENT, agreement
        assert len(cpp["sector_ms"]) == model.config.num_sectors


def test_cpp_program_rejects_bad_input_with_a_message(program, package, tmp_path):
    (tmp_path / "clouds").mkdir()
    (tmp_path / "clouds" / "000.bin").write_bytes(b"\0" * 7)
    run = subprocess.run([program, package, str(tmp_path / "clouds"), str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 1 and "not float32 rows of 5 values" in run.stderr
    run = subprocess.run([program, str(tmp_path / "clouds" / "000.bin"), str(tmp_path / "clouds"),
                          str(tmp_path / "out")], capture_output=True, text=True, timeout=300)
    assert run.returncode == 1 and run.stderr.startswith("error:")
    run = subprocess.run([program], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "usage:" in run.stderr


def test_package_metadata_describes_the_stream(package):
    with open(package + ".json") as f:
        metadata = json.load(f)
    model = load_any_model(TRAINED_SMALL_WEIGHTS).model
    assert metadata["num_sectors"] == str(model.config.num_sectors)
    assert metadata["context"] == model.config.context.value
    assert metadata["classes"].split(",") == list(DETECTION_CLASSES)
    loaded = torch._inductor.aoti_load_package(package)
    assert loaded.loader.get_metadata()["layer_shapes"] == metadata["layer_shapes"]


def test_latency_benchmark_times_both_paths_over_the_same_clouds(program, package, tmp_path):
    import sys
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    import bench_cpp_stream

    model = load_any_model(TRAINED_SMALL_WEIGHTS).model.eval()
    sweeps = bench_cpp_stream.clouds(3, 4000)
    cpp = bench_cpp_stream.cpp_sector_ms(program, package, sweeps, str(tmp_path))
    python = bench_cpp_stream.python_sector_ms(model, sweeps, torch.device("cpu"))
    n = model.config.num_sectors
    assert [len(s) for s in cpp] == [len(s) for s in python] == [n] * 3
    for times in (cpp, python):
        median, p90 = bench_cpp_stream.stats(times, warmup=1)
        assert 0 < median <= p90
