"""How the master counts time (master/clock.py, scenario key experiment.clock, ``mrcosim run --clock``).

Oracles: the hosts' own arithmetic, written out here from their sources (OMSimulator SystemWC::doStep and
ComponentFMUCS::stepUntil, ecos fixed_step_algorithm::step, libcosim's integer nanoseconds) and the time
representations tests/test_road_clock.py holds the Road to; the Python master for the compiled engine
(every clock x every coupling, single and multi-rate: the same bits); the recorder's time column and the
Model Exchange system's time against the clock. tests/test_hosts.py holds the real hosts to their clocks.
"""
from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from mrcosim.master import cengine
from mrcosim.master.clock import CLOCKS, Clock, default_clock
from mrcosim.master.cosim import COUPLINGS, ConfigurationError
from mrcosim.master.run import run
from mrcosim.master.scenario import ScenarioError, load_scenario

from test_road_clock import times_k_h, times_nanoseconds, times_running_sum

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
STOP, STEP = 0.5, 0.001     # 500 steps of 1 ms: the running sum ends past the stop time (0.5000000000000003)


# ------------------------------------------------------------------ the hosts' arithmetic

def omsimulator_times(t0: float, h: float, stop: float) -> tuple[list[float], list[float]]:
    """SystemWC::doStep: tNext = time + h, cut to stopTime; every FMU doStep(time, tNext - time)."""
    times, sizes, t = [t0], [], t0
    while t < stop:
        t_next = t + h
        if t_next > stop:
            t_next = stop
        sizes.append(t_next - t)
        t = t_next
        times.append(t)
    return times, sizes


def ecos_times(t0: float, h: float, n: int) -> tuple[list[float], list[float]]:
    """simulation::step: newT = currentTime + stepSize; every FMU doStep(currentTime, stepSize)."""
    times, t = [t0], t0
    for _ in range(n):
        t = t + h
        times.append(t)
    return times, [h] * n


@pytest.mark.parametrize("h,stop", [(0.001, 0.5), (0.001, 2.0), (0.00025, 2.0), (0.00025, 0.5), (0.01, 10.0)])
def test_sum_is_omsimulators_clock_point_for_point_and_step_for_step(h, stop):
    times, sizes = omsimulator_times(0.0, h, stop)
    clock = Clock("sum", 0.0, h, stop)
    n = round(stop / h)
    # where the sum ends short of the stop time OMSimulator takes one more sliver step (1e-13 s): the
    # master runs its n steps, and every one of them is OMSimulator's
    assert len(times) - 1 in (n, n + 1)
    assert [clock.at(k) for k in range(n + 1)] == times[:n + 1]
    assert [clock.step(k) for k in range(n)] == sizes[:n]


@pytest.mark.parametrize("h,n", [(0.001, 2000), (0.00025, 8000), (0.01, 1000)])
def test_sum_h_is_ecos_clock_point_for_point_and_step_for_step(h, n):
    times, sizes = ecos_times(0.0, h, n)
    clock = Clock("sum-h", 0.0, h, n * h)
    assert [clock.at(k) for k in range(n + 1)] == times
    assert [clock.step(k) for k in range(n)] == sizes


@pytest.mark.parametrize("kind,times", [("product", times_k_h), ("sum-h", times_running_sum),
                                        ("nanoseconds", times_nanoseconds)])
def test_the_clocks_are_the_time_representations_the_road_is_held_to(kind, times):
    """tests/test_road_clock.py proves the Road indifferent to these time points at node-landing speeds:
    the master's clocks are exactly them ("sum" is the running sum but for its last point, the stop time)."""
    t0, h, n = 0.25, 0.00025, 4000
    clock = Clock(kind, t0, h)
    assert [clock.at(k) for k in range(n + 1)] == times(t0, h, n)


def test_the_sums_last_point_is_the_stop_time_when_the_sum_passes_it():
    running = times_running_sum(0.0, STEP, round(STOP / STEP))
    assert running[-1] > STOP                                        # else this test proves nothing
    clock = Clock("sum", 0.0, STEP, STOP)
    assert clock.at(500) == STOP and clock.at(499) == running[-2]
    assert clock.step(499) == STOP - running[-2] != STEP


@pytest.mark.parametrize("kind", CLOCKS)
@pytest.mark.parametrize("m", [1, 2, 4])
def test_a_step_multiple_steps_from_t_k_as_the_clock_says(kind, m):
    clock = Clock(kind, 0.0, 0.00025, 2.0)
    for k in range(0, 8000, m):
        expected = m * 0.00025 if kind in ("product", "sum-h") else clock.at(k + m) - clock.at(k)
        assert clock.step(k, m) == expected


