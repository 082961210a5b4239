"""``polarstream export`` and ``polarstream demo`` on the tiny synthetic dataset with a small model;
the float16 weights format; scoring a subset of a split with the devkit evaluators."""

import filecmp
import json
import os
import shlex

import numpy as np
import pytest
import torch
from nuscenes.eval.lidarseg.utils import get_samples_in_eval_set
from PIL import Image

from polarstream.cli import build_parser, main
from polarstream.data.dataset import LidarKeyframeDataset
from polarstream.demo import run as demo_run
from polarstream.demo.animation import SweepRecorder, box_outline, grid_reach
from polarstream.demo.scoring import DEMO_SAMPLES, spread_samples
from polarstream.eval.evaluate import DETECTION_RESULTS_NAME, evaluate_all
from polarstream.eval.ground_truth_predictions import write_ground_truth_predictions
from polarstream.eval.subset import SampleSubsetView
from polarstream.export.record import file_sha256
from polarstream.models import MemoryMode, PolarStreamModel, small_cartesian_config, small_config
from polarstream.models.checkpoint import save_checkpoint
from polarstream.models.shipped_weights import (FLOAT16_MAX, load_any_model, load_weights,
                                                read_model_file, save_weights, training_options)
from polarstream.ops.grids import CartesianGrid, PolarGrid
from polarstream.streaming import dataset_stream
from polarstream.streaming.dataset_stream import stream_item
from polarstream.streaming.latency import LATENCY_NAME
from polarstream.streaming.runtime import StreamingRuntime

pytestmark = pytest.mark.usefixtures("one_thread")
SECTORS = 4
HALF_ULP = 2.0 ** -11     # float16 relative rounding error (normal range)
HALF_SUBNORMAL = 2.0 ** -25  # half of float16's smallest subnormal


def _random_model(seed_value: int) -> PolarStreamModel:
    """A small network whose every float parameter and buffer is random (BN stats included)."""
    torch.manual_seed(seed_value)
    model = PolarStreamModel(small_config(SECTORS))
    with torch.no_grad():
        for name, tensor in model.state_dict().items():
            if tensor.is_floating_point():
                values = torch.randn_like(tensor) * 10.0 ** torch.randint(-6, 2, tensor.shape)
                tensor.copy_(values.abs() + 1e-3 if "running_var" in name else values)
    return model


def _export(model, options, folder, tiny_dataroot, cache_dir, extra=()):
    """Exports ``model``'s training-style checkpoint (``options``) with its record, scored on 1
    key frame."""
    checkpoint = str(folder / "last.pt")
    save_checkpoint(checkpoint, model, options=options, progress={"step": 3})
    weights = str(folder / "weights.pt")
    argv = ["export", "--checkpoint", checkpoint, "--out", weights, "--dataroot", tiny_dataroot,
            "--max-samples", "1", "--demo-samples", "1", *extra, "--device", "cpu",
            "--cache-dir", cache_dir,
            "--command", f"polarstream train --preset {options['preset']}", "--card", "test card",
            "--duration-s", "12.5"]
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    code = main(argv)
    torch.set_num_threads(previous)
    assert code == 0
    return {"checkpoint": checkpoint, "weights": weights, "record": str(folder / "weights.json"),
            "argv": argv}


@pytest.fixture(scope="module")
def exported(tiny_dataroot, cache_dir, tmp_path_factory, module_seed):
    """A small PolarStream network exported with its record (scored on 1 key frame)."""
    torch.manual_seed(module_seed)
    return _export(PolarStreamModel(small_config(SECTORS)),
                   {"seed": 11, "nsweeps": 10, "preset": "small"},
                   tmp_path_factory.mktemp("export"), tiny_dataroot, cache_dir,
                   extra=["--sector-counts", "1", "4"])


class PreviousSweepProbe:
    """Stands in for ``stream_item``: notes, for each streamed key frame, its token, how many
    points its cloud has, whether the item held the previous cloud and whether, at every sector
    of the key frame's sweep, the runtime's sweep memory held all maps of a previous sweep."""

    def __init__(self):
        self.stream_item = dataset_stream.stream_item
        self.items = []

    def __call__(self, runtime, item, on_sector=None):
        full_memory = []

        def probe(indices, result):
            previous = runtime.memory.previous
            full_memory.append(all(m is not None for maps in previous.values() for m in maps))
            if on_sector is not None:
                on_sector(indices, result)

        sweep = self.stream_item(runtime, item, probe)
        self.items.append({"token": item["sample_token"], "points": len(item["points"]),
                           "prev_points": "prev_points" in item,
                           "memory_read_previous": bool(full_memory) and all(full_memory)})
        return sweep


