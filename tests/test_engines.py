"""The container engine (master/engines.py): the master's numbers, bit for bit, from one fmi2DoStep a step.

Every case of the shipped quarter-car scenarios runs on both engines, each compared signal by signal
and KPI by KPI; then the couplings the container can and cannot carry, a failing FMU inside it, the
files of ``mrcosim run --engine container`` and the scratch folder it leaves (none).
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from mrcosim.build import REPO
from mrcosim.master.cosim import ConfigurationError, CoSimulationError, run_loop
from mrcosim.master.engines import ContainerRun
from mrcosim.master.run import prepare, run
from mrcosim.master.scenario import ScenarioError, load_scenario

SCENARIOS = REPO / "scenarios"
SHORT = {   # scenario -> overrides: a short run of every case on one road
    "paper-table4": ["experiment.seeds=[2]", "experiment.stop_time=1.5", "experiment.warmup=0.5"],
    "controllers": ["experiment.stop_time=0.4", "experiment.warmup=0.1"],
    "bump": ["experiment.stop_time=1.2", "experiment.warmup=0.2"],   # the bump is at 0.72 s
    "passive-linear": ["experiment.stop_time=1.5", "experiment.warmup=0.5"],
}
CONTAINER = 'experiment.engine="container"'


def _cases(name: str) -> list[str]:
    return [c.name for c in load_scenario(SCENARIOS / f"{name}.toml", SHORT[name]).cases]


CASES = [(name, case) for name in SHORT for case in _cases(name)]


@pytest.fixture(scope="module")
def both_engines(native_fmu_dir):
    """scenario -> (master Result, container Result), the native FMUs."""
    out = {}
    for name, overrides in SHORT.items():
        path = SCENARIOS / f"{name}.toml"
        out[name] = (run(path, overrides=overrides, fmu_dir=native_fmu_dir),
                     run(path, overrides=overrides + [CONTAINER], fmu_dir=native_fmu_dir))
    return out


@pytest.mark.parametrize("scenario,case", CASES, ids=[f"{s}-{c}" for s, c in CASES])
def test_the_container_engine_gives_the_masters_numbers_bit_for_bit(both_engines, scenario, case):
    master, container = both_engines[scenario]
    mine, theirs = master.runs_of(case)[0], container.runs_of(case)[0]
    assert mine.complete and theirs.complete, theirs.error
    assert list(theirs.columns) == list(mine.columns)
    for name, values in mine.columns.items():
        assert np.array_equal(theirs.columns[name], values), name
    assert theirs.kpis == mine.kpis and mine.kpis
    assert np.ptp(mine.columns["Vehicle.body_acceleration"]) > 0.1   # the road moved the car


def test_the_container_engine_carries_the_python_flavour_too(fmu_dir):
    path, overrides = SCENARIOS / "paper-table4.toml", SHORT["paper-table4"][:1] + ["experiment.stop_time=0.3",
                                                                                    "experiment.warmup=0.1"]
    master = run(path, overrides=overrides, fmu_dir=fmu_dir)
    container = run(path, overrides=overrides + [CONTAINER], fmu_dir=fmu_dir)
    for mine, theirs in zip(master.runs, container.runs):
        assert theirs.complete, theirs.error
        for name, values in mine.columns.items():
            assert np.array_equal(theirs.columns[name], values), (mine.label, name)


def test_the_container_engine_carries_the_damper_rig_too(native_fmu_dir):
    # Actuator -> Damper: no quarter car, no KPIs; the engine's container needs no particular component
    path, overrides = SCENARIOS / "damper-rig.toml", ["experiment.stop_time=1.0"]
    master = run(path, overrides=overrides, fmu_dir=native_fmu_dir)
    container = run(path, overrides=overrides + [CONTAINER], fmu_dir=native_fmu_dir)
    (mine,), (theirs,) = master.runs, container.runs
    assert theirs.complete, theirs.error
    for name, values in mine.columns.items():
        assert np.array_equal(theirs.columns[name], values), name
    assert np.ptp(mine.columns["Damper.damper_force"]) > 100.0


def test_sequential_transfer_in_the_container_engine_is_the_masters(native_fmu_dir):
    path = SCENARIOS / "paper-table4.toml"
    overrides = SHORT["paper-table4"] + ['experiment.coupling="sequential-transfer"']
    master = run(path, overrides=overrides, fmu_dir=native_fmu_dir)
    container = run(path, overrides=overrides + [CONTAINER], fmu_dir=native_fmu_dir)
    jacobi = run(path, overrides=SHORT["paper-table4"], fmu_dir=native_fmu_dir)
    for mine, theirs, other in zip(master.runs, container.runs, jacobi.runs):
        a = mine.columns["Vehicle.body_acceleration"]
        assert np.array_equal(theirs.columns["Vehicle.body_acceleration"], a), mine.label
        assert not np.array_equal(other.columns["Vehicle.body_acceleration"], a)   # a different coupling


@pytest.mark.parametrize("override,message", [
    ('experiment.coupling="gauss-seidel"', r"experiment\.engine: engine 'container': coupling 'gauss-seidel' "
                                           r"cannot be written into the container"),
    ('experiment.coupling="jacobi-transfer"', r"coupling 'jacobi-transfer' cannot be written"),
    ("experiment.step_multiples.Controller=2", r"single-rate: step multiple of Controller is not 1"),
], ids=["gauss-seidel", "jacobi-transfer", "multi-rate"])
def test_what_the_container_cannot_carry_is_refused_before_anything_runs(native_fmu_dir, tmp_path, override,
                                                                         message):
    with pytest.raises(ConfigurationError, match=message):
        run(SCENARIOS / "paper-table4.toml", overrides=SHORT["paper-table4"] + [CONTAINER, override],
            fmu_dir=native_fmu_dir, out=tmp_path / "out")
    assert not (tmp_path / "out" / "summary.json").exists()


def test_the_container_engine_records_inputs_and_outputs_only(native_fmu_dir):
    with pytest.raises(ConfigurationError, match=r"records Real inputs and outputs only; Vehicle\.ms is a parameter"):
        run(SCENARIOS / "paper-table4.toml", fmu_dir=native_fmu_dir,
            overrides=SHORT["paper-table4"] + [CONTAINER, 'record=["Vehicle.body_acceleration", "Vehicle.ms"]'])


def test_an_unknown_engine_is_one_error_naming_the_key():
    with pytest.raises(ScenarioError, match=r"experiment\.engine': expected one of compiled, master, container, got 'rust'"):
        load_scenario(SCENARIOS / "paper-table4.toml", ['experiment.engine="rust"'])


def test_a_failing_fmu_inside_the_container_stops_the_run_with_its_message(native_fmu_dir):
    scenario = load_scenario(SCENARIOS / "paper-table4.toml", SHORT["paper-table4"] + [CONTAINER])
    _, plans = prepare(scenario, native_fmu_dir)
    _, _, container, recorder = plans[1]
    assert isinstance(container, ContainerRun)
    container.initialize()
    try:
        recorder.start(container, 10)
        for _ in range(5):
            container.step()
        box = container.container
        box.fmu.setReal([box.vr["Vehicle.damper_force"]], [math.nan])   # what no FMU here would send
        with pytest.raises(CoSimulationError, match=r"FMU 'container_fmu' doStep at t = 0\.005 s returned error: "
                                                    r"Vehicle 'Vehicle': fmi2DoStep: input 'damper_force' is nan"):
            container.step()
    finally:
        container.terminate()
    assert container.container is None


def test_the_container_engine_leaves_no_scratch_folder(native_fmu_dir):
    before = set(Path(tempfile.gettempdir()).glob("mrcosim-container-*"))
    scenario = load_scenario(SCENARIOS / "paper-table4.toml", SHORT["paper-table4"] + [CONTAINER])
    _, plans = prepare(scenario, native_fmu_dir)
    _, _, container, recorder = plans[0]
    run_loop(container, recorder, 20)
    assert set(Path(tempfile.gettempdir()).glob("mrcosim-container-*")) == before


def _cli(*args, cwd=REPO):
    return subprocess.run([sys.executable, "-m", "mrcosim.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=600)


def test_run_engine_container_writes_the_same_results_file(native_fmu_dir, tmp_path):
    common = ["run", str(SCENARIOS / "paper-table4.toml"), "--fmu-dir", str(native_fmu_dir), "--jobs", "1",
              *sum((["--set", o] for o in SHORT["paper-table4"]), [])]
    master = _cli(*common, "--out", str(tmp_path / "master"))
    container = _cli(*common, "--engine", "container", "--out", str(tmp_path / "container"))
    assert master.returncode == 0 and container.returncode == 0, container.stderr
    for run_dir in sorted(p.name for p in (tmp_path / "master").iterdir() if p.is_dir()):
        assert (tmp_path / "container" / run_dir / "results.csv").read_bytes() == \
            (tmp_path / "master" / run_dir / "results.csv").read_bytes(), run_dir
    summary = json.loads((tmp_path / "container" / "summary.json").read_text())
    assert summary["experiment"]["engine"] == "container"


def test_print_plan_of_the_container_engine_lists_its_transfers(native_fmu_dir):
    out = _cli("run", str(SCENARIOS / "paper-table4.toml"), "--fmu-dir", str(native_fmu_dir), "--engine",
               "container", "--print-plan")
    assert out.returncode == 0, out.stderr
    assert "engine container (fmpy container FMU), coupling jacobi" in out.stdout
    # the last of its 24 transfers: the loop break's second pass (tests/test_exchange.py)
    assert "24. Damper.damper_force_velocity_gradient -> Vehicle.damper_force_velocity_gradient" in out.stdout


def test_a_sweep_set_to_the_container_engine_gives_the_masters_kpis(native_fmu_dir, tmp_path):
    from mrcosim.sweep.definition import load_sweep
    from mrcosim.sweep.study import run_sweep

    def sweep(engine: str) -> list[dict]:
        path = tmp_path / f"{engine}.toml"
        path.write_text("\n".join([
            "[sweep]", f'scenario = "{SCENARIOS / "paper-table4.toml"}"', 'cases = ["passive", "fuzzy"]',
            "seeds = [2]", "[sweep.set]", '"experiment.stop_time" = 0.6', '"experiment.warmup" = 0.2',
            f'"experiment.engine" = "{engine}"', "[sweep.grid]", '"components.Vehicle.parameters.ms" = [350.0, 450.0]',
        ]) + "\n", encoding="utf-8")
        outcome = run_sweep(load_sweep(path), tmp_path / engine, workers=1, progress=False, fmu_dir=native_fmu_dir,
                            plots=False)
        assert outcome.count("ok") == 4
        return [{k: v for k, v in r.items() if k.startswith("rms_") or k in ("case", "seed")} for r in outcome.rows]
    master, container = sweep("master"), sweep("container")
    assert container == master and len(master) == 4


def test_the_engines_container_holds_this_platforms_binaries_only(native_fmu_dir):
    from fmpy import platform
    scenario = load_scenario(SCENARIOS / "paper-table4.toml", SHORT["paper-table4"] + [CONTAINER])
    _, plans = prepare(scenario, native_fmu_dir)
    container = plans[0][2]
    container.initialize()
    try:
        folder = Path(container.container.path)
        binaries = [p.relative_to(folder).as_posix() for p in folder.rglob("*")
                    if p.is_file() and "binaries" in p.parts]
        assert binaries and all(f"binaries/{platform}/" in b for b in binaries)
        # the container's binary and each of the four FMUs'
        assert len({b.split("/binaries/")[0] if "/binaries/" in b else "" for b in binaries}) == 5
    finally:
        container.terminate()
