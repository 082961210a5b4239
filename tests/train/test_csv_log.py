"""CsvLog: one header, rows appended across a resume, logs begun with fewer columns kept."""

import pytest

from polarstream.train.csv_log import CsvLog, read_csv


def test_rows_append_under_one_header(tmp_path):
    path = str(tmp_path / "log.csv")
    CsvLog(path, ["step", "loss"]).write({"step": 1, "loss": 0.5})
    CsvLog(path, ["step", "loss"]).write({"step": 2})
    assert read_csv(path) == [{"step": "1", "loss": "0.5"}, {"step": "2", "loss": ""}]
    with pytest.raises(ValueError, match="unknown columns \\['lr'\\]"):
        CsvLog(path, ["step", "loss"]).write({"lr": 1})


def test_a_log_begun_with_fewer_columns_keeps_its_header(tmp_path):
    path = str(tmp_path / "log.csv")
    CsvLog(path, ["step", "loss"]).write({"step": 1, "loss": 0.5})
    CsvLog(path, ["step", "loss", "data_seconds"]).write({"step": 2, "loss": 0.4,
                                                          "data_seconds": 0.1})
    assert read_csv(path) == [{"step": "1", "loss": "0.5"}, {"step": "2", "loss": "0.4"}]
    with pytest.raises(ValueError, match="not a log of this kind"):
        CsvLog(path, ["epoch", "loss"])