@pytest.mark.parametrize("coupling", COUPLINGS)
def test_without_a_clock_each_coupling_keeps_the_one_it_had(coupling):
    assert default_clock(coupling) == ("nanoseconds" if coupling == "jacobi-transfer" else "product")
    scenario = load_scenario(SCENARIOS / "paper-table4.toml", [f'experiment.coupling="{coupling}"'])
    assert scenario.experiment.clock == default_clock(coupling)


# ------------------------------------------------------------------ the scenario key and the CLI

def test_an_unknown_clock_is_one_line_naming_the_key():
    with pytest.raises(ScenarioError) as info:
        load_scenario(SCENARIOS / "paper-table4.toml", ['experiment.clock="k*h"'])
    message = str(info.value)
    assert "experiment.clock" in message and "paper-table4.toml" in message and "'k*h'" in message
    assert all(c in message for c in CLOCKS) and "\n" not in message


def test_an_unknown_clock_on_the_command_line_is_refused_with_the_choices(capsys):
    from mrcosim.cli import main
    with pytest.raises(SystemExit) as info:
        main(["run", str(SCENARIOS / "paper-table4.toml"), "--clock", "k*h", "--print-plan"])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "--clock" in err and "'k*h'" in err and all(c in err for c in CLOCKS)
    assert "Traceback" not in err


@pytest.mark.parametrize("clock,step", [("sum", "t_k+1 - t_k, clock sum"), ("sum-h", "1*h"), ("product", "1*h"),
                                        ("nanoseconds", "t_k+1 - t_k, clock nanoseconds")])
def test_the_plan_says_how_the_clock_sizes_the_steps(clock, step, native_fmu_dir, capsys):
    from mrcosim.cli import main
    assert main(["run", str(SCENARIOS / "paper-table4.toml"), "--clock", clock, "--print-plan",
                 "--fmu-dir", str(native_fmu_dir)]) == 0
    assert f"doStep Vehicle (step {step})" in capsys.readouterr().out


# ------------------------------------------------------------------ both engines, every clock

def _scenario(clock: str, coupling: str, multiples: dict | None = None, case: str = "fuzzy") -> dict:
    data = tomllib.loads((SCENARIOS / "paper-table4.toml").read_text(encoding="utf-8"))
    data = copy.deepcopy(data)
    data["cases"] = [c for c in data["cases"] if c["name"] == case]
    data.pop("comparison", None)   # its baseline case is not among them
    exp = data["experiment"]
    exp.update(stop_time=STOP, step=STEP, output_interval=STEP, warmup=0.0, coupling=coupling, clock=clock)
    exp.pop("seeds", None)
    if multiples:
        exp["step_multiples"] = multiples
    return data


def _columns(data: dict, engine: str, fmu_dir) -> dict:
    data = copy.deepcopy(data)
    data["experiment"]["engine"] = engine
    result = run(data, fmu_dir=fmu_dir)
    (one,) = result.runs
    assert one.complete, one.error
    return {k: np.asarray(v) for k, v in one.columns.items()}


ENGINE_CASES = [(clock, coupling, {}) for clock in CLOCKS for coupling in COUPLINGS] + \
               [(clock, coupling, {"Controller": 4, "Damper": 2}) for clock in CLOCKS
                for coupling in ("jacobi", "gauss-seidel", "jacobi-transfer")]


@pytest.mark.parametrize("clock,coupling,multiples", ENGINE_CASES,
                         ids=[f"{c}-{p}{'-multirate' if m else ''}" for c, p, m in ENGINE_CASES])
def test_the_compiled_engine_gives_the_python_masters_bits_on_every_clock(clock, coupling, multiples,
                                                                         native_fmu_dir):
    assert cengine.available() is None, cengine.available()   # no silent fallback to the master
    data = _scenario(clock, coupling, multiples)
    compiled, master = _columns(data, "compiled", native_fmu_dir), _columns(data, "master", native_fmu_dir)
    assert sorted(compiled) == sorted(master)
    differ = [k for k in compiled if not np.array_equal(compiled[k], master[k])]
    assert not differ, differ
    # the recorder's time is the clock's, bit for bit
    expected = Clock(clock, 0.0, STEP, STOP)
    assert compiled["time"].tolist() == [expected.at(k) for k in range(round(STOP / STEP) + 1)]
    assert np.ptp(compiled["Controller.current"]) > 0.01   # an active law: not a trivial match


