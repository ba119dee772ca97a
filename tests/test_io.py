"""The CSV log helper keeps every value under its own column."""

import csv

import pytest

from s2p_gym.io import append_csv_row


def read(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_append_csv_row_writes_the_header_once(tmp_path):
    path = tmp_path / "log.csv"
    append_csv_row(path, ["step", "loss"], [1, 0.5])
    append_csv_row(path, ["step", "loss"], [2, 0.25])
    assert path.read_text().splitlines() == ["step,loss", "1,0.5", "2,0.25"]


def test_append_csv_row_widens_the_file_for_new_columns(tmp_path):
    path = tmp_path / "log.csv"
    append_csv_row(path, ["step", "l1"], [1, 0.5])
    # A resumed run that logs other figures, in another order.
    append_csv_row(path, ["step", "psnr", "l1"], [2, 21.5, 0.4])
    append_csv_row(path, ["l1", "step"], [0.3, 3])
    assert read(path) == [
        {"step": "1", "l1": "0.5", "psnr": ""},
        {"step": "2", "l1": "0.4", "psnr": "21.5"},
        {"step": "3", "l1": "0.3", "psnr": ""},
    ]
    assert not list(tmp_path.glob(".*.tmp"))  # no temp file of the rewrite is left behind


def test_append_csv_row_rejects_a_row_of_another_length(tmp_path):
    with pytest.raises(ValueError, match="2 column names for 3 values"):
        append_csv_row(tmp_path / "log.csv", ["a", "b"], [1, 2, 3])
