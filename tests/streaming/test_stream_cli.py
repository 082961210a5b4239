"""``polarstream stream`` end to end on the tiny synthetic dataset with a random small model."""

import json
import os

import numpy as np
import pytest
import torch

from polarstream.cli import main
from polarstream.data.dataset import LidarKeyframeDataset
from polarstream.models import MemoryMode, PolarStreamModel, small_cartesian_config, small_config
from polarstream.models.checkpoint import save_checkpoint
from polarstream.streaming.dataset_stream import stream_nsweeps

pytestmark = pytest.mark.usefixtures("one_thread")


def test_stream_writes_results_latencies_and_scores(tiny_dataroot, cache_dir, tmp_path, seed,
                                                    capsys):
    checkpoint = str(tmp_path / "small.pt")
    save_checkpoint(checkpoint, PolarStreamModel(small_config(1)))
    out = tmp_path / "results"
    code = main(["stream", "--dataroot", tiny_dataroot, "--split", "mini_val", "--checkpoint",
                 checkpoint, "--sectors", "2", "--context", "bidirectional", "--out", str(out),
                 "--device", "cpu", "--cache-dir", cache_dir])
    assert code == 0
    printed = capsys.readouterr().out
    assert "mAP" in printed and "mIoU" in printed and "PQ" in printed and "end_to_end" in printed
    results = json.load(open(out / "detection_results.json"))["results"]
    assert len(results) == 6  # 2 val scenes x 3 key frames
    latency = json.load(open(out / "latency.json"))
    assert len(latency["per_sector"]) == 6 * 2
    assert latency["nsweeps"] == 10  # a PolarStream network without a recorded training value
    assert latency["summary"]["sector_capture_ms"] == pytest.approx(25.0)
    lidarseg = os.listdir(out / "lidarseg" / "mini_val")
    panoptic = os.listdir(out / "panoptic" / "mini_val")
    assert sum(f.endswith(".bin") for f in lidarseg) == 6
    assert sum(f.endswith(".npz") for f in panoptic) == 6
    labels = np.fromfile(out / "lidarseg" / "mini_val" / next(f for f in lidarseg if f.endswith(".bin")),
                         dtype=np.uint8)
    assert labels.min() >= 1 and labels.max() <= 16
    assert json.load(open(out / "eval" / "metrics.json"))["detection"]["mAP"] >= 0