STROBE_NSWEEPS = 2  # the training value recorded in the STROBE checkpoint (not a default)


@pytest.fixture(scope="module")
def exported_strobe(tiny_dataroot, cache_dir, tmp_path_factory, module_seed):
    """A small STROBE network (Cartesian sectors, sweep memory) exported like ``exported``; the
    key frames the exporter streamed are in ``streamed``."""
    torch.manual_seed(module_seed + 1)
    probe = PreviousSweepProbe()
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(dataset_stream, "stream_item", probe)
        result = _export(PolarStreamModel(small_cartesian_config(SECTORS, MemoryMode.SWEEP_MEMORY)),
                         {"seed": 5, "nsweeps": STROBE_NSWEEPS, "preset": "small-strobe"},
                         tmp_path_factory.mktemp("export_strobe"), tiny_dataroot, cache_dir)
    return {**result, "streamed": probe.items}


def _cloud_size(tiny_dataroot, cache_dir, token, nsweeps):
    """Points of key frame ``token``'s cloud of ``nsweeps`` sweeps (loaded independently)."""
    dataset = LidarKeyframeDataset(tiny_dataroot, split="mini_val", nsweeps=nsweeps,
                                   with_previous=False, cache_dir=cache_dir)
    index = [s["sample_token"] for s in dataset.samples].index(token)
    return len(dataset[index]["points"])


def _demo(args, capsys):
    code = main(["demo", "--device", "cpu", "--max-samples", "1"] + list(args))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


# --- float16 weights -------------------------------------------------------------------------

def test_weights_round_trip_within_float16_rounding(seed, tmp_path):
    model = _random_model(seed)
    state = model.state_dict()
    big = "pillar_net.layer0.1.running_var"
    state[big][0] = 3.0 * FLOAT16_MAX  # must stay float32, not become inf
    path = str(tmp_path / "w.pt")
    save_weights(path, model, {"score": np.float64(0.25), "samples": np.int64(3), "note": "x"})
    restored, metadata = load_weights(path)
    assert restored.config.to_dict() == model.config.to_dict()
    assert metadata == {"score": 0.25, "samples": 3, "note": "x"}
    loaded = restored.state_dict()
    assert loaded.keys() == state.keys()
    for name, original in state.items():
        value = loaded[name]
        if not original.is_floating_point():
            assert torch.equal(value, original)
            continue
        assert value.dtype == torch.float32
        if name == big:
            assert torch.equal(value, original)
            continue
        bound = original.abs() * HALF_ULP + HALF_SUBNORMAL
        assert torch.all((value - original).abs() <= bound), name
    fp32 = tmp_path / "fp32.pt"
    save_checkpoint(str(fp32), model)
    assert os.path.getsize(path) < 0.6 * os.path.getsize(fp32)


