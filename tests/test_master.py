"""The co-simulation master: SSP wiring, stepping order, couplings, failures, recorder, results.

Oracles: the SSP 1.0 XSD shipped with fmpy (validated with lxml here), the
structure derived by port name from the component specs, values written into
the wiring by the test (linear transformations), a base-rate run compared
sample by sample with a sub-sampled or multi-rate one, and the file readers
of fmpy, numpy and scipy. All runs are short (0.05-2 s of simulated time).
"""
from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.util import read_csv
from lxml import etree
from scipy.io import loadmat

import mrcosim
from mrcosim.build import all_specs
from mrcosim.master import (ConfigurationError, CoSimulation, Result, SystemStructureError, derive_system,
                            read_ssd, run, write_ssd)
from mrcosim.master.scenario import DEFAULT_RECORD
from mrcosim.master.ssp import Connection, SystemStructure

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src"
QUARTER_CAR = REPO / "models" / "quarter-car.ssd"
SCENARIOS = REPO / "scenarios"
SSP_XSD = Path(fmpy.__file__).parent / "ssp" / "schema" / "SystemStructureDescription.xsd"
LOOP = ("Road", "Vehicle", "Damper", "Controller")
KPI_KEYS = ("rms_body_acceleration", "rms_body_acceleration_wk", "rms_suspension_deflection",
            "rms_tyre_deflection", "rms_dynamic_tyre_load")
ROAD_HEIGHT_CONNECTION = ('<ssd:Connection startElement="Road" startConnector="road_height" '
                          'endElement="Vehicle" endConnector="road_height" />')
ROAD_VELOCITY_CONNECTION = ('<ssd:Connection startElement="Road" startConnector="road_velocity" '
                            'endElement="Vehicle" endConnector="road_velocity" />')

# A short quarter-car scenario on a system structure next to it (``system`` is then a relative path).
SCENARIO = """\
{extra}
[scenario]
name = "wiring"
description = "short run on a test system structure"
system = "{system}"

[experiment]
stop_time = {stop}
step = 0.001
output_interval = 0.001
warmup = 0.0

[components.Damper]
parameter_set = "damper-linear-1500"

[components.Controller]
parameters = {{ variant = "passive" }}
"""


def fmu_paths(fmu_dir: Path, names=LOOP) -> dict[str, Path]:
    return {n: Path(fmu_dir) / f"{n}.fmu" for n in names}


def ssd_text() -> str:
    return QUARTER_CAR.read_text(encoding="utf-8")


def write_case(tmp_path: Path, ssd: str, stop: float = 0.05, extra: str = "") -> Path:
    (tmp_path / "system.ssd").write_text(ssd, encoding="utf-8")
    path = tmp_path / "scenario.toml"
    path.write_text(SCENARIO.format(system="system.ssd", stop=stop, extra=extra), encoding="utf-8")
    return path


def replace_once(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, f"fixture edit: {old!r} occurs {text.count(old)} times"
    return text.replace(old, new)


def line_of(text: str, fragment: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), 1) if fragment in line)


# ----------------------------------------------------------------- SSD: read, validate, derive, write

@pytest.mark.parametrize("path", sorted((REPO / "models").glob("*.ssd")), ids=lambda p: p.stem)
def test_shipped_ssd_validates_against_the_ssp_1_0_schema(path):
    schema = etree.XMLSchema(etree.parse(str(SSP_XSD)))
    assert schema.validate(etree.parse(str(path))), schema.error_log


def test_quarter_car_ssd_equals_the_structure_derived_by_port_name():
    specs = all_specs()
    derived = derive_system("quarter-car", [specs[n] for n in LOOP])
    shipped = read_ssd(QUARTER_CAR)
    assert shipped.name == derived.name
    assert {c.name: c for c in shipped.components} == {c.name: c for c in derived.components}
    assert set(shipped.connections) == set(derived.connections)
    assert len(shipped.connections) == len(derived.connections) == 12


def test_derived_wiring_feeds_every_input_of_the_loop():
    # The port contract: every input of the four components has exactly one source by name.
    specs = all_specs()
    derived = derive_system("quarter-car", [specs[n] for n in LOOP])
    fed = {(c.end_element, c.end_connector) for c in derived.connections}
    inputs = {(n, v.name) for n in LOOP for v in specs[n].by_causality("input")}
    assert fed == inputs


