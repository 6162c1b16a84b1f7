"""A container FMU built from the native FMUs needs no Python at all.

``mrcosim export-container --fmu-dir <native FMUs>`` wraps Road, Vehicle, Damper and Controller
in fmpy's container FMU (mrcosim.exchange.container). Shown here:

- no binary in the archive (fmpy's container binary for every platform, every nested FMU's
  binaries) imports libpython or any python* library, and the archive holds no Python code;
  the container says ``needsExecutionTool="false"``;
- its darwin64 binary is one universal Mach-O (x86_64 and arm64);
- it runs in the C host (native/fmu_host.c, loader path without Python) and gives, bit for bit,
  what fmpy gives for the container and what our master gives with ``sequential-transfer``.
"""
from __future__ import annotations

import re
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

from mrcosim.build import REPO
from mrcosim.exchange import compliance
from mrcosim.exchange.container import OUTPUTS, export_container
from mrcosim.master.cosim import Recorder, run_loop
from mrcosim.master.run import prepare
from mrcosim.master.scenario import load_scenario
from mrcosim.native.toolchain import ToolchainError, binary_info

SCENARIO = REPO / "scenarios" / "paper-table4.toml"
CASE, SEED, STOP = "fuzzy", 2, 0.3
PYTHON = re.compile(r"python", re.IGNORECASE)
BINARY = re.compile(r"(^|/)binaries/[^/]+/[^/]+\.(so|dll|dylib)$")


@pytest.fixture(scope="module")
def container(native_fmu_dir, tmp_path_factory):
    # SSD order (sequential-transfer), so that every sample, the first included, is comparable with the master
    return export_container(SCENARIO, CASE, out=tmp_path_factory.mktemp("native-container") / "QuarterCar.fmu",
                            seed=SEED, fmu_dir=native_fmu_dir, overrides=['experiment.coupling="sequential-transfer"'])


@pytest.fixture(scope="module")
def binaries(container, tmp_path_factory) -> dict[str, object]:
    """archive path -> BinaryInfo of every shared library in the container."""
    folder = tmp_path_factory.mktemp("container-binaries")
    out = {}
    with zipfile.ZipFile(container) as zf:
        for k, name in enumerate(n for n in zf.namelist() if BINARY.search(n)):
            path = folder / f"{k}_{name.rsplit('/', 1)[-1]}"
            path.write_bytes(zf.read(name))
            out[name] = binary_info(path)
    return out


def test_the_container_holds_the_four_native_fmus_and_no_python_code(container):
    with zipfile.ZipFile(container) as zf:
        names = zf.namelist()
    for comp in ("Road", "Vehicle", "Damper", "Controller"):
        for platform, suffix in (("linux64", "so"), ("win64", "dll"), ("darwin64", "dylib")):
            assert f"resources/{comp}/binaries/{platform}/{comp}.{suffix}" in names
    assert [n for n in names if n.endswith((".py", ".pyc")) or "pythonfmu" in n] == []
    assert read_model_description(str(container)).coSimulation.needsExecutionTool is False


def test_no_binary_in_the_container_imports_python(binaries):
    assert len(binaries) == 3 + 4 * 3   # the container's for three platforms, three per nested FMU
    assert {name: [lib for lib in info.imports if PYTHON.search(lib)] for name, info in binaries.items()
            if any(PYTHON.search(lib) for lib in info.imports)} == {}
    for name, info in binaries.items():
        assert info.imports, name   # each was read: a binary without imports would be suspicious


def test_the_container_darwin64_binary_is_universal(binaries):
    info = binaries["binaries/darwin64/container_fmu.dylib"]
    assert info.universal and sorted(info.architectures) == ["arm64", "x86_64"]


def test_binary_info_refuses_what_is_not_a_binary(tmp_path):
    (tmp_path / "x.so").write_bytes(b"#!/bin/sh\n")
    with pytest.raises(ToolchainError, match="not an ELF, PE or Mach-O"):
        binary_info(tmp_path / "x.so")


def _ours_sequential(fmu_dir):
    scen = load_scenario(SCENARIO, [f"experiment.seeds=[{SEED}]", f"experiment.stop_time={STOP}",
                                    "experiment.coupling=\"sequential-transfer\"", "experiment.warmup=0.0"])
    _, plans = prepare(scen, fmu_dir)
    _, _, cosim, _ = next(p for p in plans if p[0].name == CASE)
    recorder = Recorder([(c, v) for _, c, v in OUTPUTS], 1)
    run_loop(cosim, recorder, round(STOP / scen.experiment.step))
    return {f"{c}.{v}": np.asarray(x) for (c, v), x in zip(recorder.variables, zip(*recorder.rows))}


def test_native_container_runs_in_the_c_host_like_fmpy_and_our_master(container, native_fmu_dir, c_host, tmp_path):
    rows, names = compliance.run_c_host(c_host, container, {}, STOP, 1e-3, tmp_path)   # no libpython on the path
    assert rows.shape == (round(STOP / 1e-3) + 1, 1 + len(OUTPUTS))
    fmpy_result = simulate_fmu(str(container), stop_time=STOP, output_interval=1e-3)
    mine = _ours_sequential(native_fmu_dir)
    column = {name: i for i, name in enumerate(names, start=1)}
    for out, comp, var in OUTPUTS:
        np.testing.assert_array_equal(rows[:, column[out]], fmpy_result[out], err_msg=out)
        np.testing.assert_array_equal(rows[:, column[out]], mine[f"{comp}.{var}"], err_msg=out)
    assert np.ptp(rows[:, column["current"]]) > 0.01   # the fuzzy controller really acts
