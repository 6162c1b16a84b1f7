"""results.mat is written without scipy (master/matfile.py) and stays the bytes scipy's savemat gives."""
from __future__ import annotations

import io

import numpy as np
import pytest
from scipy.io import loadmat, savemat

from mrcosim.master.matfile import mat_bytes
from mrcosim.master.results import _MAT_HEADER, write_mat

RNG = np.random.default_rng(17)


def _scipy(variables: dict) -> bytes:
    buffer = io.BytesIO()
    savemat(buffer, variables, oned_as="column")
    data = bytearray(buffer.getvalue())
    data[:116] = _MAT_HEADER   # scipy's header carries its creation time; ours is fixed
    return bytes(data)


CASES = {
    "empty series": {"time": np.empty(0), "Vehicle": {"body_acceleration": np.empty(0)}},
    "one sample": {"time": np.zeros(1), "Road": {"road_height": np.ones(1)}},
    "odd length and long names": {"time": np.arange(7) * 0.1,
                                  "Damper": {"damper_force_velocity_gradient": RNG.standard_normal(7),
                                             "applied_current": RNG.standard_normal(7)}},
    "a run's info": {"time": np.arange(1001) * 1e-3, "Vehicle": {"x": RNG.standard_normal(1001)},
                     "info": {"scenario": "paper-table4", "case": "fuzzy", "seed": -1, "complete": 1,
                              "error": ""}},
    "short and long texts, large integers": {"info": {"a": "x", "bcd": "abcd", "e": "five5", "seed": 2 ** 40,
                                                      "neg": -(2 ** 62), "error": "diverged at t = 1 s"}},
    "special doubles": {"time": np.array([np.nan, np.inf, -np.inf, -0.0, 5e-324])},
}


@pytest.mark.parametrize("name", CASES)
def test_the_bytes_are_those_of_scipy_savemat(name):
    assert mat_bytes(CASES[name], _MAT_HEADER.decode("ascii")) == _scipy(CASES[name])


def test_write_mat_reads_back_in_scipy(tmp_path):
    columns = {"time": np.arange(5) * 0.5, "Vehicle.body_acceleration": RNG.standard_normal(5),
               "Road.road_height": RNG.standard_normal(5)}
    write_mat(tmp_path / "r.mat", columns, {"scenario": "s", "case": "c", "seed": 3, "complete": 0,
                                            "error": "stopped"})
    mat = loadmat(tmp_path / "r.mat", squeeze_me=True, struct_as_record=False)
    np.testing.assert_array_equal(mat["time"], columns["time"])
    np.testing.assert_array_equal(mat["Vehicle"].body_acceleration, columns["Vehicle.body_acceleration"])
    assert mat["info"].error == "stopped" and mat["info"].seed == 3


def test_a_field_name_matlab_cannot_read_is_refused_as_scipy_does():
    long = "x" * 32
    with pytest.raises(ValueError, match="restricted to 31"):
        mat_bytes({"S": {long: np.zeros(1)}}, "h")
    with pytest.raises(ValueError, match="restricted to 31"):
        _scipy({"S": {long: np.zeros(1)}})
