"""The master's plan: the FMI calls of each coupling, counted at the FMUs' function pointers.

The module docstring of mrcosim.master.cosim gives the calls per macro step
of each coupling for the quarter car; ``CoSimulation.plan()`` prints them;
here every call that reaches fmpy's ctypes function pointers is counted and
compared with both (tests/test_golden.py proves the values did not change).
"""
from __future__ import annotations

import re
from collections import Counter

import numpy as np
import pytest

from mrcosim.master import cosim as cosim_module
from mrcosim.master.cosim import COUPLINGS, CoSimulation, CoSimulationError, Recorder
from mrcosim.master.run import fmu_paths
from mrcosim.master.scenario import DEFAULT_RECORD
from mrcosim.master.ssp import read_ssd
from mrcosim.physics.params import models_dir

QUARTER_CAR = models_dir() / "quarter-car.ssd"
KINDS = ("getReal", "setReal", "doStep")
FUNCTIONS = {"fmi2GetReal": "getReal", "fmi2SetReal": "setReal", "fmi2DoStep": "doStep"}
STEPS = 12


def docstring_counts() -> dict[str, dict[str, int]]:
    """The per-coupling table of the module docstring."""
    out = {}
    for line in cosim_module.__doc__.splitlines():
        m = re.match(r"\|\s*([a-z-]+)\s*\|\s*(\d+)\s*\|\s*(\d+)\s*\|\s*(\d+)\s*\|\s*(\d+)\s*\|", line)
        if m and m.group(1) in COUPLINGS:
            get, put, step, total = map(int, m.groups()[1:])
            assert get + put + step == total, line
            out[m.group(1)] = {"getReal": get, "setReal": put, "doStep": step}
    return out


class CallCounter:
    """Counts, by kind, the calls the master makes through the function pointers it binds."""

    def __init__(self, monkeypatch):
        self.calls: list[tuple[str, str]] = []
        self.counting = False
        original = cosim_module._untyped
        counter = self

        def untyped(fmu, name):
            fn = original(fmu, name)

            def counted(*args, kind=FUNCTIONS[name], who=fmu.instanceName):
                if counter.counting:
                    counter.calls.append((kind, who))
                return fn(*args)
            return counted
        monkeypatch.setattr(cosim_module, "_untyped", untyped)

    def take(self) -> Counter:
        out = Counter(kind for kind, _ in self.calls)
        self.calls.clear()
        return out


def make(fmu_dir, coupling, multiples=None):
    system = read_ssd(QUARTER_CAR)
    return CoSimulation(system, fmu_paths(system, fmu_dir), {"Controller": {"variant": "fuzzy"}}, 1e-3,
                        coupling=coupling, step_multiples=multiples, stop_time=1.0)


def test_docstring_table_names_every_coupling():
    assert sorted(docstring_counts()) == sorted(COUPLINGS)


@pytest.mark.parametrize("coupling", COUPLINGS)
def test_calls_per_step_are_the_documented_ones(coupling, fmu_dir, monkeypatch):
    counter = CallCounter(monkeypatch)
    cosim = make(fmu_dir, coupling)
    recorder = Recorder([tuple(r.split(".", 1)) for r in DEFAULT_RECORD], 1)
    recorder.bind(cosim)
    want = docstring_counts()[coupling]
    assert cosim.schedule().counts() == [want]
    cosim.initialize()
    try:
        recorder.start(cosim, STEPS)
        counter.counting = True
        for _ in range(STEPS):
            cosim.propagate()
            planned = counter.take()
            recorder.observe(cosim)
            assert counter.take() == Counter({"getReal": len({c for c, _ in recorder.variables})})
            cosim.step()
            planned += counter.take()
            assert {kind: planned[kind] for kind in KINDS} == want
    finally:
        cosim.terminate()


@pytest.mark.parametrize("coupling", [c for c in COUPLINGS if c != "sequential-transfer"])
@pytest.mark.parametrize("multiples", [{"Controller": 2}, {"Controller": 4, "Damper": 2}],
                         ids=["Controller-x2", "Controller-x4-Damper-x2"])
def test_multi_rate_calls_follow_the_planned_phases(coupling, multiples, fmu_dir, monkeypatch):
    counter = CallCounter(monkeypatch)
    cosim = make(fmu_dir, coupling, multiples)
    phases = cosim.schedule().counts()
    assert len(phases) == max(multiples.values())
    cosim.initialize()
    try:
        counter.counting = True
        for k in range(STEPS):
            cosim.step()   # propagates first
            got = counter.take()
            assert {kind: got[kind] for kind in KINDS} == phases[k % len(phases)], f"macro step {k}"
            due = sum(1 for s in cosim.slaves.values() if k % s.step_multiple == 0)
            assert got["doStep"] == due
    finally:
        cosim.terminate()


