"""Exchange defects (issue 11): SSD ParameterBindings applied, `mrcosim run` of an .ssp, --step vs --set.

The exported fuzzy case carries its parameters as ParameterBindings (inline or .ssv); a run of the
archive, or of a scenario on its SSD, must give the case's result, the scenario's own values
staying above the bindings.
"""
from __future__ import annotations

import json
import zipfile
from argparse import Namespace
from pathlib import Path

import pytest

from mrcosim.cli import main
from mrcosim.exchange.ssp_export import export_ssp
from mrcosim.master.bindings import open_ssp, parameter_bindings
from mrcosim.master.cli import step_overrides
from mrcosim.master.run import run
from mrcosim.master.ssp import SystemStructureError

ROOT = Path(__file__).resolve().parents[1]
TABLE4 = ROOT / "scenarios" / "paper-table4.toml"
STOP = 1.5
KPI = "rms_body_acceleration"


@pytest.fixture(scope="module")
def fuzzy_reference(fmu_dir):
    """The fuzzy case of paper-table4 on road seed 2, run from the scenario itself."""
    result = run(TABLE4, overrides=[f"experiment.stop_time={STOP}", "experiment.warmup=0.5", "experiment.seeds=[2]"],
                 fmu_dir=fmu_dir)
    return result.runs_of("fuzzy")[0].kpis