def test_ssd_round_trip_preserves_the_structure_and_transformations(tmp_path):
    shipped = read_ssd(QUARTER_CAR)
    scaled = [Connection(c.start_element, c.start_connector, c.end_element, c.end_connector, 2.0, 0.25)
              if c.end_connector == "road_height" else c for c in shipped.connections]
    for system in (shipped, SystemStructure(shipped.name, shipped.components, tuple(scaled))):
        path = write_ssd(system, tmp_path / "rt.ssd", default_experiment={"startTime": 0.0, "stopTime": 2.0})
        back = read_ssd(path)
        assert back == system
        assert back.path == path
    assert any(c.factor == 2.0 and c.offset == 0.25 for c in back.connections)


SCHEMA_BAD = [
    ("component-without-source", lambda t: replace_once(t, ' source="resources/Damper.fmu"', ""),
     '<ssd:Component name="Damper"'),
    ("connection-without-end-connector",
     lambda t: replace_once(t, ROAD_VELOCITY_CONNECTION,
                            ROAD_VELOCITY_CONNECTION.replace(' endConnector="road_velocity"', "")),
     'startConnector="road_velocity"'),
    ("unknown-connector-kind", lambda t: replace_once(t, '<ssd:Connector name="distance" kind="output">',
                                                      '<ssd:Connector name="distance" kind="sideways">'),
     'name="distance"'),
    ("wrong-root-element", lambda t: "<?xml version='1.0' encoding='UTF-8'?>\n<SystemStructure name=\"x\"/>\n",
     "<SystemStructure"),
]


@pytest.mark.parametrize("change, where", [b[1:] for b in SCHEMA_BAD], ids=[b[0] for b in SCHEMA_BAD])
def test_ssd_failing_the_schema_names_the_file_and_line(tmp_path, change, where):
    text = change(ssd_text())
    path = tmp_path / "bad.ssd"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(SystemStructureError) as info:
        read_ssd(path)
    message = str(info.value)
    assert str(path) in message and "schema" in message
    assert f"line {line_of(text, where)}" in message, message


def test_ssd_that_is_not_xml_names_the_file(tmp_path):
    path = tmp_path / "broken.ssd"
    path.write_text(ssd_text()[:500], encoding="utf-8")
    with pytest.raises(SystemStructureError, match="not well-formed") as info:
        read_ssd(path)
    assert str(path) in str(info.value)


def test_connection_to_an_unknown_component_names_it(tmp_path):
    path = tmp_path / "bad.ssd"
    path.write_text(replace_once(ssd_text(), ROAD_VELOCITY_CONNECTION,
                                 ROAD_VELOCITY_CONNECTION.replace('startElement="Road"', 'startElement="Rood"')))
    with pytest.raises(SystemStructureError, match="'Rood'") as info:
        read_ssd(path)
    assert str(path) in str(info.value)


def test_connection_to_a_variable_that_does_not_exist_names_component_and_variable(tmp_path, fmu_dir):
    ssd = replace_once(ssd_text(), ROAD_HEIGHT_CONNECTION,
                       ROAD_HEIGHT_CONNECTION.replace('startConnector="road_height"', 'startConnector="road_heigth"'))
    with pytest.raises(ConfigurationError) as info:
        run(write_case(tmp_path, ssd), fmu_dir=fmu_dir)
    message = str(info.value)
    assert "'Road'" in message and "'road_heigth'" in message
    assert "road_height" in message.split("road_heigth'", 1)[1]   # the suggestion


def test_connection_from_an_input_is_refused(tmp_path, fmu_dir):
    # Vehicle.road_height is an input: it cannot drive Controller.body_velocity.
    ssd = ssd_text().replace(
        '<ssd:Connection startElement="Vehicle" startConnector="body_velocity" endElement="Controller"',
        '<ssd:Connection startElement="Vehicle" startConnector="road_height" endElement="Controller"')
    with pytest.raises(ConfigurationError, match=r"Vehicle\.road_height is an input, not an output"):
        run(write_case(tmp_path, ssd), fmu_dir=fmu_dir)


