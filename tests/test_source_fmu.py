"""Each native FMU is a source FMU: without its binaries, fmpy compiles it and gets identical results.

For every native FMU: copy the archive without ``binaries/``, run ``fmpy compile --all-warnings
--warning-as-error`` (fmpy 0.3.32: its CMake project ``fmpy/c-code/CMakeLists.txt`` fed from the
``SourceFiles`` of modelDescription.xml, compiler = the system cc, CMake = the ``cmake`` package in
this venv), then simulate both archives with fmpy over the cross-check input file (or the FMU's
own signals) with a stateful variant, and require every output to be bit-identical.

The CMake build is not ours: ``-O3`` (CMake's Release), ``-std=gnu*`` with GCC's default
``-ffp-contract=fast``, no ``-fvisibility=hidden``. On x86-64 without ``-march`` there is no fused
multiply-add instruction, so contraction cannot change a bit here; on an FMA target (arm64, or
``-march=native``) pass ``--cmake-options CMAKE_C_FLAGS=-ffp-contract=off`` (docs/exchange.md).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.util import read_csv

from mrcosim.build import FMUS_DIR, all_specs
from mrcosim.exchange import compliance
from mrcosim.native.toolchain import FMI2_CS_FUNCTIONS, binary_info

FMU_NAMES = sorted(all_specs())
SETTINGS = {   # a stateful variant where there is one
    "Road": {"roughness_class": "D", "seed": 7},
    "Damper": {"variant": "bouc_wen"},
    "Controller": {"variant": "improved_fuzzy"},
}
STOP = 0.5   # s of each cross-check input used


def _venv_bin() -> Path:
    return Path(sys.executable).parent


@pytest.fixture(scope="module")
def fmpy_cli() -> list[str]:
    cmake = shutil.which("cmake", path=str(_venv_bin())) or shutil.which("cmake")
    if cmake is None:
        pytest.fail("cmake is needed (pip install cmake: the 'test' extra)")
    return [sys.executable, "-m", "fmpy.cli"]


def _without_binaries(src: Path, dst: Path) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            if not item.filename.startswith("binaries/"):
                zout.writestr(item, zin.read(item))
    return dst


def _simulate(fmu: Path, name: str):
    md = read_model_description(str(fmu))
    inputs_file = FMUS_DIR / name / f"{name}_in.csv"
    kwargs = {"stop_time": STOP, "output_interval": 1e-3,
              "start_values": compliance.with_codes(md, SETTINGS.get(name, {})),
              "output": [v.name for v in md.modelVariables if v.causality == "output"]}
    if inputs_file.is_file():
        signals = read_csv(str(inputs_file))
        kwargs["input"] = signals[signals["time"] <= STOP + 1e-9]
    return simulate_fmu(str(fmu), **kwargs)


@pytest.mark.parametrize("name", FMU_NAMES)
def test_fmpy_compiles_the_sources_and_the_results_are_identical(native_fmu_dir, fmpy_cli, tmp_path, name):
    original = native_fmu_dir / f"{name}.fmu"
    source_only = _without_binaries(original, tmp_path / f"{name}.fmu")
    md = read_model_description(str(source_only))
    assert md.buildConfigurations, "modelDescription.xml lists no SourceFiles"
    with zipfile.ZipFile(source_only) as zf:
        listed = set(md.buildConfigurations[0].sourceFileSets[0].sourceFiles)
        assert {f"sources/{f}" for f in listed} <= set(zf.namelist())
        assert not [n for n in zf.namelist() if n.startswith("binaries/")]

    env = {**os.environ, "PATH": f"{_venv_bin()}{os.pathsep}{os.environ.get('PATH', '')}"}
    done = subprocess.run([*fmpy_cli, "compile", "--all-warnings", "--warning-as-error", str(source_only)],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600)
    assert done.returncode == 0, (done.stdout + done.stderr)[-4000:]
    with zipfile.ZipFile(source_only) as zf:
        built = [n for n in zf.namelist() if n.startswith("binaries/") and not n.endswith("/")]
        assert built == [f"binaries/linux64/{md.coSimulation.modelIdentifier}.so"]
        (tmp_path / "built.so").write_bytes(zf.read(built[0]))
    info = binary_info(tmp_path / "built.so")
    assert set(FMI2_CS_FUNCTIONS) <= set(info.exports)

    ours, theirs = _simulate(original, name), _simulate(source_only, name)
    assert ours.dtype.names == theirs.dtype.names and len(ours) == len(theirs) > 100
    for column in ours.dtype.names:
        np.testing.assert_array_equal(theirs[column], ours[column], err_msg=column)
