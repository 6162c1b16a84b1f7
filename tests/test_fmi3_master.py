"""The master runs FMI 3.0 co-simulation FMUs, alone and mixed with FMI 2.0 ones (issue 15, item 3).

Our own FMI 3.0 FMUs are not built here yet, so the FMUs are the Reference-FMUs corpus
(``../shared/hosts/reference-fmus``, hosts/README.md): each FMI 3.0 model alone against fmpy's own
simulate_fmu (the same doStep sequence: the same numbers, bit for bit), and a mixed system where a 2.0
Feedthrough feeds a 3.0 Feedthrough from a 3.0 VanDerPol, from a scenario and from an SSP. Where the
corpus is absent, every test here skips with that reason.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from mrcosim import cli
from mrcosim.master import cosim as cosim_module
from mrcosim.master.cosim import ConfigurationError, CoSimulation, Recorder, run_loop
from mrcosim.master.run import run
from mrcosim.master.ssp import Component, Connector, SystemStructure

from corpus import CORPUS, copy_mixed_fmus, mixed_scenario, needs_corpus

pytestmark = needs_corpus

STEP, STOP = 0.01, 1.0
# FMI 3.0 model -> its Float64 outputs (Stair's only output is an Int32 counter: it runs, nothing is recorded)
ALONE = {"Dahlquist": ["x"], "VanDerPol": ["x0", "x1"], "BouncingBall": ["h", "v"], "Stair": [],
         "Feedthrough": ["Float64_continuous_output", "Float64_discrete_output"]}


RECORD = ["Oscillator.x0", "Oscillator.x1", "Through2.Float64_continuous_output",
          "Through3.Float64_continuous_output"]


def _scenario(folder: Path, engine: str = "master") -> Path:
    return mixed_scenario(folder, "mixed-fmi", RECORD, engine, STEP, STOP, experiment=f"output_interval = {STEP}")


@pytest.fixture(scope="module")
def mixed(tmp_path_factory) -> Path:
    """A folder with the mixed system's scenario, SSD and FMUs (the 2.0 Feedthrough renamed)."""
    folder = tmp_path_factory.mktemp("mixed")
    copy_mixed_fmus(folder)
    _scenario(folder)
    return folder


def _alone(name: str) -> CoSimulation:
    system = SystemStructure(name, (Component(name, f"resources/{name}.fmu", ()),), ())
    return CoSimulation(system, {name: CORPUS / "3.0" / f"{name}.fmu"}, {}, STEP, coupling="jacobi", stop_time=STOP)


@pytest.mark.parametrize("name", sorted(ALONE))
def test_an_fmi3_fmu_alone_gives_fmpys_numbers_bit_for_bit(name):
    from fmpy import simulate_fmu
    outputs = ALONE[name]
    cosim = _alone(name)
    recorder = Recorder([(name, o) for o in outputs], 1)
    run_loop(cosim, recorder, round(STOP / STEP))
    assert len(recorder.time) == round(STOP / STEP) + 1
    if not outputs:
        return
    ref = simulate_fmu(str(CORPUS / "3.0" / f"{name}.fmu"), fmi_type="CoSimulation", stop_time=STOP,
                       step_size=STEP, output_interval=STEP, output=outputs)
    np.testing.assert_array_equal(recorder.time, ref["time"])
    for j, out in enumerate(outputs):
        np.testing.assert_array_equal(recorder.rows[:, j], ref[out], err_msg=f"{name}.{out}")


def test_fmi3_calls_take_the_planned_ctypes_path(monkeypatch):
    """The plan's calls to an FMI 3.0 FMU reach fmi3GetFloat64/fmi3DoStep through the fast path."""
    seen = []
    original = cosim_module._untyped

    def untyped(fmu, name):
        fn = original(fmu, name)

        def counted(*args):
            seen.append(name)
            return fn(*args)
        return counted
    monkeypatch.setattr(cosim_module, "_untyped", untyped)
    cosim = _alone("VanDerPol")
    run_loop(cosim, Recorder([("VanDerPol", "x0")], 1), 10)
    assert seen.count("fmi3DoStep") == 10 and seen.count("fmi3GetFloat64") == 11   # the recorder's reads


def test_a_mixed_fmi2_fmi3_system_runs_from_a_scenario(mixed):
    result = run(mixed / "mixed.toml", fmu_dir=mixed)
    assert result.complete, [r.error for r in result.runs]
    columns = result.runs[0].columns
    x0 = columns["Oscillator.x0"]
    assert len(x0) == round(STOP / STEP) + 1 and np.ptp(x0) > 0.1   # the oscillator moves
    # Jacobi propagate sets each feedthrough's input before the next one reads: the same value all along
    np.testing.assert_array_equal(columns["Through2.Float64_continuous_output"], x0)
    np.testing.assert_array_equal(columns["Through3.Float64_continuous_output"], x0)


def test_a_mixed_system_runs_from_its_exported_ssp(mixed, tmp_path, capsys):
    from mrcosim.exchange.ssp_export import export_ssp
    ssp = export_ssp(mixed / "mixed.toml", "only", out=tmp_path / "mixed.ssp", fmu_dir=mixed)
    direct = run(mixed / "mixed.toml", fmu_dir=mixed).runs[0].columns
    assert cli.main(["run", str(ssp), "--out", str(tmp_path / "out"), "--jobs", "1"]) == 0
    from mrcosim.master.bindings import open_ssp
    from mrcosim.master.scenario import load_scenario
    data, fmus, extracted = open_ssp(ssp)
    try:
        again = run(load_scenario(data, origin=str(ssp)), fmu_dir=fmus).runs[0].columns
    finally:
        shutil.rmtree(extracted, ignore_errors=True)
    for name in RECORD:
        np.testing.assert_array_equal(again[name], direct[name], err_msg=name)


def test_the_container_engine_refuses_fmi3_fmus_by_name(mixed, tmp_path):
    for fmu in mixed.glob("*.fmu"):
        shutil.copy(fmu, tmp_path)
    with pytest.raises(ConfigurationError, match=r"experiment.engine: engine 'container': the container holds "
                                                 r"FMI 2.0 FMUs only; Oscillator, Through3 are FMI 3.0$"):
        run(_scenario(tmp_path, engine="container"), fmu_dir=tmp_path)


def test_an_fmi3_connection_of_another_type_is_refused_by_name(tmp_path):
    system = SystemStructure("x", (
        Component("A", "resources/Feedthrough.fmu", (Connector("Int8_output", "output"),)),
        Component("B", "resources/Feedthrough.fmu", (Connector("Float64_continuous_input", "input"),))),
        ())
    from mrcosim.master.ssp import Connection
    system = SystemStructure("x", system.components, (Connection("A", "Int8_output", "B", "Float64_continuous_input"),))
    fmus = {"A": CORPUS / "3.0" / "Feedthrough.fmu", "B": CORPUS / "3.0" / "Feedthrough.fmu"}
    with pytest.raises(ConfigurationError, match=r"connection .*: type Int8 cannot feed type Float64"):
        CoSimulation(system, fmus, {}, STEP, coupling="jacobi")