def unit_mismatch_ssd(transformation: str = "") -> str:
    # Road.distance (m) into Vehicle.road_velocity (m/s), instead of Road.road_velocity.
    new = ROAD_VELOCITY_CONNECTION.replace('startConnector="road_velocity"', 'startConnector="distance"')
    if transformation:
        new = new.replace(" />", f">{transformation}</ssd:Connection>")
    return replace_once(ssd_text(), ROAD_VELOCITY_CONNECTION, new)


def test_connecting_different_units_without_a_conversion_is_an_error(tmp_path, fmu_dir):
    with pytest.raises(ConfigurationError) as info:
        run(write_case(tmp_path, unit_mismatch_ssd()), fmu_dir=fmu_dir)
    message = str(info.value)
    assert "Road.distance -> Vehicle.road_velocity" in message
    assert "'m'" in message and "'m/s'" in message and "LinearTransformation" in message


def test_connecting_different_units_with_a_declared_conversion_runs_and_applies_it(tmp_path, fmu_dir):
    ssd = unit_mismatch_ssd('<ssc:LinearTransformation factor="0.001" offset="-0.002" />')
    path = write_case(tmp_path, ssd, extra='record = ["Road.distance", "Vehicle.road_velocity"]\n')
    result = run(path, fmu_dir=fmu_dir)
    assert result.complete
    cols = result.runs[0].columns
    np.testing.assert_array_equal(cols["Vehicle.road_velocity"], cols["Road.distance"] * 0.001 - 0.002)


def test_linear_transformation_scales_the_road_height_the_vehicle_sees(tmp_path, fmu_dir):
    ssd = replace_once(ssd_text(), ROAD_HEIGHT_CONNECTION, ROAD_HEIGHT_CONNECTION.replace(
        " />", '><ssc:LinearTransformation factor="2.0" offset="0.001" /></ssd:Connection>'))
    extra = 'record = ["Road.road_height", "Vehicle.road_height", "Vehicle.wheel_displacement", ' \
            '"Vehicle.tyre_deflection"]\n'
    result = run(write_case(tmp_path, ssd, stop=0.2, extra=extra), fmu_dir=fmu_dir)
    assert result.complete
    cols = result.runs[0].columns
    assert np.ptp(cols["Road.road_height"]) > 1e-3      # a road that moves
    np.testing.assert_array_equal(cols["Vehicle.road_height"], 2.0 * cols["Road.road_height"] + 0.001)
    # and the car rides on the scaled road: its tyre deflection is measured against it
    np.testing.assert_allclose(cols["Vehicle.tyre_deflection"],
                               cols["Vehicle.wheel_displacement"] - cols["Vehicle.road_height"], atol=1e-15)


def test_unconnected_input_gives_a_warning_naming_it(tmp_path, fmu_dir):
    result = run(write_case(tmp_path, replace_once(ssd_text(), ROAD_VELOCITY_CONNECTION, "")), fmu_dir=fmu_dir)
    assert result.complete
    assert len(result.warnings) == 1
    assert "Vehicle.road_velocity" in result.warnings[0] and "not connected" in result.warnings[0]


def test_fully_connected_quarter_car_gives_no_warning(tmp_path, fmu_dir):
    assert run(write_case(tmp_path, ssd_text()), fmu_dir=fmu_dir).warnings == []


def test_missing_fmu_file_names_the_file(tmp_path, fmu_dir):
    folder = tmp_path / "fmus"
    folder.mkdir()
    for name in ("Road", "Vehicle", "Controller"):          # no Damper.fmu
        (folder / f"{name}.fmu").symlink_to(Path(fmu_dir) / f"{name}.fmu")
    with pytest.raises(ConfigurationError) as info:
        run(SCENARIOS / "passive-linear.toml", fmu_dir=folder)
    assert str(folder / "Damper.fmu") in str(info.value) and "not found" in str(info.value)


