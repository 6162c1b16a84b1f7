"""Multi-rate co-simulation: a slow FMU's outputs are its values at its communication points, held between.

The semantics (module docstring of master/cosim.py, "Multi-rate"): an FMU with step multiple m communicates
at t_0, t_m, ...; its outputs after its doStep to t_j+m are its values at t_j+m (FMI 2.0 section 4.1,
y_{i+1} of eq. 4.1), and until t_j+m every other FMU sees its outputs of t_j. So the Controller's current
computed over [t_j, t_j+m] reaches the Damper at t_j+m: one controller period of delay, as in
``mrcosim.reference``.

Oracles: the source's own outputs read at its communication points (the held value a destination must
have), the reference's controller law (``mrcosim.reference.build_loop``) evaluated on the inputs the
Controller FMU had at its previous sample, and ``simulate_reference`` with controller_period = m*h for
the KPIs (through ``converge``, the study's function).
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mrcosim.master.converge import TOLERANCE, converge, loop_config
from mrcosim.master.results import TABLE_KPIS
from mrcosim.master.run import prepare
from mrcosim.master.scenario import load_scenario
from mrcosim.physics.control import ControllerInputs
from mrcosim.reference import build_loop

from test_convergence import only

REPO = Path(__file__).resolve().parents[1]
CONTROLLERS = REPO / "scenarios" / "controllers.toml"
STEP = 2.5e-4
STEPS = 240    # 60 ms: 60 controller periods at 1 ms
MULTIPLES = [{"Controller": 2}, {"Controller": 4}, {"Controller": 4, "Damper": 2}, {"Controller": 3, "Damper": 2}]
CONTROLLER_INPUTS = ("body_acceleration", "body_velocity", "wheel_velocity", "suspension_deflection",
                     "suspension_velocity")


def _rate_id(multiples: dict) -> str:
    return "-".join(f"{c}x{m}" for c, m in sorted(multiples.items()))


def trace(fmu_dir, coupling: str, multiples: dict, case: str = "fuzzy"):
    """Every link's source outputs and destination inputs after each propagate (what the FMUs step with),
    plus each source's outputs right after its own doStep (its values at its next communication point)."""
    scenario = load_scenario(CONTROLLERS, [f"experiment.step={STEP}", f"experiment.output_interval={STEP}",
                                           f"experiment.stop_time={STEPS * STEP * 10}", "experiment.warmup=0.0",
                                           f'experiment.coupling="{coupling}"', *only(case),
                                           *(f"experiment.step_multiples.{c}={m}" for c, m in multiples.items())])
    _, plans = prepare(scenario, fmu_dir)
    _, _, cosim, _ = plans[0]
    links = [(dst, link) for dst in cosim.slaves.values() for link in dst.links]
    seen, sent, after = [], [], []
    cosim.initialize()
    try:
        for k in range(STEPS):
            cosim.propagate()
            sent.append([link.source.fmu.getReal(link.source_vrs) for _, link in links])
            seen.append([dst.fmu.getReal(link.dest_vrs) for dst, link in links])
            cosim.step()
            after.append([link.source.fmu.getReal(link.source_vrs) for _, link in links])
    finally:
        cosim.terminate()
    return cosim, links, seen, sent, after


@pytest.fixture(scope="module", params=[(c, m) for c in ("jacobi", "gauss-seidel") for m in MULTIPLES],
                ids=lambda p: f"{p[0]}-{_rate_id(p[1])}")
def traced(request, fmu_dir):
    coupling, multiples = request.param
    return trace(fmu_dir, coupling, multiples)


def test_every_input_holds_its_sources_output_of_the_sources_last_communication_point(traced):
    """At each macro step k a due FMU's input equals its source's output as it was at the source's last
    communication point j <= k (after that point's propagate), bit for bit; nothing of a later one."""
    cosim, links, seen, sent, _ = traced
    wrong = []
    for k in range(STEPS):
        for n, (dst, link) in enumerate(links):
            if k % dst.step_multiple:
                continue
            j = k - k % link.source.step_multiple
            want = [v * f + o for v, f, o in zip(sent[j][n], link.factors, link.offsets)]
            if seen[k][n] != want:
                wrong.append(f"k={k}: {dst.name}.{link.inputs} = {seen[k][n]}, {link.source.name} at j={j}: {want}")
    assert not wrong, f"{len(wrong)} wrong: " + "; ".join(wrong[:5])


def test_fast_fmus_never_see_a_slow_fmus_post_step_value_before_its_time(traced):
    """Between a slow source's communication points (j < k < j+m) no destination has the output the source
    gives after its doStep at j (its value at t_j+m), where that differs from its value at t_j."""
    cosim, links, seen, sent, after = traced
    early, differing, checked = [], 0, 0
    for n, (dst, link) in enumerate(links):
        m = link.source.step_multiple
        if m == 1:
            continue
        for k in range(STEPS):
            j = k - k % m
            if k == j or k % dst.step_multiple:
                continue
            for i, (future, now) in enumerate(zip(after[j][n], sent[j][n])):
                checked += 1
                if future == now:
                    continue
                differing += 1
                if seen[k][n][i] == future * link.factors[i] + link.offsets[i]:
                    early.append(f"k={k}: {dst.name}.{link.inputs[i]} has {link.source.name}'s value of t_{j + m}")
    # guard: the test can fail. The Controller's current changes at most of its samples (the tanh Damper
    # has no state: its outputs after its step are those before, so its links add checks, not changes)
    assert checked and differing >= STEPS // 10, (differing, checked)
    assert not early, f"{len(early)} early: " + "; ".join(early[:5])


