"""The experiment scripts run end to end on a tiny synthetic dataset (narrow presets, one step)."""

import json
import os
import sys

import pytest
from PIL import Image

from polarstream.models import ContextMode, small_config
from polarstream.train.trainer import TrainOptions, train

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(REPO, "experiments"))

import ablations  # noqa: E402
import latency_figure  # noqa: E402
import streaming_table  # noqa: E402

SMOKE = ["--small", "--epochs", "1", "--batch-size", "2", "--max-steps", "1", "--device", "cpu",
         "--workers", "0"]
METRICS = ("mAP", "NDS", "mIoU", "PQ")


def test_streaming_table_and_latency_figure(tiny_dataroot, cache_dir, tmp_path, one_thread):
    out = tmp_path / "table"
    assert streaming_table.main(["--dataroot", tiny_dataroot, "--out", str(out), "--methods",
                                 "cpx2", "han", "--sectors", "1", "2", "--train-sectors", "2",
                                 "--cache-dir", cache_dir, *SMOKE]) == 0
    table = json.loads((out / "table.json").read_text())
    pairs = {(r["method"], r["sectors"]) for r in table["rows"]}
    assert pairs == {("cpx2", 1), ("cpx2", 2), ("han", 1), ("han", 2)}
    for row in table["rows"]:
        assert row["train_sectors"] == 2
        assert all(0.0 <= row[k] <= 1.0 for k in METRICS)
        assert row["sector_runtime_ms"] > 0
    assert sorted(os.listdir(out / "runs")) == ["cpx2_n2", "han_n2"]  # one training per method
    markdown = (out / "table.md").read_text()
    assert "| PolarStream CPx2 |" in markdown and "/ 68.8" in markdown  # paper's PQ at n = 2
    png = tmp_path / "pq_latency.png"
    assert latency_figure.main([str(out / "table.json"), "--out", str(png)]) == 0
    assert Image.open(png).size[0] > 100
    latencies = latency_figure.curves(table["rows"])["cpx2"]
    assert [n for n, _, _ in latencies] == [2, 1]  # sorted by latency: 25 ms + runtime first
    # A finished run is reused with the same schedule and refused with another one.
    args = ["--dataroot", tiny_dataroot, "--out", str(out), "--methods", "han", "--sectors", "2",
            "--train-sectors", "2", "--cache-dir", cache_dir, *SMOKE]
    before = os.path.getmtime(out / "runs" / "han_n2" / "last.pt")
    assert streaming_table.main(args) == 0
    assert os.path.getmtime(out / "runs" / "han_n2" / "last.pt") == before
    with pytest.raises(ValueError, match="holds a finished run with other lr"):
        streaming_table.main(args + ["--lr", "0.001"])


def test_fusion_ablation_reuses_one_model(tiny_dataroot, cache_dir, tmp_path, one_thread):
    out = tmp_path / "ablations"
    assert ablations.main(["--dataroot", tiny_dataroot, "--out", str(out), "--studies", "fusion",
                           "--fusion-sectors", "2", "--train-sectors", "2",
                           "--cache-dir", cache_dir, *SMOKE]) == 0
    rows = json.loads((out / "ablations.json").read_text())["rows"]
    assert [(r["variant"], r["sectors"]) for r in rows] == [
        ("global fusion", 2), ("global fusion, no stateful NMS", 2), ("stateful fusion", 2),
        ("stateful fusion, no stateful NMS", 2)]
    assert [r["paper_PQ"] for r in rows] == [68.8, 68.3, 68.1, 67.9]
    # Fusion only assigns instance ids: detection and segmentation are the same stream.
    for key in ("mAP", "NDS", "mIoU"):
        assert rows[0][key] == rows[2][key] and rows[1][key] == rows[3][key]
    assert os.listdir(out / "runs") == ["fusion_cpx2_n2"]


def test_train_rejects_a_config_that_streams_differently(tmp_path):
    options = TrainOptions(dataroot=str(tmp_path), out=str(tmp_path / "run"), preset="small",
                           sectors=2, context="trailing")
    with pytest.raises(ValueError, match="the config streams 4 sectors"):
        train(options, small_config(4, ContextMode.TRAILING))


def test_head_and_strata_ablations(tiny_dataroot, cache_dir, tmp_path, one_thread):
    out = tmp_path / "ablations"
    assert ablations.main(["--dataroot", tiny_dataroot, "--out", str(out), "--studies", "head",
                           "strata", "--strata", "1", "2", "--cache-dir", cache_dir, *SMOKE]) == 0
    rows = json.loads((out / "ablations.json").read_text())["rows"]
    assert [r["variant"] for r in rows] == ["polar plain", "polar stratified", "polar undistortion",
                                            "polar both", "cartesian plain", "S=1", "S=2"]
    assert all(0.0 <= r[k] <= 1.0 for r in rows for k in METRICS)
    assert rows[3]["paper_mAP"] == 51.2 and rows[5]["paper_mAP"] == 48.2


def test_strata_that_do_not_divide_the_head_fail_before_training(tiny_dataroot, tmp_path):
    out = tmp_path / "ablations"
    with pytest.raises(ValueError, match="--strata 16"):
        ablations.main(["--dataroot", tiny_dataroot, "--out", str(out), "--studies", "strata",
                        "--strata", "2", "16", *SMOKE])
    assert not (out / "runs").exists()


def test_precision_parity_of_the_static_mode(tiny_dataroot, cache_dir, tmp_path, one_thread):
    import argparse

    import precision_parity
    from model_fixtures import TRAINED_SMALL_WEIGHTS

    args = argparse.Namespace(dataroot=tiny_dataroot, version="v1.0-mini", split="mini_val",
                              checkpoint=TRAINED_SMALL_WEIGHTS, precision="fp64", max_points=200_000,
                              device="cpu", max_samples=3, match_m=0.1, cache_dir=cache_dir,
                              out=str(tmp_path / "parity"))
    report = precision_parity.parity(args)
    assert report["samples"] == 3
    assert set(report["scores"]["reference"]) >= set(METRICS)
    # float64 against float32: the same boxes and labels up to float32 rounding
    assert report["box_agreement"] > 0.99 and report["label_agreement"] > 0.999
    assert all(abs(d) < 0.01 for d in report["deltas"].values())
    assert json.load(open(tmp_path / "parity" / "parity.json"))["samples"] == 3
    assert precision_parity.box_agreement({"s": [{"detection_name": "car",
                                                  "translation": [0, 0, 0]}]},
                                          {"s": [{"detection_name": "car",
                                                  "translation": [0.5, 0, 0]}]}, 0.1) == 0.0