def test_unreadable_fmu_file_names_the_file(tmp_path, fmu_dir):
    folder = tmp_path / "fmus"
    folder.mkdir()
    for name in ("Road", "Vehicle", "Controller"):
        (folder / f"{name}.fmu").symlink_to(Path(fmu_dir) / f"{name}.fmu")
    (folder / "Damper.fmu").write_bytes(b"this is not a zip archive")
    with pytest.raises(ConfigurationError) as info:
        run(SCENARIOS / "passive-linear.toml", fmu_dir=folder)
    assert str(folder / "Damper.fmu") in str(info.value) and "cannot read" in str(info.value)


@pytest.mark.parametrize("step", [0.0, -1e-3, math.nan, math.inf], ids=["zero", "negative", "nan", "inf"])
def test_communication_step_must_be_positive_and_finite(fmu_dir, step):
    with pytest.raises(ConfigurationError, match="communication step must be > 0"):
        CoSimulation(read_ssd(QUARTER_CAR), fmu_paths(fmu_dir), {}, step)


def test_unknown_coupling_is_refused(fmu_dir):
    with pytest.raises(ConfigurationError, match="coupling"):
        CoSimulation(read_ssd(QUARTER_CAR), fmu_paths(fmu_dir), {}, 1e-3, coupling="newton")


@pytest.mark.parametrize("multiples, fragment", [({"Controller": 0}, "Controller"), ({"Trailer": 2}, "Trailer"),
                                                  ({"Controller": 1.5}, "Controller")],
                         ids=["zero", "unknown-component", "not-integer"])
def test_bad_step_multiples_are_refused(fmu_dir, multiples, fragment):
    with pytest.raises(ConfigurationError, match=fragment):
        CoSimulation(read_ssd(QUARTER_CAR), fmu_paths(fmu_dir), {}, 1e-3, step_multiples=multiples)


def test_recording_an_unknown_variable_names_it(tmp_path, fmu_dir):
    path = write_case(tmp_path, ssd_text(), extra='record = ["Vehicle.body_acceleration", "Vehicle.body_jerk"]\n')
    with pytest.raises(ConfigurationError, match="'body_jerk'"):
        run(path, fmu_dir=fmu_dir)


# ----------------------------------------------------------------- order and loop breaking

@pytest.fixture(scope="module")
def quarter_car(fmu_dir) -> CoSimulation:
    return CoSimulation(read_ssd(QUARTER_CAR), fmu_paths(fmu_dir), {}, 1e-3)


def test_order_contains_every_fmu_once(quarter_car):
    assert sorted(quarter_car.order) == sorted(LOOP)


def test_every_undelayed_connection_goes_forward_in_the_order(quarter_car):
    position = {n: i for i, n in enumerate(quarter_car.order)}
    for dest in quarter_car.slaves.values():
        for link in dest.links:
            if not link.delayed:
                assert position[link.source.name] < position[dest.name], \
                    f"{link.source.name} -> {dest.name} goes backwards in {quarter_car.order}"


def test_loops_are_broken_before_the_controller_and_the_vehicle(quarter_car):
    assert len(quarter_car.loop_breaks) == 2
    assert "broken before Controller" in quarter_car.loop_breaks[0]
    assert "broken before Vehicle" in quarter_car.loop_breaks[1]
    delayed = [(link.source.name, dest.name) for dest in quarter_car.slaves.values()
               for link in dest.links if link.delayed]
    # The Controller's current does not feed through (one sample of delay): the loop through it is
    # broken on its inputs; what is left, Vehicle <-> Damper, on the Vehicle's damper-force inputs,
    # whose outputs into the loop are states.
    assert sorted(delayed) == [("Damper", "Vehicle"), ("Vehicle", "Controller")]


def test_road_comes_first(quarter_car):
    assert quarter_car.order[0] == "Road"


# ----------------------------------------------------------------- couplings and multi-rate

def short(name: str, *overrides: str, stop: float = 2.0, warmup: float = 0.5, fmu_dir=None) -> Result:
    result = run(SCENARIOS / name, overrides=[f"experiment.stop_time={stop}", f"experiment.warmup={warmup}",
                                              *overrides], fmu_dir=fmu_dir)
    assert result.complete, [r.error for r in result.runs]
    return result


@pytest.mark.parametrize("scenario, case", [("passive-linear.toml", "passive-linear"),
                                            ("paper-table4.toml", "passive")],
                         ids=["linear-1500", "mr-damper-0A"])