@pytest.fixture(scope="module", params=["inline", "ssv"])
def fuzzy_ssp(request, fmu_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp(f"ssp-{request.param}") / "fuzzy.ssp"
    return export_ssp(TABLE4, "fuzzy", out=out, seed=2, fmu_dir=fmu_dir, stop_time=STOP,
                      overrides=["experiment.warmup=0.5"], parameters=request.param)


def test_bindings_are_read_inline_and_from_ssv(fuzzy_ssp, tmp_path):
    with zipfile.ZipFile(fuzzy_ssp) as zf:
        zf.extractall(tmp_path)
    bound = parameter_bindings(tmp_path / "SystemStructure.ssd")
    assert bound["Controller"]["variant"].value == 2   # fuzzy, as its Integer code (spec.SELECTOR_TYPE)
    assert bound["Road"]["seed"].value == 2
    assert isinstance(bound["Vehicle"]["ms"].value, float) and bound["Vehicle"]["ms"].unit == "kg"


def test_mrcosim_run_of_an_ssp_gives_the_case_result(fuzzy_ssp, fuzzy_reference, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(fuzzy_ssp), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    (case,) = summary["cases"]
    kpis = case["kpis"]
    assert kpis[KPI] == pytest.approx(fuzzy_reference[KPI], rel=1e-12)


def _scenario_on(ssd: Path, path: Path, extra: str = "") -> Path:
    path.write_text(f"""[scenario]
name = "on-ssd"
description = "a scenario on an exported SSD, no parameters of its own but the warm-up"
system = "{ssd.as_posix()}"
[experiment]
stop_time = {STOP}
step = 0.001
warmup = 0.5
{extra}""")
    return path


def test_a_scenario_on_an_ssd_with_bindings_runs_the_bound_case(fuzzy_ssp, fuzzy_reference, fmu_dir, tmp_path):
    with zipfile.ZipFile(fuzzy_ssp) as zf:
        zf.extractall(tmp_path / "x")
    scenario = _scenario_on(tmp_path / "x" / "SystemStructure.ssd", tmp_path / "s.toml")
    kpis = run(scenario, fmu_dir=fmu_dir).runs[0].kpis
    assert kpis[KPI] == pytest.approx(fuzzy_reference[KPI], rel=1e-12)


def test_the_scenario_values_stay_above_the_bindings(fuzzy_ssp, fuzzy_reference, fmu_dir, tmp_path):
    with zipfile.ZipFile(fuzzy_ssp) as zf:
        zf.extractall(tmp_path / "x")
    scenario = _scenario_on(tmp_path / "x" / "SystemStructure.ssd", tmp_path / "s.toml",
                            '[components.Controller]\nparameters = { variant = "passive", "passive.current" = 0.0 }\n')
    r = run(scenario, fmu_dir=fmu_dir).runs[0]
    assert r.parameters["Controller"]["variant"] == "passive"
    assert r.parameters["Road"]["seed"] == 2                      # the binding where the scenario is silent
    assert r.kpis[KPI] != pytest.approx(fuzzy_reference[KPI], rel=1e-3)


def test_a_binding_source_outside_the_ssd_folder_is_refused(fuzzy_ssp, tmp_path):
    with zipfile.ZipFile(fuzzy_ssp) as zf:
        zf.extractall(tmp_path / "x")
    ssd = tmp_path / "x" / "SystemStructure.ssd"
    text = ssd.read_text()
    if 'source="resources/Road.ssv"' not in text:
        text = text.replace("<ssd:ParameterBindings>", '<ssd:ParameterBindings><ssd:ParameterBinding '
                                                       'source="../outside.ssv"/>', 1)
    else:
        text = text.replace('source="resources/Road.ssv"', 'source="../outside.ssv"')
    ssd.write_text(text)
    with pytest.raises(SystemStructureError, match="outside the folder of the SSD"):
        parameter_bindings(ssd)


@pytest.mark.parametrize("name", ["../evil.txt", "/abs/evil.txt", "a/../../evil.txt"])
def test_an_ssp_with_an_unsafe_entry_is_not_extracted(tmp_path, name):
    archive = tmp_path / "bad.ssp"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("SystemStructure.ssd", "<x/>")
        zf.writestr(name, "x")
    with pytest.raises(SystemStructureError, match="refusing to extract it"):
        open_ssp(archive)
    assert main(["run", str(archive)]) == 2
    assert not (tmp_path.parent / "evil.txt").exists()


# ------------------------------------------------------------------ --step and --set output_interval

@pytest.mark.parametrize("sets,step,expected", [
    (["experiment.output_interval=0.01"], 0.001, ["experiment.output_interval=0.01", "experiment.step=0.001"]),
    ([], 0.001, ["experiment.step=0.001", "experiment.output_interval=0.001"]),
    (["components.Road.parameters.seed=3"], None, ["components.Road.parameters.seed=3"]),
])
def test_step_keeps_an_explicit_output_interval(sets, step, expected):
    assert step_overrides(Namespace(set=sets, stop_time=None, step=step)) == expected


def test_run_with_step_and_an_explicit_output_interval_records_at_that_interval(fmu_dir, tmp_path):
    out = tmp_path / "out"
    code = main(["run", str(ROOT / "scenarios" / "passive-linear.toml"), "--step", "0.001", "--stop-time", "0.1",
                 "--set", "experiment.warmup=0.0", "--set", "experiment.output_interval=0.01",
                 "--fmu-dir", str(fmu_dir), "--out", str(out)])
    assert code == 0
    (csv,) = out.rglob("results.csv")
    rows = csv.read_text().splitlines()
    assert len(rows) - 1 == 11   # t = 0, 0.01, ..., 0.1


# ------------------------------------------------------------------ Vehicle states as start values

def test_vehicle_states_set_before_initialization_are_where_it_starts(fmu_dir):
    """fmusim and fmpy set start values of initial="exact" variables before initialization; the
    Vehicle's states are such outputs, and the car starts from them (a free vibration from zs0)."""
    from fmpy import simulate_fmu

    from mrcosim.physics.vehicle import QuarterCar, QuarterCarParameters
    from mrcosim.spec import VEHICLE
    start = {"body_displacement": 0.01, "wheel_velocity": -0.2}
    result = simulate_fmu(str(fmu_dir / "Vehicle.fmu"), stop_time=0.05, output_interval=0.01, start_values=start,
                          output=["body_displacement", "wheel_velocity", "suspension_deflection"])
    assert result["body_displacement"][0] == 0.01 and result["wheel_velocity"][0] == -0.2
    assert result["suspension_deflection"][0] == 0.01
    params = VEHICLE.defaults()
    car = QuarterCar(QuarterCarParameters.from_dict(params), params["max_internal_step"], [0.01, 0.0, 0.0, -0.2])
    for _ in range(5):
        car.step(0.01, 0.0, 0.0, 0.0)
    assert result["body_displacement"][-1] == pytest.approx(car.x[0], rel=1e-12)


def test_a_derived_start_value_that_contradicts_the_states_is_refused(fmu_dir):
    from fmpy import simulate_fmu
    from fmpy.fmi1 import FMICallException
    messages = []

    def logger(component, instance, status, category, message):
        messages.append(message.decode("utf-8", "replace"))
    with pytest.raises(FMICallException) as info:
        simulate_fmu(str(fmu_dir / "Vehicle.fmu"), stop_time=0.01, start_values={"suspension_deflection": 0.3},
                     logger=logger)
    assert info.value.status == 3   # fmi2Error at fmi2ExitInitializationMode
    assert any("start value of 'suspension_deflection' (0.3) contradicts body_displacement - wheel_displacement"
               in m for m in messages), messages