@pytest.mark.parametrize("coupling", ["jacobi", "gauss-seidel"])
@pytest.mark.parametrize("m", [2, 4])
def test_damper_current_is_the_reference_law_of_the_previous_controller_sample(fmu_dir, coupling, m):
    """The sampled-data system of ``mrcosim.reference`` with period m*h, sample by sample: from t_s*m to
    t_(s+1)*m the Damper's current is the reference's controller law evaluated on the inputs the Controller
    had at t_(s-1)*m, and the law at rest before the first period ends (controllers.toml's fuzzy case:
    uses the body acceleration, its current moves at every sample)."""
    cosim, links, seen, _, _ = trace(fmu_dir, coupling, {"Controller": m})
    law = build_loop(loop_config({n: n for n in cosim.slaves}, cosim.parameters)).controller
    n_current = next(n for n, (dst, link) in enumerate(links)
                     if dst.name == "Damper" and link.source.name == "Controller")
    i_current = links[n_current][1].inputs.index("current")
    ctrl_links = [(n, link) for n, (dst, link) in enumerate(links) if dst.name == "Controller"]

    def inputs_at(k):
        values = {name: seen[k][n][i] for n, link in ctrl_links for i, name in enumerate(link.inputs)}
        return ControllerInputs(**{name: values[name] for name in CONTROLLER_INPUTS})
    rest = law.current(ControllerInputs(0.0, 0.0, 0.0, 0.0, 0.0))
    expected = [rest if k < m else law.current(inputs_at(m * (k // m - 1))) for k in range(STEPS)]
    got = [seen[k][n_current][i_current] for k in range(STEPS)]
    assert got == pytest.approx(expected, rel=0, abs=1e-15)
    assert len(set(got)) > 0.5 * STEPS / m   # guard: the current changes at most samples


@pytest.fixture(scope="module")
def multirate_study(fmu_dir):
    """0.25 ms macro step, the controller at 1 ms (step multiple 4), 1.5 s, against the reference at 1 ms."""
    return converge(CONTROLLERS, steps=[STEP], couplings=["jacobi", "gauss-seidel"], stop_time=1.5,
                    controller_period=1e-3, overrides=["experiment.warmup=0.5"] + only("fuzzy", "add"),
                    fmu_dir=fmu_dir)


@pytest.mark.parametrize("coupling", ["jacobi", "gauss-seidel"])
@pytest.mark.parametrize("case", ["fuzzy", "add"])
@pytest.mark.parametrize("kpi", TABLE_KPIS)
def test_multi_rate_kpis_are_within_1_percent_of_the_reference_at_the_controller_period(
        multirate_study, coupling, case, kpi):
    row = next(r for r in multirate_study.rows if r.case == case and r.coupling == coupling)
    assert row.complete, row.error
    assert row.controller_period == pytest.approx(4 * row.step)
    assert abs(row.relative_error[kpi]) <= TOLERANCE, (case, coupling, kpi, row.relative_error[kpi])


@pytest.mark.parametrize("engine", ["master", "compiled"])
@pytest.mark.parametrize("coupling", ["jacobi", "gauss-seidel"])
@pytest.mark.parametrize("multiples", [{"Controller": 4}, {"Controller": 3, "Damper": 2}], ids=_rate_id)
def test_recorded_slow_outputs_are_what_the_other_fmus_see_at_every_sample(fmu_dir, engine, coupling, multiples):
    """Every output sample, also between the Controller's communication points: the recorded
    Controller.current is its value at its last communication point (held), and wherever the Damper is due
    it is the current the Damper has as its input, in both engines. Before, the recorder read a slow FMU
    as it was, so between its communication points results.csv showed the current of the next one."""
    from mrcosim.master.run import run
    scenario = load_scenario(CONTROLLERS, [f"experiment.step={STEP}", f"experiment.output_interval={STEP}",
                                           "experiment.stop_time=0.06", "experiment.warmup=0.0",
                                           f'experiment.coupling="{coupling}"', f'experiment.engine="{engine}"',
                                           *only("fuzzy"),
                                           *(f"experiment.step_multiples.{c}={m}" for c, m in multiples.items())])
    scenario = replace(scenario, record=("Controller.current", "Damper.current"))
    columns = run(scenario, fmu_dir=fmu_dir).runs[0].columns
    recorded, seen = columns["Controller.current"], columns["Damper.current"]
    m, m_damper = multiples["Controller"], multiples.get("Damper", 1)
    k = np.arange(len(recorded))
    assert np.array_equal(recorded, recorded[m * (k // m)]), np.flatnonzero(recorded != recorded[m * (k // m)])[:8]
    due = k % m_damper == 0   # a Damper input is set when the Damper is due
    assert np.array_equal(recorded[due], seen[due]), k[due][recorded[due] != seen[due]][:8]
    assert len(set(recorded.tolist())) > 0.5 * len(recorded) / m   # guard: the current moves at most periods