@pytest.mark.parametrize("coupling", COUPLINGS)
def test_plan_text_lists_every_call_with_its_value_references(coupling, fmu_dir):
    cosim = make(fmu_dir, coupling)
    text = cosim.plan()
    want = docstring_counts()[coupling]
    for kind in KINDS:
        listed = re.findall(rf"^\s+\d+\. {kind} ", text, flags=re.M)
        assert len(listed) == want[kind], text
    vehicle = cosim.slaves["Vehicle"]
    # every value reference printed is the FMU's, beside its name
    for vr, name in re.findall(r"(\d+) (\w+) <- ", text):
        assert any(s.vr.get(name) == int(vr) for s in cosim.slaves.values()), (vr, name)
    assert f"{vehicle.vr['damper_force']} damper_force <- Damper.damper_force" in text


def test_a_failing_call_stops_the_run_with_fmu_call_and_time(fmu_dir, monkeypatch):
    """A non-OK status from a planned call: CoSimulationError naming FMU, call and time; samples kept."""
    cosim = make(fmu_dir, "jacobi")
    recorder = Recorder([("Vehicle", "body_acceleration")], 1)
    fail_at = 5
    original = cosim_module._untyped
    seen = [0]

    def untyped(fmu, name):
        fn = original(fmu, name)
        if fmu.instanceName != "Damper" or name != "fmi2DoStep":
            return fn

        def do_step(*args):
            seen[0] += 1
            return 3 if seen[0] > fail_at else fn(*args)   # fmi2Error
        return do_step
    monkeypatch.setattr(cosim_module, "_untyped", untyped)
    with pytest.raises(CoSimulationError, match=r"FMU 'Damper' doStep at t = 0\.005 s returned error") as exc:
        cosim_module.run_loop(cosim, recorder, 20)
    assert exc.value.component == "Damper" and exc.value.time == pytest.approx(0.005)
    np.testing.assert_array_equal(recorder.time, np.arange(fail_at + 1) * 1e-3)
    assert recorder.rows.shape == (fail_at + 1, 1)


def test_recorder_holds_8_bytes_per_value_and_sample(fmu_dir):
    cosim = make(fmu_dir, "jacobi")
    recorder = Recorder([tuple(r.split(".", 1)) for r in DEFAULT_RECORD], 1)
    cosim_module.run_loop(cosim, recorder, 50)
    assert recorder.rows.dtype == np.float64 and recorder.rows.shape == (51, len(DEFAULT_RECORD))
    assert recorder.bytes_per_sample == 8 * (len(DEFAULT_RECORD) + 1)
    columns = recorder.columns()
    assert all(isinstance(v, np.ndarray) and v.size == 51 for v in columns.values())


def test_recorder_observing_without_start_records_the_same_samples(fmu_dir):
    """A hand-written loop that never calls Recorder.start gets the same samples (room grows as needed)."""
    variables = [tuple(r.split(".", 1)) for r in DEFAULT_RECORD]
    planned = Recorder(variables, 2)
    cosim_module.run_loop(make(fmu_dir, "jacobi"), planned, 30)
    cosim = make(fmu_dir, "jacobi")
    growing = Recorder(variables, 2)
    growing.bind(cosim)
    cosim.initialize()
    try:
        for _ in range(30):
            cosim.propagate()
            growing.observe(cosim)
            cosim.step()
        cosim.propagate()
        growing.observe(cosim)
    finally:
        cosim.terminate()
    assert growing.rows.shape == planned.rows.shape == (16, len(variables))
    np.testing.assert_array_equal(growing.rows, planned.rows)
    np.testing.assert_array_equal(growing.time, planned.time)


def test_cli_print_plan_prints_the_documented_calls_and_runs_nothing(fmu_dir, tmp_path):
    import subprocess
    import sys
    scenario = models_dir().parent / "scenarios" / "paper-table4.toml"
    proc = subprocess.run([sys.executable, "-m", "mrcosim.cli", "run", str(scenario), "--print-plan",
                           "--fmu-dir", str(fmu_dir)], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    want = docstring_counts()["jacobi"]
    assert f"every macro step: {want['getReal']} getReal, {want['setReal']} setReal, {want['doStep']} doStep" \
        in proc.stdout
    assert "observers: recorder" in proc.stdout
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("coupling", ["jacobi", "gauss-seidel"])
def test_plan_text_marks_the_inputs_set_from_a_hold_buffer(coupling, fmu_dir):
    """Controller x3, Damper x2: the Damper is due at t_4 but not at the Controller's communication point
    t_3, so at t_4 its current comes from the read at t_3 (master/cosim.py, "Multi-rate"), and says so."""
    held = "current <- Controller.current*1+0 (held from its last communication point)"
    assert make(fmu_dir, coupling, {"Controller": 3, "Damper": 2}).plan().count(held) == 1
    assert "held from" not in make(fmu_dir, coupling).plan()