def test_gauss_seidel_and_jacobi_agree_on_the_kpis(fmu_dir, scenario, case):
    kpis = {}
    for coupling in ("gauss-seidel", "jacobi"):
        result = short(scenario, f"experiment.coupling={coupling}", "experiment.seeds=[1]", fmu_dir=fmu_dir)
        kpis[coupling] = result.runs_of(case)[0].kpis
    for key in KPI_KEYS:
        assert kpis["jacobi"][key] == pytest.approx(kpis["gauss-seidel"][key], rel=0.02), key


def test_couplings_really_differ(fmu_dir):
    # Guard for the test above: two couplings that give identical bytes would mean one is ignored.
    # With a stateless damper and controller they do agree exactly (the vehicle steps first in both,
    # the road last in Gauss-Seidel), so the guard uses the Bouc-Wen damper, whose internal state
    # integrates the newer vehicle outputs under Gauss-Seidel.
    bouc_wen = 'components.Damper.parameter_set="damper-bouc-wen-spencer-1997"'
    a = short("passive-linear.toml", "experiment.coupling=gauss-seidel", bouc_wen, stop=0.3, warmup=0.0,
              fmu_dir=fmu_dir)
    b = short("passive-linear.toml", "experiment.coupling=jacobi", bouc_wen, stop=0.3, warmup=0.0,
              fmu_dir=fmu_dir)
    assert not np.array_equal(a.runs[0].columns["Vehicle.body_acceleration"],
                              b.runs[0].columns["Vehicle.body_acceleration"])


COUPLINGS = ["gauss-seidel", "jacobi"]


@pytest.fixture(scope="module", params=COUPLINGS)
def fuzzy_rates(request, fmu_dir):
    """Fuzzy case's Controller current at the base rate and with Controller step multiple 2, per coupling."""
    def columns(*extra):
        # controllers.toml's fuzzy case: the printed Table 2 with default factors, whose current moves
        # every step (the tuned set of paper-table4 sits at 0 A much of the time).
        result = run(SCENARIOS / "controllers.toml",
                     overrides=["experiment.stop_time=0.3", "experiment.warmup=0.0",
                                f"experiment.coupling={request.param}",
                                'record=["Controller.current", "Damper.current", "Vehicle.body_acceleration"]',
                                *extra], fmu_dir=fmu_dir)
        r = result.runs_of("fuzzy")[0]
        assert r.complete, r.error
        return r.columns
    return columns(), columns("experiment.step_multiples.Controller=2")


def test_controller_at_base_rate_changes_every_step(fuzzy_rates):
    base, _ = fuzzy_rates
    c = base["Controller.current"]
    assert np.count_nonzero(np.diff(c)) > 0.9 * (c.size - 1)


def test_controller_with_step_multiple_2_holds_its_output_over_two_steps(fuzzy_rates):
    """A controller stepped every 2 macro steps communicates at t_0, t_2, ...: its output holds between.

    The recorder reads a slow FMU at its communication points only (master/cosim.py, "Multi-rate"): at
    t_0 and t_1 its output of t_0 (the law at rest), at t_2 and t_3 the current its doStep over [t_0, t_2]
    computed, ..., so the recorded current comes in equal pairs (t_0, t_1), (t_2, t_3), ..."""
    _, multi = fuzzy_rates
    c = multi["Controller.current"]
    pairs = c[: c.size - c.size % 2].reshape(-1, 2)
    np.testing.assert_array_equal(pairs[:, 0], pairs[:, 1])
    assert np.count_nonzero(np.diff(pairs[:, 0])) > 0.9 * (len(pairs) - 1)   # and it does update


def test_damper_input_is_the_controller_output_at_the_controllers_last_communication_point(fuzzy_rates):
    """Base rate: the Damper's current is the Controller's at every step. Step multiple 2: at t_k it is the
    Controller's output of t_(k - k mod 2), held (module docstring of master/cosim.py, "Multi-rate"), so the
    current computed over [t_0, t_2] reaches the Damper at t_2: one controller period of delay, as in
    ``mrcosim.reference``; and the recorded Controller.current, read at its communication points, is
    exactly what the Damper has at every sample."""
    base, multi = fuzzy_rates
    np.testing.assert_array_equal(base["Damper.current"], base["Controller.current"])
    k = np.arange(multi["Damper.current"].size)
    np.testing.assert_array_equal(multi["Damper.current"], multi["Controller.current"][k - k % 2])
    np.testing.assert_array_equal(multi["Damper.current"], multi["Controller.current"])
    even = k[2::2]
    assert np.count_nonzero(multi["Damper.current"][even] != multi["Damper.current"][even - 1]) > 0.9 * even.size


