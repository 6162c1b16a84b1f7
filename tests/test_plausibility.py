"""Divergence detection (issue 11): the plausibility bounds declared with the ports stop a diverged run.

The reproducer: the bump road with the passive 0.3 A damper, jacobi-transfer at 10 ms, settles in an
oscillation of tens of g (the issue measured RMS 132 m/s2, peak 411, against 3.14) and exited 0.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from mrcosim.cli import main
from mrcosim.master.converge import converge
from mrcosim.master.plausibility import bounds
from mrcosim.master.run import prepare, run
from mrcosim.master.scenario import load_scenario
import mrcosim.spec as spec_module
from mrcosim.spec import COMPONENTS, G0, VEHICLE

ROOT = Path(__file__).resolve().parents[1]
BUMP = ROOT / "scenarios" / "bump.toml"
UNSTABLE = ['experiment.coupling="jacobi-transfer"', "experiment.step=0.01", "experiment.output_interval=0.01"]
MESSAGE = re.compile(r"^diverged at t = [0-9.]+ s: Vehicle\.body_acceleration = -?[0-9.e+]+ m/s2 beyond 98\.07 m/s2 "
                     r"\(10 g0\); try a smaller step$")


def _bump_case(tmp_path: Path, case: str = "passive-0.3A", extra: str = "") -> Path:
    """bump.toml with one of its cases only (and ``extra`` lines in [experiment])."""
    text = BUMP.read_text()
    head, _, cases = text.partition("[[cases]]")
    (body,) = [c for c in ("[[cases]]" + cases).split("[[cases]]") if f'name = "{case}"' in c]
    path = tmp_path / f"bump-{case}.toml"
    path.write_text(head.replace("[experiment]", "[experiment]\n" + extra) + "[[cases]]" + body)
    return path


def _passive_03(tmp_path: Path, extra: str = "") -> Path:
    return _bump_case(tmp_path, "passive-0.3A", extra)


def test_the_unstable_bump_run_stops_as_diverged(fmu_dir, tmp_path):
    result = run(_passive_03(tmp_path), overrides=UNSTABLE, fmu_dir=fmu_dir)
    (r,) = result.runs
    assert not r.complete
    assert MESSAGE.match(r.error), r.error
    t_stop = float(r.error.split("t = ")[1].split(" s")[0])
    assert r.columns["time"][-1] == pytest.approx(t_stop)       # what was recorded up to there is kept
    assert 0.5 < t_stop < 3.0


def test_the_command_line_run_fails_with_the_divergence_message(fmu_dir, tmp_path, capsys):
    code = main(["run", str(_passive_03(tmp_path)), *sum((["--set", o] for o in UNSTABLE), []),
                 "--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "out")])
    assert code == 1
    err = capsys.readouterr().err
    assert "error: run 'passive-0.3A' stopped: diverged at t = " in err and "try a smaller step" in err


def test_converge_reports_the_setting_as_diverged(fmu_dir, tmp_path):
    table = converge(_passive_03(tmp_path), steps=[0.01], couplings=["jacobi-transfer"], fmu_dir=fmu_dir)
    (row,) = table.rows
    assert row.diverged and not row.complete and row.max_error() == float("inf")
    text = table.format()
    assert "diverged" in text and "jacobi-transfer: inf % (diverged)" in text
    assert table.to_dict()["rows"][0]["diverged"] is True


def test_the_checks_can_be_turned_off_for_a_scenario_that_means_it(fmu_dir, tmp_path):
    result = run(_passive_03(tmp_path, "check_plausibility = false"), overrides=UNSTABLE, fmu_dir=fmu_dir)
    (r,) = result.runs
    assert r.complete
    assert np.max(np.abs(r.columns["Vehicle.body_acceleration"])) > 10 * G0   # what the check would have caught


def test_the_bump_scenario_at_its_own_settings_stays_inside_every_bound(fmu_dir, tmp_path):
    """The on-off skyhook over bump.toml's bump has the largest peak of the shipped scenarios (6.8 g0;
    measured over every case of bump, controllers, paper-table4 at their own settings: the others stay
    below 3 g0); the bump is crossed at 0.72-0.79 s, so 1.5 s hold the peak."""
    result = run(_bump_case(tmp_path, "skyhook_onoff"), overrides=["experiment.stop_time=1.5"], fmu_dir=fmu_dir)
    assert result.complete, [r.error for r in result.runs]
    _, plans = prepare(load_scenario(BUMP), fmu_dir)
    limits = {f"{b.component}.{b.variable}": b.limit for b in bounds(plans[0][2])}
    for r in result.runs:
        for signal, limit in limits.items():
            assert np.max(np.abs(r.columns[signal])) < 0.75 * limit, (r.name, signal)


def test_bounds_scale_with_the_vehicle_parameters(fmu_dir):
    scenario = load_scenario(BUMP, ["components.Vehicle.parameters.kt=362000.0", "components.Vehicle.parameters.ks=30000.0"])
    _, plans = prepare(scenario, fmu_dir)
    got = {b.variable: b.limit for b in bounds(plans[0][2])}
    ms, mu = VEHICLE.defaults()["ms"], VEHICLE.defaults()["mu"]
    assert got["tyre_deflection"] == pytest.approx(4 * (ms + mu) * G0 / 362000.0, rel=1e-12)
    assert got["suspension_deflection"] == pytest.approx(3 * ms * G0 / 30000.0, rel=1e-12)
    assert got["body_acceleration"] == pytest.approx(10 * G0)


@pytest.mark.parametrize("spec", COMPONENTS, ids=[c.name for c in COMPONENTS])
def test_every_declared_bound_is_positive_at_the_defaults_and_documented(spec):
    params = spec.defaults()
    for port in spec.ports:
        if port.plausible is None:
            continue
        assert port.causality == "output"
        assert port.plausible.bound(params) > 0.0
        assert port.plausible.reason
        assert f"{spec.name} {port.name}:" in spec_module.__doc__   # the bound and its reasoning
