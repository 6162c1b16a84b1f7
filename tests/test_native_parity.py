"""Closed-loop parity: every case of scenarios/paper-table4.toml and scenarios/controllers.toml gives
the same KPIs with the native FMUs as with the Python flavour, within 1e-9 relative.

The default run is short (0.6 s, road seed 2, KPIs over the 0.3 s after a 0.3 s warm-up); the
full scenarios (10 s, every seed) are slow-marked. The master, couplings and step sizes are the
scenarios' own; only the FMU folder differs.
"""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

import mrcosim.master as master

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = ("paper-table4", "controllers")
SHORT = ["experiment.stop_time=0.6", "experiment.warmup=0.3", "experiment.seeds=[2]"]
KPI_RTOL = 1e-9


def _cases(scenario: str) -> list[str]:
    data = tomllib.loads((REPO / "scenarios" / f"{scenario}.toml").read_text(encoding="utf-8"))
    return [c["name"] for c in data["cases"]]


def _kpis(result) -> dict:
    return {(r.name, r.seed): r.kpis for r in result.runs}


@pytest.fixture(scope="module")
def short_runs(fmu_dirs):
    """(scenario, kind) -> {(case, seed): kpis} of the short runs."""
    out = {}
    for scenario in SCENARIOS:
        for kind, folder in fmu_dirs.items():
            result = master.run(REPO / "scenarios" / f"{scenario}.toml", overrides=SHORT, fmu_dir=folder)
            assert all(r.complete for r in result.runs), [r.error for r in result.runs if not r.complete]
            out[scenario, kind] = _kpis(result)
    return out


def _compare(native: dict, python: dict) -> float:
    assert native.keys() == python.keys() and native
    worst = 0.0
    for key, value in python.items():
        scale = abs(value) if value != 0 else 1.0
        worst = max(worst, abs(native[key] - value) / scale)
        assert math.isfinite(native[key])
    return worst


CASES = [(s, c) for s in SCENARIOS for c in _cases(s)]


@pytest.mark.parametrize("scenario,case", CASES, ids=[f"{s}-{c}" for s, c in CASES])
def test_closed_loop_kpis_native_equal_python(short_runs, scenario, case):
    native, python = short_runs[scenario, "native"], short_runs[scenario, "python"]
    keys = [k for k in python if k[0] == case]
    assert keys, f"no run of case {case}"
    for key in keys:
        worst = _compare(native[key], python[key])
        print(f"PARITY closed-loop {scenario} {case} seed {key[1]}: {worst:.3g}")
        assert worst <= KPI_RTOL, (native[key], python[key])


@pytest.mark.slow
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_closed_loop_kpis_full_scenarios(fmu_dirs, scenario):
    results = {kind: _kpis(master.run(REPO / "scenarios" / f"{scenario}.toml", fmu_dir=folder))
               for kind, folder in fmu_dirs.items()}
    for key in results["python"]:
        worst = _compare(results["native"][key], results["python"][key])
        print(f"PARITY closed-loop full {scenario} {key}: {worst:.3g}")
        assert worst <= KPI_RTOL, key