def test_multi_rate_run_differs_from_the_base_rate_run(fuzzy_rates):
    base, multi = fuzzy_rates
    assert not np.array_equal(base["Vehicle.body_acceleration"], multi["Vehicle.body_acceleration"])


# ----------------------------------------------------------------- an FMU failing mid-run

# A stiff linear damper with the Vehicle's RK4 forced to one sub-step per 1 ms
# step: h*c/mu = 1e-3*2e5/50.7 ~ 4 is outside RK4's stability region (2.8), so
# the car diverges and the Vehicle refuses the step once a state is infinite
# (about t = 0.33 s). The master's plausibility check would stop it first (at 4 ms, body acceleration
# beyond 10 g: tests/test_plausibility.py), so it is off here: these tests are about the FMU's refusal.
DIVERGE = ['components.Damper.parameters."linear.c"=2e5', "components.Vehicle.parameters.max_internal_step=1.0",
           "experiment.stop_time=1.0", "experiment.warmup=0.0", "experiment.check_plausibility=false"]


@pytest.fixture(scope="module")
def diverged(fmu_dir):
    result = run(SCENARIOS / "passive-linear.toml", overrides=DIVERGE, fmu_dir=fmu_dir)
    return result.runs[0]


def failure_time(error: str) -> float:
    match = re.search(r"t = ([-+0-9.eE]+) s", error)
    assert match, f"no time in {error!r}"
    return float(match.group(1))


def test_fmu_failure_stops_the_run_cleanly(diverged):
    assert not diverged.complete
    assert diverged.kpis == {}
    assert "Vehicle" in diverged.error
    assert 0.1 < failure_time(diverged.error) < 1.0


def test_fmu_failure_report_names_the_variable(diverged):
    # The issue: "reports FMU, variable and time". The Vehicle logs which output became infinite.
    outputs = [v.name for v in all_specs()["Vehicle"].by_causality("output")]
    assert any(f"'{name}'" in diverged.error for name in outputs), diverged.error


def test_fmu_failure_keeps_what_was_recorded(diverged):
    t = diverged.columns["time"]
    assert t.size > 100
    assert t[-1] <= failure_time(diverged.error) + 1e-12
    np.testing.assert_array_equal(t, np.arange(t.size) * 1e-3)
    assert all(col.size == t.size for col in diverged.columns.values())


def test_fmu_failure_in_the_cli_writes_the_rows_so_far_and_exits_nonzero(tmp_path, fmu_dir):
    out = tmp_path / "out"
    args = ["run", SCENARIOS / "passive-linear.toml", "--out", out, "--fmu-dir", fmu_dir]
    for item in DIVERGE:
        args += ["--set", item]
    proc = cli(*args, cwd=tmp_path)
    assert proc.returncode != 0
    assert "Vehicle" in proc.stderr and "stopped" in proc.stderr
    rows = read_csv(out / "passive-linear" / "results.csv")
    assert 100 < rows.size < 1001
    summary = json.loads((out / "summary.json").read_text())
    assert summary["cases"][0]["complete"] is False and "Vehicle" in summary["cases"][0]["error"]


# ----------------------------------------------------------------- recorder

@pytest.fixture(scope="module")
def every_step_and_every_5th(fmu_dir):
    one = short("passive-linear.toml", stop=0.1, warmup=0.0, fmu_dir=fmu_dir)
    five = short("passive-linear.toml", "experiment.output_interval=0.005", stop=0.1, warmup=0.0,
                 fmu_dir=fmu_dir)
    return one.runs[0].columns, five.runs[0].columns