@pytest.mark.parametrize("coupling", ["jacobi", "jacobi-transfer"])
def test_the_clock_changes_the_numbers_where_the_doStep_size_changes(coupling, native_fmu_dir):
    """Not a no-op: a clock whose doStep size differs from the default's moves the states in the last
    bits (the Vehicle integrates over the step it is given)."""
    other = "sum" if coupling == "jacobi" else "sum-h"
    default = _columns(_scenario(default_clock(coupling), coupling), "compiled", native_fmu_dir)
    changed = _columns(_scenario(other, coupling), "compiled", native_fmu_dir)
    assert not np.array_equal(default["Vehicle.body_velocity"], changed["Vehicle.body_velocity"])
    scale = np.ptp(default["Vehicle.body_velocity"])
    assert np.max(np.abs(default["Vehicle.body_velocity"] - changed["Vehicle.body_velocity"])) < 1e-6 * scale


# ------------------------------------------------------------------ the container and Model Exchange

@pytest.mark.parametrize("clock", [c for c in CLOCKS if c != "product"])
def test_the_container_engine_refuses_a_clock_it_cannot_honour_by_name(clock, native_fmu_dir):
    data = _scenario(clock, "jacobi")
    data["experiment"]["engine"] = "container"
    with pytest.raises(ConfigurationError) as info:
        run(data, fmu_dir=native_fmu_dir)
    message = str(info.value)
    assert f"clock '{clock}'" in message and "experiment.clock" in message and "\n" not in message


@pytest.mark.parametrize("clock", CLOCKS)
def test_model_exchange_integrates_over_the_clocks_steps(clock, native_fmu_dir):
    """The ME system integrates every member from the doStep's t over its step size: the recorder's time
    is the clock's, bit for bit, and the ME members end at the clock's last point (exactly where t_k plus
    the step is t_k+1, as on the running sums; within the ME system's 1e-12 s tolerance where it is not)."""
    from mrcosim.master.cosim import CoSimulation, Recorder, run_loop
    from mrcosim.master.run import fmu_paths
    from mrcosim.master.ssp import read_ssd
    system = read_ssd(ROOT / "models" / "quarter-car.ssd")
    cosim = CoSimulation(system, fmu_paths(system, native_fmu_dir), {}, STEP, coupling="jacobi",
                         stop_time=STOP, interfaces={"Vehicle": "me", "Damper": "me"}, clock=clock)
    ends = []
    terminate = cosim.terminate

    def keep_the_end():
        ends.append(cosim.me_system.time if cosim.me_system is not None else math.nan)
        terminate()
    cosim.terminate = keep_the_end
    recorder = Recorder([("Vehicle", "body_velocity")], 1)
    n = round(STOP / STEP)
    run_loop(cosim, recorder, n)
    expected = Clock(clock, 0.0, STEP, STOP)
    assert recorder.time.tolist() == [expected.at(k) for k in range(n + 1)]
    if clock in ("sum", "sum-h"):
        assert ends == [expected.at(n)]
    else:
        assert abs(ends[0] - expected.at(n)) <= 1e-12
    assert np.ptp(recorder.rows) > 0


# ------------------------------------------------------------------ sweeps take it by the normal path

def _sweep(tmp_path, clock: str) -> Path:
    path = tmp_path / "clock.toml"
    path.write_text(f'[sweep]\nscenario = "{SCENARIOS / "paper-table4.toml"}"\ncases = ["fuzzy"]\n\n'
                    f'[sweep.set]\n"experiment.clock" = "{clock}"\n\n'
                    f'[sweep.grid]\n"components.Vehicle.parameters.ms" = [350.0, 391.0]\n', encoding="utf-8")
    return path


def test_a_sweep_sets_the_clock_in_sweep_set(tmp_path):
    from mrcosim.sweep.definition import load_sweep
    sweep = load_sweep(_sweep(tmp_path, "sum"))
    assert sweep.scenario.experiment.clock == "sum"


def test_a_sweep_with_an_unknown_clock_is_one_line_naming_the_key(tmp_path):
    from mrcosim.sweep.definition import SweepError, load_sweep
    with pytest.raises(SweepError) as info:
        load_sweep(_sweep(tmp_path, "running"))
    assert "experiment.clock" in str(info.value) and "'running'" in str(info.value) and "\n" not in str(info.value)