def test_stream_rejects_a_file_that_is_not_a_checkpoint(tiny_dataroot, tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    torch.save({"weights": 1}, bad)
    code = main(["stream", "--dataroot", tiny_dataroot, "--checkpoint", str(bad), "--out",
                 str(tmp_path / "o"), "--device", "cpu"])
    assert code == 2
    assert "not polarstream weights or a polarstream checkpoint" in capsys.readouterr().err


def test_stream_defaults_to_the_checkpoints_streaming_and_runs_the_inference_form(
        tiny_dataroot, cache_dir, tmp_path, seed, capsys):
    checkpoint = str(tmp_path / "small_n2.pt")
    save_checkpoint(checkpoint, PolarStreamModel(small_config(2, "trailing")))
    out = tmp_path / "results"
    code = main(["stream", "--dataroot", tiny_dataroot, "--split", "mini_val", "--checkpoint",
                 checkpoint, "--precision", "bf16", "--out", str(out), "--device", "cpu",
                 "--cache-dir", cache_dir])
    assert code == 0
    latency = json.load(open(out / "latency.json"))
    assert (latency["sectors"], latency["context"]) == (2, "trailing")
    lidarseg = out / "lidarseg" / "mini_val"
    for name in (f for f in os.listdir(lidarseg) if f.endswith(".bin")):
        labels = np.fromfile(lidarseg / name, dtype=np.uint8)
        assert labels.min() >= 1 and labels.max() <= 16


def test_stream_samples_with_loader_workers_matches_inline_loading(tiny_dataroot, cache_dir,
                                                                   tmp_path):
    from polarstream.data.dataset import LidarKeyframeDataset
    from polarstream.streaming import StreamingRuntime
    from polarstream.streaming.dataset_stream import stream_samples

    dataset = LidarKeyframeDataset(tiny_dataroot, "v1.0-mini", "mini_val", nsweeps=2,
                                   with_previous=True, cache_dir=cache_dir)
    runtime = StreamingRuntime(PolarStreamModel(small_config(2, "bidirectional")).eval())
    indices = [3, 0, 4]
    results = []
    for workers in (0, 2):
        out = tmp_path / f"workers{workers}"
        records = stream_samples(runtime, dataset, indices, str(out), workers=workers)
        assert [r["sample_token"] for r in records[::2]] == [dataset.samples[i]["sample_token"]
                                                           for i in indices]
        results.append(json.load(open(out / "detection_results.json"))["results"])
    assert results[0] == results[1]


def test_stream_of_a_strobe_checkpoint_takes_one_sweep_and_no_context(tiny_dataroot, cache_dir,
                                                                      tmp_path, monkeypatch):
    """No --nsweeps / --context: STROBE streams one sweep per cloud (its memory aggregates the
    past) with its own context 'none', and its memory reads the previous sweep."""
    from polarstream.streaming import dataset_stream

    checkpoint = str(tmp_path / "strobe.pt")
    save_checkpoint(checkpoint, PolarStreamModel(small_cartesian_config(2, MemoryMode.SWEEP_MEMORY)))
    streamed = []

    def recording(runtime, item, on_sector=None):
        streamed.append((item["sample_token"], len(item["points"]), "prev_points" in item))
        return original(runtime, item, on_sector)

    original = dataset_stream.stream_item
    monkeypatch.setattr(dataset_stream, "stream_item", recording)
    out = tmp_path / "results"
    code = main(["stream", "--dataroot", tiny_dataroot, "--split", "mini_val", "--checkpoint",
                 checkpoint, "--out", str(out), "--device", "cpu", "--cache-dir", cache_dir])
    assert code == 0
    latency = json.load(open(out / "latency.json"))
    assert (latency["sectors"], latency["context"], latency["nsweeps"]) == (2, "none", 1)
    one_sweep = LidarKeyframeDataset(tiny_dataroot, "v1.0-mini", "mini_val", nsweeps=1,
                                     with_previous=False, cache_dir=cache_dir)
    sizes = {s["sample_token"]: len(one_sweep[i]["points"]) for i, s in enumerate(one_sweep.samples)}
    assert [token for token, _, _ in streamed] == list(sizes)
    assert all(points == sizes[token] and previous for token, points, previous in streamed)


@pytest.mark.parametrize("memory", [MemoryMode.SECTOR_LSTM, MemoryMode.SWEEP_MEMORY])
def test_stream_rejects_precision_for_a_network_with_memory(memory, tiny_dataroot, tmp_path,
                                                            capsys):
    checkpoint = str(tmp_path / "baseline.pt")
    save_checkpoint(checkpoint, PolarStreamModel(small_cartesian_config(1, memory)))
    code = main(["stream", "--dataroot", tiny_dataroot, "--checkpoint", checkpoint, "--precision",
                 "fp32", "--out", str(tmp_path / "o"), "--device", "cpu"])
    assert code == 2
    err = capsys.readouterr().err
    assert "--precision" in err and memory.value in err and "without --precision" in err
    assert not os.path.exists(tmp_path / "o")  # refused before streaming anything


def test_stream_nsweeps_takes_the_flag_then_the_training_value_then_the_memorys(rng):
    strobe = small_cartesian_config(1, MemoryMode.SWEEP_MEMORY)
    han = small_cartesian_config(1, MemoryMode.SECTOR_LSTM)
    requested, trained = (int(v) for v in rng.integers(1, 20, 2))
    for config in (strobe, han, small_config(1)):
        assert stream_nsweeps(requested, config, {"nsweeps": trained}) == requested
        assert stream_nsweeps(None, config, {"nsweeps": trained, "seed": 3}) == trained
    assert stream_nsweeps(None, strobe, {}) == 1
    assert stream_nsweeps(None, strobe, {"nsweeps": None}) == 1
    assert stream_nsweeps(None, han, {}) == 10
    assert stream_nsweeps(None, small_config(1), {"seed": 3}) == 10
    with pytest.raises(ValueError, match="--nsweeps must be >= 1"):
        stream_nsweeps(0, strobe, {})


def test_stream_in_the_static_mode_writes_the_staged_results(tiny_dataroot, cache_dir, tmp_path,
                                                             seed):
    checkpoint = str(tmp_path / "small_n4.pt")
    torch.manual_seed(seed)
    save_checkpoint(checkpoint, PolarStreamModel(small_config(4)))
    outs = {}
    for name, extra in (("staged", []), ("static", ["--max-points", "200000"]),
                        ("auto", ["--max-points", "auto"])):
        outs[name] = tmp_path / name
        assert main(["stream", "--dataroot", tiny_dataroot, "--split", "mini_val", "--checkpoint",
                     checkpoint, "--precision", "fp64", "--out", str(outs[name]), "--device",
                     "cpu", "--cache-dir", cache_dir, *extra]) == 0
    staged = json.load(open(outs["staged"] / "detection_results.json"))["results"]
    assert sum(len(boxes) for boxes in staged.values()) > 0
    for mode in ("static", "auto"):
        static = json.load(open(outs[mode] / "detection_results.json"))["results"]
        assert staged.keys() == static.keys()
        for token, boxes in staged.items():
            assert len(static[token]) == len(boxes)
            for a, b in zip(static[token], boxes):
                assert a["detection_name"] == b["detection_name"]
                np.testing.assert_allclose(a["translation"], b["translation"], atol=1e-6)
        for name in os.listdir(outs["staged"] / "lidarseg" / "mini_val"):
            a, b = (np.fromfile(outs[n] / "lidarseg" / "mini_val" / name, dtype=np.uint8)
                    for n in ("staged", mode))
            assert np.array_equal(a, b)


@pytest.mark.parametrize("value", ["0", "-3", "many", "1.5"])
def test_stream_max_points_is_a_positive_integer_or_auto(value, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["stream", "--dataroot", str(tmp_path), "--checkpoint", "x.pt", "--out",
              str(tmp_path / "o"), "--max-points", value])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "--max-points" in err and "a positive integer or 'auto'" in err
    assert "Traceback" not in err


def test_stream_static_mode_refuses_a_sector_over_its_capacity(tiny_dataroot, cache_dir,
                                                               tmp_path, capsys):
    checkpoint = str(tmp_path / "small_n4.pt")
    save_checkpoint(checkpoint, PolarStreamModel(small_config(4)))
    code = main(["stream", "--dataroot", tiny_dataroot, "--split", "mini_val", "--checkpoint",
                 checkpoint, "--out", str(tmp_path / "o"), "--device", "cpu", "--cache-dir",
                 cache_dir, "--max-points", "10"])
    assert code == 2
    assert "more than max_points = 10" in capsys.readouterr().err


def test_the_static_mode_streams_the_inference_form_also_without_precision(tmp_path):
    """``--max-points`` needs the bounded pillar index of the inference form (the trained form's
    reads its sizes back, which a CUDA graph cannot hold): float32 unless --precision says."""
    import argparse

    from polarstream.models.inference.model import InferencePolarStream
    from polarstream.streaming.cli import add_arguments, streaming_model

    checkpoint = str(tmp_path / "small_n2.pt")
    save_checkpoint(checkpoint, PolarStreamModel(small_config(2, "trailing")))
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    base = ["--dataroot", str(tmp_path), "--checkpoint", checkpoint, "--out", str(tmp_path / "o"),
            "--device", "cpu"]
    for extra, form, dtype in (([], PolarStreamModel, torch.float32),
                               (["--max-points", "500"], InferencePolarStream, torch.float32),
                               (["--max-points", "500", "--precision", "fp64"],
                                InferencePolarStream, torch.float64)):
        model, _ = streaming_model(parser.parse_args(base + extra))
        assert type(model) is form and next(model.parameters()).dtype == dtype