def test_recorder_with_output_interval_5_steps_records_every_5th_step(every_step_and_every_5th):
    one, five = every_step_and_every_5th
    assert one["time"].size == 101 and five["time"].size == 21
    for name in one:
        # Recording less must not change the run: the same values, exactly.
        np.testing.assert_array_equal(five[name], one[name][::5], err_msg=name)


def test_recorder_time_column_is_exact(every_step_and_every_5th):
    one, five = every_step_and_every_5th
    np.testing.assert_array_equal(one["time"], np.arange(101) * 1e-3)
    np.testing.assert_array_equal(five["time"], np.arange(0, 101, 5) * 1e-3)


def test_recorder_columns_are_named_component_dot_variable(every_step_and_every_5th):
    one, _ = every_step_and_every_5th
    assert list(one)[0] == "time"
    assert set(one) - {"time"} == set(DEFAULT_RECORD)
    assert all(re.fullmatch(r"(Road|Vehicle|Damper|Controller)\.[a-z_]+", n) for n in one if n != "time")


# ----------------------------------------------------------------- results

@pytest.fixture(scope="module")
def written(fmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    result = run(SCENARIOS / "passive-linear.toml", overrides=["experiment.stop_time=1.5",
                                                                "experiment.warmup=0.5"],
                 fmu_dir=fmu_dir, out=out, plots=True)
    assert result.complete
    return result, out


def test_summary_json_has_the_issue_shape(written):
    result, out = written
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert [c["name"] for c in summary["cases"]] == ["passive-linear"]
    kpis = summary["cases"][0]["kpis"]
    assert set(KPI_KEYS) <= set(kpis)
    for key in KPI_KEYS:
        assert isinstance(kpis[key], float) and kpis[key] > 0
        assert kpis[key] == result.runs[0].kpis[key]


def test_results_csv_reads_with_fmpy_and_matches_the_result(written):
    result, out = written
    columns = result.runs[0].columns
    rows = read_csv(out / "passive-linear" / "results.csv")
    assert list(rows.dtype.names) == list(columns)
    for name, values in columns.items():
        np.testing.assert_array_equal(rows[name], values, err_msg=name)


def test_results_csv_reads_with_numpy_genfromtxt(written):
    result, out = written
    data = np.genfromtxt(out / "passive-linear" / "results.csv", delimiter=",", names=True, deletechars="")
    names = [n.strip('"') for n in data.dtype.names]
    assert names == list(result.runs[0].columns)
    np.testing.assert_array_equal(data[data.dtype.names[0]], result.runs[0].columns["time"])


def test_results_csv_header_follows_the_cross_check_convention(written):
    _, out = written
    header = (out / "passive-linear" / "results.csv").read_text(encoding="utf-8").splitlines()[0]
    assert header.startswith('"time",')
    assert all(re.fullmatch(r'"[^"]+"', cell) for cell in header.split(","))


def test_results_mat_loads_with_scipy(written):
    result, out = written
    mat = loadmat(out / "passive-linear" / "results.mat", squeeze_me=True, struct_as_record=False)
    np.testing.assert_array_equal(mat["time"], result.runs[0].columns["time"])
    np.testing.assert_array_equal(mat["Vehicle"].body_acceleration,
                                  result.runs[0].columns["Vehicle.body_acceleration"])


def test_results_mat_is_the_same_bytes_when_written_again_later(written, tmp_path):
    # scipy's header carries the creation time; ours is fixed, so a run gives the same bytes every time
    import time
    from mrcosim.master.results import write_mat
    result, _ = written
    meta = {"scenario": "s", "case": "c", "seed": 1, "complete": 1, "error": ""}
    write_mat(tmp_path / "first.mat", result.runs[0].columns, meta)
    time.sleep(1.1)   # past the one-second resolution of scipy's asctime()
    write_mat(tmp_path / "again.mat", result.runs[0].columns, meta)
    assert (tmp_path / "again.mat").read_bytes() == (tmp_path / "first.mat").read_bytes()


@pytest.mark.parametrize("name", ["time_histories.png", "kpis.png"])
def test_plots_are_png_files(written, name):
    _, out = written
    assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_seeded_run_summary_gives_the_mean_and_each_seed(fmu_dir, tmp_path):
    result = run(SCENARIOS / "passive-linear.toml",
                 overrides=["experiment.stop_time=1.0", "experiment.warmup=0.5", "experiment.seeds=[1, 2]"],
                 fmu_dir=fmu_dir, out=tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    case = summary["cases"][0]
    assert [s["seed"] for s in case["seeds"]] == [1, 2]
    for key in KPI_KEYS:
        values = [r.kpis[key] for r in result.runs]
        assert values[0] != values[1]                   # two different roads
        assert case["kpis"][key] == pytest.approx(np.mean(values), rel=1e-12)
    assert {p.name for p in tmp_path.iterdir() if p.is_dir()} == {"passive-linear-seed1", "passive-linear-seed2"}


# ----------------------------------------------------------------- determinism and API

def test_two_runs_write_identical_files(fmu_dir, tmp_path):
    for folder in ("a", "b"):
        run(SCENARIOS / "paper-table4.toml", overrides=["experiment.stop_time=0.3", "experiment.warmup=0.1",
                                                        "experiment.seeds=[2]"], fmu_dir=fmu_dir,
            out=tmp_path / folder)
    for case in ("passive-seed2", "fuzzy-seed2", "improved_fuzzy-seed2"):
        a = (tmp_path / "a" / case / "results.csv").read_bytes()
        assert a == (tmp_path / "b" / case / "results.csv").read_bytes(), case
    assert (tmp_path / "a" / "summary.json").read_bytes() == (tmp_path / "b" / "summary.json").read_bytes()


def test_run_from_a_path_returns_a_result(fmu_dir):
    result = run(SCENARIOS / "passive-linear.toml", overrides=["experiment.stop_time=0.05",
                                                                "experiment.warmup=0.0"], fmu_dir=fmu_dir)
    assert isinstance(result, Result) and result.complete
    assert result.case_names() == ["passive-linear"] and result.order and result.loop_breaks


def test_run_accepts_a_dict_scenario_and_gives_the_same_result(fmu_dir):
    data = {"scenario": {"name": "from-dict", "description": "d", "system": "quarter-car"},
            "experiment": {"stop_time": 0.05, "step": 0.001, "warmup": 0.0},
            "components": {"Road": {"parameter_set": "road-iso8608-class-c"},
                           "Damper": {"parameter_set": "damper-linear-1500"},
                           "Controller": {"parameters": {"variant": "passive"}},
                           "Vehicle": {"parameter_set": "vehicle-quarter-car-meng-zhou-2019"}},
            "cases": [{"name": "only"}]}
    from_dict = run(data, fmu_dir=fmu_dir)
    from_file = run(SCENARIOS / "passive-linear.toml", overrides=["experiment.stop_time=0.05",
                                                                   "experiment.warmup=0.0"], fmu_dir=fmu_dir)
    assert from_dict.complete and from_dict.case_names() == ["only"]
    for name, values in from_file.runs[0].columns.items():
        np.testing.assert_array_equal(from_dict.runs[0].columns[name], values, err_msg=name)


def test_package_level_run_is_the_master_run():
    # The issue names the API `mrcosim.run(path_or_scenario) -> Result`.
    assert mrcosim.run is run


# ----------------------------------------------------------------- the command line

def cli(*args, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "mrcosim.cli", *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_cli_run_prints_the_table_and_writes_every_file(tmp_path, fmu_dir):
    out = tmp_path / "out"
    proc = cli("run", SCENARIOS / "passive-linear.toml", "--out", out, "--fmu-dir", fmu_dir,
               "--stop-time", "0.6", "--step", "0.002", "--set", "experiment.warmup=0.2", "--plots", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "passive-linear" in proc.stdout and "rms_body_acceleration" in proc.stdout
    assert "wrote 5 files" in proc.stdout and "time_histories.png, kpis.png" in proc.stdout
    assert "Traceback" not in proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["experiment"]["stop_time"] == 0.6 and summary["experiment"]["step"] == 0.002
    rows = read_csv(out / "passive-linear" / "results.csv")
    np.testing.assert_allclose(rows["time"], np.arange(301) * 0.002, rtol=0, atol=1e-12)
    for name in ("results.mat",):
        assert (out / "passive-linear" / name).is_file()
    for name in ("time_histories.png", "kpis.png"):
        assert (out / name).is_file()
