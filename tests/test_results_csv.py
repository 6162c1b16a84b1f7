"""results.csv is exact: every double reads back bit for bit, whatever its magnitude or sign."""
from __future__ import annotations

import csv

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mrcosim.master.results import write_csv

EDGES = [0.0, -0.0, 1.0, -1.0, 0.1, 1e-5, 1e22, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
         123456789012345680.0, 0.30000000000000004]


def _read(path):
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array([[float(v) for v in row] for row in rows[1:]]).reshape(len(rows) - 1, len(rows[0]))


def _same_bits(a, b) -> bool:
    return np.array_equal(np.asarray(a, dtype=float).view(np.uint64), np.asarray(b, dtype=float).view(np.uint64))


def test_edge_values_read_back_bit_for_bit_under_a_quoted_cross_check_header(tmp_path):
    columns = {"time": np.arange(len(EDGES)) * 1e-3, "Vehicle.body_acceleration": np.array(EDGES),
               "Damper.force": -np.array(EDGES)}
    write_csv(tmp_path / "results.csv", columns)
    assert (tmp_path / "results.csv").read_text(encoding="utf-8").splitlines()[0] == \
        '"time","Vehicle.body_acceleration","Damper.force"'
    header, data = _read(tmp_path / "results.csv")
    assert header == list(columns)
    for i, name in enumerate(columns):
        assert _same_bits(data[:, i], columns[name]), name


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, st.integers(1, 50), elements=st.floats(allow_nan=False, allow_infinity=False)))
def test_any_finite_series_reads_back_bit_for_bit(tmp_path_factory, values):
    path = tmp_path_factory.mktemp("csv") / "results.csv"
    write_csv(path, {"time": np.arange(values.size, dtype=float), "x": values})
    _, data = _read(path)
    assert _same_bits(data[:, 1], values)


def test_an_empty_run_writes_the_header_only(tmp_path):
    write_csv(tmp_path / "results.csv", {"time": np.empty(0), "x": np.empty(0)})
    assert (tmp_path / "results.csv").read_text(encoding="utf-8") == '"time","x"\n'
