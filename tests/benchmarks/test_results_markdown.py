"""``benchmarks/results_markdown.py`` renders what ``common.write_json`` writes."""

import os
import sys

import torch

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

import common  # noqa: E402
import results_markdown  # noqa: E402


def test_a_written_result_renders_as_a_table_with_its_provenance(tmp_path, monkeypatch):
    monkeypatch.setattr(common, "RESULTS_DIR", str(tmp_path))
    monkeypatch.setattr(sys, "argv", ["benchmarks/bench_x.py", "--device", "cpu", "--note", "a b"])
    rows = [{"sectors": 4, "ms": 1.25, "plain": {"ms": 3.5, "peak_MB": 10}},
            {"sectors": 32, "ms": 0.5, "extra": "yes"}]
    path = common.write_json("bench_x", torch.device("cpu"), rows)
    text = results_markdown.section(path)
    lines = text.splitlines()
    assert lines[0] == "### bench_x_cpu"
    assert common.device_name(torch.device("cpu")) in lines[2] and torch.__version__ in lines[2]
    assert lines[3] == "`python benchmarks/bench_x.py --device cpu --note 'a b'`"
    assert lines[5] == "| sectors | ms | plain.ms | plain.peak_MB | extra |"
    assert lines[7] == "| 4 | 1.25 | 3.5 | 10 |  |"
    assert lines[8] == "| 32 | 0.5 |  |  | yes |"