def test_weights_refuse_non_finite_values_and_foreign_files(tmp_path):
    model = PolarStreamModel(small_config(1))
    with torch.no_grad():
        next(model.parameters())[0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        save_weights(str(tmp_path / "w.pt"), model)
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a polarstream weights file"):
        load_weights(str(tmp_path / "other.pt"))
    with pytest.raises(ValueError, match="not polarstream weights or a polarstream checkpoint"):
        load_any_model(str(tmp_path / "other.pt"))
    with pytest.raises(FileNotFoundError):
        load_any_model(str(tmp_path / "absent.pt"))


def test_load_any_model_reads_checkpoints_and_weights(exported):
    from_checkpoint, no_metadata = load_any_model(exported["checkpoint"])
    from_weights, metadata = load_any_model(exported["weights"])
    assert no_metadata == {}
    assert metadata["card"] == "test card"
    for name, value in from_checkpoint.state_dict().items():
        if value.is_floating_point():
            assert torch.allclose(from_weights.state_dict()[name], value, rtol=HALF_ULP,
                                  atol=HALF_SUBNORMAL)


def test_training_options_of_checkpoints_and_weights(exported, tmp_path):
    recorded = {"seed": 11, "nsweeps": 10, "preset": "small"}
    assert training_options(read_model_file(exported["checkpoint"])) == recorded
    assert training_options(read_model_file(exported["weights"])) == recorded
    bare = str(tmp_path / "model.pt")
    save_checkpoint(bare, PolarStreamModel(small_config(1)))
    assert training_options(read_model_file(bare)) == {}
    save_weights(bare, PolarStreamModel(small_config(1)), {"card": "x"})
    assert training_options(read_model_file(bare)) == {}


# --- the record -----------------------------------------------------------------------------

def test_record_holds_command_data_seed_card_duration_and_scores(exported, tiny_dataroot):
    record = json.load(open(exported["record"]))
    synthetic = json.load(open(os.path.join(tiny_dataroot, "synthetic.json")))["config"]
    assert record["command"] == "polarstream train --preset small"
    assert record["card"] == "test card" and record["duration_s"] == 12.5
    assert record["data"]["seed"] == synthetic["seed"]
    assert record["data"]["keyframes"] == synthetic["keyframes"]
    assert record["training"]["seed"] == 11 and record["training"]["progress"] == {"step": 3}
    evaluation = record["evaluation"]
    assert evaluation["samples"] == 1 and evaluation["split_samples"] == 6
    assert set(evaluation["scores"]) == {"mAP", "NDS", "mIoU", "PQ"}
    assert evaluation["scores"]["mIoU"] == evaluation["metrics"]["lidarseg"]["mIoU"]
    assert record["weights"]["sha256"] == file_sha256(exported["weights"])
    assert record["weights"]["bytes"] == os.path.getsize(exported["weights"])
    _, metadata = load_weights(exported["weights"])
    expected = {k: v for k, v in record.items() if k not in ("format", "version", "weights")}
    assert json.dumps(metadata, sort_keys=True) == json.dumps(expected, sort_keys=True)  # NaN-safe
    assert [e["sample_tokens"] for e in record["demo_evaluations"]] == [evaluation["sample_tokens"]]
    by_sectors = record["evaluation_by_sectors"]
    assert [e["sectors"] for e in by_sectors] == [1, 4]
    assert by_sectors[1]["latency"]["sector_capture_ms"] == pytest.approx(50.0 / 4)
    assert all(set(e["scores"]) == {"mAP", "NDS", "mIoU", "PQ"} for e in by_sectors)


def test_recorded_export_command_parses_to_the_same_options(exported):
    command = json.load(open(exported["record"]))["export_command"]
    words = shlex.split(command)
    assert words[:2] == ["polarstream", "export"]
    parser = build_parser()
    assert vars(parser.parse_args(words[1:])) == vars(parser.parse_args(exported["argv"]))


def test_export_refuses_to_overwrite(exported, tiny_dataroot, capsys):
    code = main(["export", "--checkpoint", exported["checkpoint"], "--out", exported["weights"],
                 "--dataroot", tiny_dataroot, "--device", "cpu"])
    assert code == 2
    assert "--overwrite" in capsys.readouterr().err


# --- the demo -------------------------------------------------------------------------------

def test_demo_prints_scores_and_latency_and_draws_every_sector(exported, tiny_dataroot, cache_dir,
                                                               tmp_path, capsys):
    out = tmp_path / "demo"
    code, printed, _ = _demo(["--checkpoint", exported["weights"], "--dataroot", tiny_dataroot,
                              "--out", str(out), "--cache-dir", cache_dir], capsys)
    assert code == 0
    for text in ("mAP", "NDS", "mIoU", "PQ", "latency per sector", "sweep runtime", "recorded"):
        assert text in printed
    gif = Image.open(out / demo_run.GIF_NAME)
    assert gif.n_frames == SECTORS
    assert os.path.getsize(out / demo_run.GIF_NAME) < 2e6
    png = Image.open(out / demo_run.PNG_NAME)
    assert png.size[0] > png.size[1] > 300
    summary = json.load(open(out / demo_run.SUMMARY_NAME))
    recorded = json.load(open(exported["record"]))["evaluation"]["scores"]
    assert summary["scores"] == pytest.approx(recorded, rel=1e-9, abs=1e-12)
    assert summary["samples"] == 1 and summary["sectors"] == SECTORS
    results = json.load(open(out / demo_run.RESULTS_DIR / DETECTION_RESULTS_NAME))["results"]
    assert list(results) == [summary["animated_sample"]]


def test_strobe_export_streams_the_previous_sweep_with_the_trained_sweeps(exported_strobe,
                                                                         tiny_dataroot, cache_dir):
    evaluation = json.load(open(exported_strobe["record"]))["evaluation"]
    assert (evaluation["context"], evaluation["nsweeps"]) == ("none", STROBE_NSWEEPS)
    streamed = exported_strobe["streamed"]
    assert [s["token"] for s in streamed] == evaluation["sample_tokens"]  # demo key frames reused
    for sample in streamed:
        assert sample["prev_points"] and sample["memory_read_previous"]
        assert sample["points"] == _cloud_size(tiny_dataroot, cache_dir, sample["token"],
                                               STROBE_NSWEEPS)
        assert sample["points"] > _cloud_size(tiny_dataroot, cache_dir, sample["token"], 1)


def test_demo_streams_a_strobe_checkpoint_with_its_memory_and_draws_it(
        exported_strobe, tiny_dataroot, cache_dir, tmp_path, monkeypatch, capsys):
    probe = PreviousSweepProbe()
    monkeypatch.setattr(dataset_stream, "stream_item", probe)
    out = tmp_path / "demo"
    code, printed, _ = _demo(["--checkpoint", exported_strobe["weights"], "--dataroot",
                              tiny_dataroot, "--out", str(out), "--cache-dir", cache_dir], capsys)
    assert code == 0
    assert Image.open(out / demo_run.GIF_NAME).n_frames == SECTORS
    assert Image.open(out / demo_run.PNG_NAME).size[0] > 300
    summary = json.load(open(out / demo_run.SUMMARY_NAME))
    assert (summary["context"], summary["nsweeps"]) == ("none", STROBE_NSWEEPS)
    latency = json.load(open(out / demo_run.RESULTS_DIR / LATENCY_NAME))
    assert (latency["context"], latency["nsweeps"]) == ("none", STROBE_NSWEEPS)
    [sample] = probe.items
    assert sample["token"] == summary["animated_sample"]
    assert sample["prev_points"] and sample["memory_read_previous"]
    assert sample["points"] == _cloud_size(tiny_dataroot, cache_dir, sample["token"], STROBE_NSWEEPS)
    # streamed as the exporter streamed it: the recorded scores come back
    assert "recorded, same key frames" in printed
    recorded = json.load(open(exported_strobe["record"]))["evaluation"]["scores"]
    assert summary["scores"] == pytest.approx(recorded, rel=1e-9, abs=1e-12)


def test_demo_generates_the_recorded_validation_scenes_when_absent(exported, tiny_dataroot,
                                                                   cache_dir, tmp_path, capsys):
    fresh = tmp_path / "generated"
    code, printed, _ = _demo(["--checkpoint", exported["weights"], "--dataroot", str(fresh),
                              "--out", str(tmp_path / "demo"), "--cache-dir", cache_dir,
                              "--workers", "2"], capsys)
    assert code == 0
    assert "generating the synthetic validation scenes" in printed
    for folder in ("samples/LIDAR_TOP", "sweeps/LIDAR_TOP", "lidarseg/v1.0-mini",
                   "panoptic/v1.0-mini"):
        names = os.listdir(fresh / folder)
        assert names
        match, mismatch, errors = filecmp.cmpfiles(fresh / folder, os.path.join(tiny_dataroot, folder),
                                                   names, shallow=False)
        assert not mismatch and not errors
    summary = json.load(open(tmp_path / "demo" / demo_run.SUMMARY_NAME))
    recorded = json.load(open(exported["record"]))["evaluation"]["scores"]
    assert summary["scores"] == pytest.approx(recorded, rel=1e-9, abs=1e-12)


def test_demo_names_the_missing_weights_and_the_training_command(tmp_path, monkeypatch, capsys):
    absent = str(tmp_path / "weights" / "absent.pt")
    monkeypatch.setattr(demo_run, "SHIPPED_WEIGHTS", absent)
    code, _, err = _demo(["--dataroot", str(tmp_path / "data"), "--out", str(tmp_path / "o")], capsys)
    assert code == 2
    assert absent in err and "polarstream train" in err and "polarstream export" in err
    assert not os.path.exists(tmp_path / "data")  # nothing generated before the check
    code, _, err = _demo(["--random-init", "--checkpoint", absent, "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "exclude each other" in err


def test_by_default_the_demo_runs_the_shipped_paper_network(tiny_dataroot, cache_dir, tmp_path,
                                                            capsys):
    assert os.path.isfile(demo_run.SHIPPED_WEIGHTS)  # shipped with the package
    code, printed, _ = _demo(["--dataroot", tiny_dataroot, "--out", str(tmp_path / "demo"),
                              "--cache-dir", cache_dir], capsys)
    assert code == 0
    assert f"model: {demo_run.SHIPPED_WEIGHTS}; 4 sectors, bidirectional context" in printed
    summary = json.load(open(tmp_path / "demo" / demo_run.SUMMARY_NAME))
    assert summary["model"] == demo_run.SHIPPED_WEIGHTS and summary["nsweeps"] == 10


def test_the_shipped_record_meets_the_bar_and_names_its_run():
    """The bar of the shipped paper network (synthetic validation split, devkit, n = 4)."""
    record = json.load(open(os.path.splitext(demo_run.SHIPPED_WEIGHTS)[0] + ".json"))
    scores = record["evaluation"]["scores"]
    assert record["evaluation"]["sectors"] == 4 and record["evaluation"]["samples"] == 80
    assert scores["mAP"] >= 0.5 and scores["NDS"] >= 0.5
    assert scores["mIoU"] >= 0.7 and scores["PQ"] >= 0.5
    assert record["card"] and record["duration_s"] > 0 and "--preset paper" in record["command"]
    assert [r["sectors"] for r in record["evaluation_by_sectors"]] == [1, 2, 4, 8, 16, 32]


def test_demo_random_init_says_its_scores_are_meaningless(tiny_dataroot, cache_dir, tmp_path, capsys):
    out = tmp_path / "demo"
    code, printed, _ = _demo(["--random-init", "--sectors", "1", "--context", "none",
                              "--dataroot", tiny_dataroot, "--out", str(out), "--cache-dir",
                              cache_dir], capsys)
    assert code == 0
    assert printed.count("UNTRAINED") == 2 and "meaningless" in printed
    assert Image.open(out / demo_run.GIF_NAME).n_frames == 1


def test_sector_latency_table_means_per_sector(rng):
    sectors, sweeps = 4, int(rng.integers(1, 5))
    records = [{"sector": k, "capture": 12.5, **{c: float(rng.uniform(0, 50)) for c in
                                                 ("pillarization", "backbone", "heads",
                                                  "postprocess", "runtime", "end_to_end")}}
               for _ in range(sweeps) for k in range(sectors)]
    lines = demo_run.sector_latency_table(records, sectors).splitlines()
    assert f"mean over {sweeps} sweeps" in lines[0] and "12.50 ms" in lines[0]
    for k in range(sectors):
        row = [float(v) for v in lines[2 + k].split()]
        expected = [np.mean([r[c] for r in records if r["sector"] == k])
                    for c in ("pillarization", "backbone", "heads", "postprocess", "runtime",
                              "end_to_end")]
        assert row[0] == k
        np.testing.assert_allclose(row[1:], expected, atol=0.006)
    runtime = float(lines[-1].split()[2])
    assert runtime == pytest.approx(np.mean([r["runtime"] for r in records]) * sectors, abs=0.006)


def test_recorder_rebuilds_the_sweep_result(tiny_dataroot, cache_dir, seed):
    model = PolarStreamModel(small_config(SECTORS)).eval()
    dataset = LidarKeyframeDataset(tiny_dataroot, split="mini_val", cache_dir=cache_dir)
    item = dataset[int(np.random.default_rng(seed).integers(len(dataset)))]
    recorder = SweepRecorder(item["points"], item["num_keyframe_points"])
    sweep = stream_item(StreamingRuntime(model), item, recorder)
    assert [f.sector for f in recorder.frames] == list(range(SECTORS))
    rebuilt = recorder.prediction()
    np.testing.assert_array_equal(rebuilt.labels, sweep.labels.numpy())
    order = torch.argsort(sweep.box_ids)
    np.testing.assert_array_equal(rebuilt.box_ids, sweep.box_ids[order].numpy())
    np.testing.assert_array_equal(rebuilt.boxes, sweep.detections.boxes[order].double().numpy())
    np.testing.assert_array_equal(rebuilt.box_labels, sweep.detections.labels[order].numpy())


def test_grid_reach_is_the_drawn_extent_of_either_grid(rng):
    outer = float(rng.uniform(10, 100))
    assert grid_reach(PolarGrid(range_bounds=(0.3, outer))) == outer
    x_low, y_low = -rng.uniform(10, 100, 2)
    x_high, y_high = rng.uniform(10, 100, 2)
    grid = CartesianGrid(x_bounds=(x_low, x_high), y_bounds=(y_low, y_high))
    assert grid_reach(grid) == max(-x_low, x_high, -y_low, y_high)
    assert grid_reach(small_cartesian_config(SECTORS).grid) == pytest.approx(51.2)


def test_box_outline_corners_and_heading(rng):
    x, y, length, width, yaw = rng.uniform(-20, 20), rng.uniform(-20, 20), *rng.uniform(0.5, 5, 2), \
        rng.uniform(-np.pi, np.pi)
    outline = box_outline([x, y, 0.0, length, width, 1.0, yaw])
    heading = np.array([np.cos(yaw), np.sin(yaw)])
    side = np.array([-np.sin(yaw), np.cos(yaw)])
    local = (outline - [x, y]) @ np.stack([heading, side], 1)  # (along heading, to the left)
    np.testing.assert_allclose(np.abs(local[:4]), [[length / 2, width / 2]] * 4, atol=1e-9)
    np.testing.assert_allclose(outline[4], outline[0])
    np.testing.assert_allclose(outline[5], [x, y], atol=1e-9)
    np.testing.assert_allclose(local[6], [length / 2, 0.0], atol=1e-9)


# --- choosing and scoring a subset of a split -----------------------------------------------

class _Samples:
    def __init__(self, scenes):
        self.samples = [{"scene_name": s} for s in scenes]

    def __len__(self):
        return len(self.samples)


def test_spread_samples_takes_each_scenes_earliest_in_turn(rng):
    sizes = rng.integers(1, 6, rng.integers(1, 5))
    scenes = [f"scene-{k}" for k, n in enumerate(sizes) for _ in range(n)]
    dataset = _Samples(scenes)
    count = int(rng.integers(1, len(scenes) + 1))
    chosen = spread_samples(dataset, count)
    assert chosen == sorted(set(chosen)) and len(chosen) == count
    taken = {name: sum(scenes[i] == name for i in chosen) for name in set(scenes)}
    for name, n in taken.items():
        first = scenes.index(name)
        assert [i for i in chosen if scenes[i] == name] == list(range(first, first + n))
    partial = [taken[n] for n in taken if taken[n] < scenes.count(n)]  # scenes cut short
    if partial:  # taken in turn: they differ by at most one, a whole scene by at most one more
        assert max(partial) - min(partial) <= 1
        assert all(scenes.count(n) <= min(partial) + 1 for n in taken if taken[n] == scenes.count(n))
    assert spread_samples(dataset, None) == list(range(len(scenes)))
    assert spread_samples(dataset, len(scenes) + 3) == list(range(len(scenes)))
    with pytest.raises(ValueError):
        spread_samples(dataset, 0)


def test_subset_view_scores_the_chosen_ground_truth_perfectly(tiny_dataroot, tiny_nusc, cache_dir,
                                                              tmp_path, rng):
    """Ground truth written as predictions for two key frames of one scene only (the other
    files removed): the devkit sees exactly those, and every class they hold scores 1."""
    dataset = LidarKeyframeDataset(tiny_dataroot, split="mini_val", nsweeps=1, with_previous=False,
                                   cache_dir=cache_dir, nusc=tiny_nusc)
    out = str(tmp_path / "gt")
    write_ground_truth_predictions(dataset, out)
    first_scene = [s for s in dataset.samples if s["scene_name"] == dataset.samples[0]["scene_name"]]
    chosen = [first_scene[i] for i in sorted(rng.choice(len(first_scene), 2, replace=False))]
    tokens = [s["sample_token"] for s in chosen]
    results = json.load(open(os.path.join(out, DETECTION_RESULTS_NAME)))
    results["results"] = {t: results["results"][t] for t in tokens}
    json.dump(results, open(os.path.join(out, DETECTION_RESULTS_NAME), "w"))
    kept = {s["lidar_token"] for s in chosen}
    for task in ("lidarseg", "panoptic"):
        folder = os.path.join(out, task, "mini_val")
        for name in os.listdir(folder):
            if name.split("_")[0] not in kept and name != "submission.json":
                os.remove(os.path.join(folder, name))
    view = SampleSubsetView(tiny_nusc, tokens)
    assert get_samples_in_eval_set(view, "mini_val") == tokens
    assert [s["token"] for s in view.sample] == tokens
    with pytest.raises(AssertionError):  # the whole split no longer matches the results
        evaluate_all(tiny_nusc, out, "mini_val", tasks=["detection"])
    summary = evaluate_all(view, out, "mini_val")
    assert summary["lidarseg"]["mIoU"] == pytest.approx(1.0)
    # a class absent from the two key frames scores 0, every other one 1
    for values in (summary["detection"]["class_AP"], summary["panoptic"]["class_PQ"]):
        assert all(v == pytest.approx(0.0) or v == pytest.approx(1.0) for v in values.values())
        assert sum(v == pytest.approx(1.0) for v in values.values()) >= len(values) // 2
    with pytest.raises(ValueError, match="not in the database"):
        SampleSubsetView(tiny_nusc, ["no-such-token"])


def test_an_interrupted_demo_still_leaves_its_pictures(tiny_dataroot, cache_dir, tmp_path,
                                                       monkeypatch, capsys):
    # Interrupted after the last key frame streamed, before its results are written and scored.
    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("polarstream.eval.detection_results.write_detection_results", interrupt)
    out = tmp_path / "demo"
    with pytest.raises(KeyboardInterrupt):
        _demo(["--random-init", "--sectors", "2", "--context", "none", "--dataroot",
               tiny_dataroot, "--out", str(out), "--cache-dir", cache_dir], capsys)
    assert Image.open(out / demo_run.GIF_NAME).n_frames == 2
    assert Image.open(out / demo_run.PNG_NAME).size[0] > 300
    assert not os.path.exists(out / demo_run.SUMMARY_NAME)


def test_the_demo_finds_the_recorded_scores_of_its_own_device_default():
    config = small_config(4)
    tokens = [f"token-{k}" for k in range(80)]

    def entry(chosen):
        return {"sectors": 4, "context": config.context.value, "nsweeps": 10,
                "sample_tokens": chosen, "samples": len(chosen), "split_samples": len(tokens)}

    metadata = {"evaluation": entry(tokens),
                "demo_evaluations": [entry(tokens[:DEMO_SAMPLES["cpu"]]),
                                     entry(tokens[:DEMO_SAMPLES["cuda"]])]}
    for device, demo in zip(("cpu", "cuda"), metadata["demo_evaluations"]):
        found = demo_run.recorded_evaluations(metadata, tokens[:DEMO_SAMPLES[device]], config, 10)
        assert found == [("recorded, same key frames", demo),
                         ("recorded, whole split", metadata["evaluation"])]
    assert demo_run.recorded_evaluations(metadata, tokens[:3], config, 10) == [
        ("recorded, whole split", metadata["evaluation"])]


def test_score_lines_align_after_the_longest_label(rng):
    scores = {name: float(rng.random()) for name in ("mAP", "NDS", "mIoU", "PQ")}
    labels = ["this run (6 key frames, cpu):", "recorded, same key frames (6 key frames, cpu):",
              "recorded, whole split (80 key frames, cpu):"]
    lines = demo_run.format_score_lines([(label, scores) for label in labels])
    starts = {line.index("mAP ") for line in lines}
    assert starts == {max(map(len, labels)) + 2}
    assert all(f"mAP {scores['mAP']:.4f}" in line for line in lines)
