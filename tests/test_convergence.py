"""Co-simulation accuracy: the FMU master against the monolithic reference.

Oracles: ``mrcosim.reference.simulate_reference`` (the same physics as one
stiff ODE, Radau at rtol 1e-8, its own accuracy verified in
tests/test_reference.py), and, for the sampling convention, the damper force
recomputed in the test from the physics core at the states the master
reports. The short tests run 1.5 s (1 s of KPIs after a 0.5 s warm-up); the whole
study over every controller for 10 s is marked slow. The numbers behind the
chosen default are in docs/convergence.md.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mrcosim.cli import main
from mrcosim.master.converge import TOLERANCE, converge, loop_config
from mrcosim.master.cosim import ConfigurationError
from mrcosim.master.results import TABLE_KPIS
from mrcosim.master.run import prepare
from mrcosim.master.scenario import ScenarioError, load_scenario
from mrcosim.physics import control as control_physics
from mrcosim.physics import damper as damper_physics
from mrcosim.physics import vehicle as vehicle_physics

REPO = Path(__file__).resolve().parents[1]
CONTROLLERS = REPO / "scenarios" / "controllers.toml"
SHORT = ["experiment.warmup=0.5"]
SHORT_STOP = 1.5   # s: 1 s of KPIs after the 0.5 s warm-up


def default_experiment():
    return load_scenario(CONTROLLERS).experiment


def only(*cases: str) -> list[str]:
    """--set override keeping the named cases of controllers.toml (by rewriting the case list)."""
    scenario = load_scenario(CONTROLLERS)
    raw = [c for c in scenario.raw["cases"] if c["name"] in cases]
    assert len(raw) == len(cases), cases
    return ["cases=[" + ", ".join(_toml_case(c) for c in raw) + "]"]


def _toml_case(case: dict) -> str:
    params = case["components"]["Controller"]["parameters"]
    body = ", ".join(f'"{k}" = {json.dumps(v)}' for k, v in params.items())
    return f'{{ name = "{case["name"]}", components = {{ Controller = {{ parameters = {{ {body} }} }} }} }}'


# ----------------------------------------------------------------- default step and coupling: within 1 %

@pytest.fixture(scope="module")
def short_study(fmu_dir):
    """The default step and coupling, 1.5 s, on the stiff passive case, a smooth and a switching law.

    The switching law is the hybrid on-off blend. Skyhook on-off and SH-ADD are left to the slow
    10 s test: over 1.5 s their RMS body acceleration moves by up to ~1 % with single one-sample
    switching differences (measured 0.56 % and 0.95 % at 0.5 ms; docs/convergence.md section 5),
    so a 1.5 s window cannot tell coupling error from that.
    """
    exp = default_experiment()
    return converge(CONTROLLERS, steps=[exp.step], couplings=[exp.coupling], stop_time=SHORT_STOP,
                    overrides=SHORT + only("passive-0.3A", "fuzzy", "hybrid"), fmu_dir=fmu_dir)


@pytest.mark.parametrize("case", ["passive-0.3A", "fuzzy", "hybrid"])
@pytest.mark.parametrize("kpi", TABLE_KPIS)
def test_default_step_and_coupling_are_within_1_percent_of_the_reference(short_study, case, kpi):
    row = next(r for r in short_study.rows if r.case == case)
    assert row.complete, row.error
    assert abs(row.relative_error[kpi]) <= TOLERANCE, (case, kpi, row.relative_error[kpi])


def test_short_study_compares_on_one_grid_with_the_controller_period_of_the_master(short_study):
    exp = default_experiment()
    for row in short_study.rows:
        assert row.controller_period == pytest.approx(exp.step * exp.step_multiples.get("Controller", 1))
        assert row.output_interval == pytest.approx(row.controller_period)


# ----------------------------------------------------------------- order of convergence (passive 0 A)

@pytest.fixture(scope="module")
def refinement(fmu_dir):
    """Passive 0 A at 2, 1 and 0.5 ms (Jacobi, 1.5 s), one reference (constant current: sampling is immaterial)."""
    return converge(CONTROLLERS, steps=[2e-3, 1e-3, 5e-4], couplings=["jacobi"], stop_time=SHORT_STOP,
                    controller_period=2e-3, overrides=SHORT + only("passive-0A"), fmu_dir=fmu_dir)


def test_refinement_uses_one_reference(refinement):
    assert sum(r.reference_wall_time > 0.0 for r in refinement.rows) == 1


@pytest.mark.parametrize("signal", ["body_acceleration", "suspension_deflection", "tyre_deflection"])
def test_time_history_error_falls_at_least_threefold_per_halving_of_the_step(refinement, signal):
    # Second order expected (fourfold): inputs are exchanged consistently at t_k, the damper force is
    # linearised in the vehicle, the road extrapolated with its rate. Three leaves room for the road kinks.
    errors = [r.signal_errors[signal] for r in sorted(refinement.rows, key=lambda r: -r.step)]
    assert errors[0] / errors[1] >= 3.0 and errors[1] / errors[2] >= 3.0, errors


def test_largest_kpi_error_falls_when_the_step_is_refined(refinement):
    errors = [r.max_error() for r in sorted(refinement.rows, key=lambda r: -r.step)]
    assert errors[0] > errors[1] > errors[2], errors


# ----------------------------------------------------------------- the sampled-controller convention

@pytest.fixture(scope="module")
def add_trace(fmu_dir):
    """ADD (uses body acceleration, switches) for 0.2 s: what the Controller saw at every t_k."""
    scenario = load_scenario(CONTROLLERS, ["experiment.stop_time=0.2", "experiment.warmup=0.0",
                                           'experiment.coupling="jacobi"', *only("add")])
    _, plans = prepare(scenario, fmu_dir)
    _, _, cosim, _ = plans[0]
    vehicle, ctrl, damper = (cosim.slaves[n] for n in ("Vehicle", "Controller", "Damper"))
    vr = lambda slave, name: slave.variable(name, "test").valueReference
    states = ["body_displacement", "body_velocity", "wheel_displacement", "wheel_velocity"]
    rows = []
    cosim.initialize()
    try:
        for _ in range(200):
            cosim.propagate()
            x = vehicle.fmu.getReal([vr(vehicle, n) for n in states])
            seen = ctrl.fmu.getReal([vr(ctrl, "body_acceleration")])[0]
            current = ctrl.fmu.getReal([vr(ctrl, "current")])[0]
            force_in = vehicle.fmu.getReal([vr(vehicle, "damper_force")])[0]
            rows.append((x, seen, current, force_in))
            cosim.step()
    finally:
        cosim.terminate()
    cfg = loop_config({n: n for n in ("Road", "Vehicle", "Damper", "Controller")}, cosim.parameters)
    model = damper_physics.make_damper(cfg.damper["variant"], cfg.damper)
    car = vehicle_physics.QuarterCarParameters.from_dict(cfg.vehicle)
    return rows, model, car


def test_controller_sees_the_acceleration_with_the_current_applied_at_the_sample(add_trace):
    rows, model, car = add_trace
    for k, (x, seen, current, _) in enumerate(rows):
        force = model.force([], x[0] - x[2], x[1] - x[3], current)
        assert seen == pytest.approx(vehicle_physics.body_acceleration(x, car, force), rel=1e-12, abs=1e-12), k


def test_controller_output_is_the_law_of_the_previous_sample(add_trace):
    """One sample of computation delay (mrcosim.reference): current at t_k+1 = law(inputs at t_k), and at
    t_0 the law at rest."""
    rows, _, _ = add_trace
    law = control_physics.make_controller("add", {})
    rest = control_physics.ControllerInputs(0.0, 0.0, 0.0, 0.0, 0.0)
    expected = [law.current(rest)] + [
        law.current(control_physics.ControllerInputs(seen, x[1], x[3], x[0] - x[2], x[1] - x[3]))
        for x, seen, _, _ in rows[:-1]]
    assert [current for _, _, current, _ in rows] == pytest.approx(expected, rel=0, abs=1e-15)


def test_vehicle_steps_with_the_force_at_the_new_current(add_trace):
    rows, model, _ = add_trace
    for k, (x, _, current, force_in) in enumerate(rows):
        assert force_in == pytest.approx(model.force([], x[0] - x[2], x[1] - x[3], current), rel=1e-12, abs=1e-9), k


def test_add_trace_switches(add_trace):
    # Guard: the two tests above only say something if the current changes during the trace.
    currents = [c for _, _, c, _ in add_trace[0]]
    assert len(set(currents)) > 1


# ----------------------------------------------------------------- bad input

@pytest.mark.parametrize("kwargs, fragment", [
    ({"steps": [-1e-3]}, "must be > 0"),
    ({"steps": []}, "at least one"),
    ({"steps": [3e-3]}, "not a whole multiple of the step"),
    ({"couplings": ["newton"]}, "coupling"),
    ({"steps": [1e-3], "controller_period": 1.5e-3}, "controller_period"),
], ids=["negative-step", "no-step", "step-not-dividing", "unknown-coupling", "period-not-multiple"])
def test_bad_study_input_is_refused_before_anything_runs(kwargs, fragment):
    with pytest.raises((ConfigurationError, ScenarioError), match=fragment):
        converge(CONTROLLERS, **{"couplings": ["jacobi"], **kwargs})


def test_a_system_that_is_not_the_quarter_car_loop_is_refused():
    with pytest.raises(ConfigurationError, match="Actuator"):
        loop_config({"Actuator": "Actuator", "Damper": "Damper"}, {})


def test_cli_bad_input_gives_one_line_and_exit_code_2(capsys):
    assert main(["converge", str(CONTROLLERS), "--steps", "0.003"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a whole multiple" in err[0], err


def test_cli_writes_converge_json(tmp_path, fmu_dir, capsys):
    code = main(["converge", str(CONTROLLERS), "--steps", "0.001", "--couplings", "jacobi", "--stop-time", "0.6",
                 "--set", "experiment.warmup=0.1", "--set", only("passive-0A")[0], "--out", str(tmp_path),
                 "--fmu-dir", str(fmu_dir)])
    assert code == 0
    data = json.loads((tmp_path / "converge.json").read_text())
    (row,) = data["rows"]
    assert row["case"] == "passive-0A" and set(TABLE_KPIS) <= set(row["relative_error"])
    assert "passive-0A" in capsys.readouterr().out


# ----------------------------------------------------------------- the full study (slow)

@pytest.mark.slow
def test_every_controller_is_within_1_percent_at_the_default_step_for_10_s(fmu_dir):
    exp = default_experiment()
    table = converge(CONTROLLERS, steps=[exp.step], couplings=[exp.coupling], fmu_dir=fmu_dir)
    worst = {r.case: r.max_error() for r in table.rows}
    assert max(worst.values()) <= TOLERANCE, worst
