"""Model Exchange in third-party hosts (issue 15, item 2; mrcosim.exchange.me_hosts, tools/me_loop.py).

OMSimulator runs an exported SSP with every FMU as ME (one sc solver unit), fmusim one ME FMU at a
time: first on the Reference-FMUs corpus (VanDerPol into two Feedthroughs, FMI 2.0: OMSimulator's sc
system refuses FMI 3.0), against our master's ME result; then our own FMUs (native, FMI 2.0, with
Model Exchange): paper-table4's KPIs in OMSimulator within 0.5 % of our ME loop and of the CS loop, and
each FMU alone in fmusim on the inputs the CS loop recorded. fmusim cannot run a loop: it has no
connections. Each test skips with its reason where the host or the corpus is absent.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mrcosim.exchange.hosts import FMUSIM, available
from mrcosim.exchange.me_hosts import fmusim_me, omsimulator_me, on_grid, replay_inputs
from mrcosim.master.run import prepare, run
from mrcosim.master.scenario import load_scenario

from corpus import CORPUS, copy_mixed_fmus, needs_corpus
from test_me_loop import _scenario

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "scenarios" / "paper-table4.toml"
needs_oms = pytest.mark.skipif(available("omsimulator") is not None, reason=str(available("omsimulator")))
needs_fmusim = pytest.mark.skipif(not FMUSIM.is_file(), reason=f"fmusim not found at {FMUSIM}")


@pytest.fixture(scope="module")
def fmi2_mixed(tmp_path_factory) -> Path:
    """VanDerPol -> Feedthrough -> Feedthrough, all FMI 2.0, with the scenario and its exported SSP."""
    from mrcosim.exchange.ssp_export import export_ssp
    folder = tmp_path_factory.mktemp("fmi2-mixed")
    copy_mixed_fmus(folder, ("2.0", "2.0", "2.0"))
    export_ssp(_scenario(folder, {}), "only", out=folder / "mixed.ssp", fmu_dir=folder)
    return folder


def _our_me(folder: Path) -> dict:
    scenario = load_scenario(folder / "mixed.toml", ['experiment.interface="me"', "experiment.me_substeps=4"])
    return run(scenario, fmu_dir=folder).runs[0].columns


@needs_corpus
@needs_oms
@pytest.mark.parametrize("method,value,tolerance", [("cvode", 1e-8, 1e-6), ("euler", 1e-4, 2e-5), ("euler", 1e-5, 2e-6)])
def test_omsimulator_runs_the_ssp_as_model_exchange_and_agrees_with_our_me_loop(fmi2_mixed, method, value, tolerance):
    """Measured: cvode 1e-8 within 4.9e-8, euler 1e-4 / 1e-5 s within 4.6e-6 / 4.6e-7 (first order)."""
    host = omsimulator_me(fmi2_mixed / "mixed.ssp", 1.0, method, value, 0.01)
    ours = _our_me(fmi2_mixed)
    np.testing.assert_allclose(host.columns["time"], ours["time"], rtol=0, atol=1e-12)
    assert np.max(np.abs(host.columns["Oscillator.x0"] - ours["Oscillator.x0"])) < tolerance
    # the feedthroughs inside OMSimulator's sc system carry the oscillator's value unchanged
    np.testing.assert_array_equal(host.columns["Through3.Float64_continuous_output"], host.columns["Oscillator.x0"])
    assert not host.messages, host.messages


@needs_corpus
@needs_fmusim
def test_fmusim_runs_vanderpol_as_model_exchange_like_our_master(fmi2_mixed):
    ours = _our_me(fmi2_mixed)
    host = fmusim_me(CORPUS / "2.0" / "VanDerPol.fmu", 1.0, 0.01, {"mu": 2.0}, {}, np.array([0.0]), ["x0"],
                     tolerance=1e-8, name="Oscillator")
    assert np.max(np.abs(host.columns["Oscillator.x0"] - ours["Oscillator.x0"])) < 1e-6   # measured 2.2e-8


@needs_corpus
@needs_fmusim
def test_fmusim_holds_replayed_inputs_over_each_step_and_ramps_the_named_ones(tmp_path):
    t = np.array([0.0, 0.5, 1.0])
    held = np.array([1.0, 3.0, -2.0])
    for ramped, expected in (((), [1.0, 1.0, 3.0, 3.0, -2.0]), (("Float64_continuous_input",), [1.0, 2.0, 3.0, 0.5, -2.0])):
        host = fmusim_me(CORPUS / "2.0" / "Feedthrough.fmu", 1.0, 0.5, {}, {"Float64_continuous_input": held}, t,
                         ["Float64_continuous_output"], ramped=ramped, substeps=2, name="F")
        fine = host.columns   # on the 0.5 s grid: the points themselves
        np.testing.assert_array_equal(fine["F.Float64_continuous_output"], held)
        replay_inputs(tmp_path / "in.csv", t, {"u": held}, ("u",) if ramped else (), 2)
        rows = np.genfromtxt(tmp_path / "in.csv", delimiter=",", names=True)
        # the last row at each time is what holds after it (two rows at a communication point: before, after)
        last = {float(r["time"]): float(r["u"]) for r in rows}
        assert [last[x] for x in (0.0, 0.25, 0.5, 0.75, 1.0)] == expected


def test_a_hosts_rows_off_the_output_grid_are_interpolated_onto_it():
    columns = {"time": np.array([0.0, 0.0101, 0.0202, 0.02]), "x": np.array([0.0, 1.01, 2.02, 2.0])}
    order = np.argsort(columns["time"], kind="stable")
    grid = on_grid({k: v[order] for k, v in columns.items()}, 0.01)
    np.testing.assert_allclose(grid["time"], [0.0, 0.01, 0.02])
    np.testing.assert_allclose(grid["x"], [0.0, 1.0, 2.0])


# ---------------------------------------------------------------- our FMUs
@pytest.fixture(scope="module")
def our_me_fmus(native_fmu_dir) -> Path:
    from fmpy import read_model_description
    lacking = [n for n in ("Road", "Vehicle", "Damper", "Controller")
               if read_model_description(str(native_fmu_dir / f"{n}.fmu")).modelExchange is None]
    assert not lacking, f"the native {', '.join(lacking)} FMUs have no Model Exchange interface"
    return native_fmu_dir


TABLE = ("rms_body_acceleration", "rms_body_acceleration_wk", "rms_suspension_deflection", "rms_tyre_deflection")


def _kpis(fmus, stop, case, extra=()):
    scenario = load_scenario(PAPER, [f"experiment.stop_time={stop}", "experiment.seeds=[2]",
                                     'experiment.engine="master"', *extra])
    return run(scenario, fmu_dir=fmus).runs_of(case)[0]


@pytest.mark.parametrize("case", ["passive", "fuzzy", "improved_fuzzy"])
def test_paper_table4_with_every_component_me_is_within_half_a_percent_of_the_cs_loop(our_me_fmus, case):
    cs = _kpis(our_me_fmus, 2.0, case)
    me = _kpis(our_me_fmus, 2.0, case, ['experiment.interface="me"'])
    assert me.complete, me.error
    for kpi in TABLE:
        assert abs(me.kpis[kpi] / cs.kpis[kpi] - 1) < 0.005, (kpi, me.kpis[kpi], cs.kpis[kpi])


@pytest.mark.slow
def test_paper_table4_me_over_10_s_and_five_seeds_is_within_half_a_percent_of_the_cs_loop(our_me_fmus):
    """tools/me_loop.py measured every run within 0.14 % (improved_fuzzy-seed4, rms body acceleration)."""
    base = ['experiment.engine="master"']
    cs = run(load_scenario(PAPER, base), fmu_dir=our_me_fmus)
    me = run(load_scenario(PAPER, base + ['experiment.interface="me"']), fmu_dir=our_me_fmus)
    for a, b in zip(cs.runs, me.runs):
        assert b.complete, b.error
        for kpi in TABLE:
            assert abs(b.kpis[kpi] / a.kpis[kpi] - 1) < 0.005, (a.label, kpi, b.kpis[kpi], a.kpis[kpi])


def test_the_me_loops_kpis_settle_as_the_solver_step_shrinks(our_me_fmus):
    """Euler at 1, 2, 4 sub-steps against rk4 at 4: the difference shrinks with the step (tools/me_loop.py
    measures euler 1/4/16 and rk4 1/2/4 over 4 s: 1.97/0.52/0.13 % and 1.4e-3/8.5e-5/5.3e-6 %)."""
    exact = _kpis(our_me_fmus, 2.0, "fuzzy", ['experiment.interface="me"', "experiment.me_substeps=4"]).kpis
    errors = []
    for n in (1, 2, 4):
        k = _kpis(our_me_fmus, 2.0, "fuzzy", ['experiment.interface="me"', 'experiment.me_solver="euler"',
                                               f"experiment.me_substeps={n}"]).kpis
        errors.append(max(abs(k[x] / exact[x] - 1) for x in TABLE))
    assert errors[0] > errors[1] > errors[2], errors


OMS_EVENTS = ("OMSimulator 3.0.0-114 iterates each FMU's newDiscreteStates alone, setting no input between two "
              "calls (ComponentFMUME::doEventIteration), so the Controller's second call samples the body "
              "acceleration at the force of the previous current; measured over 2 s, seed 2, euler 2.5e-5 s: "
              "rms body acceleration -0.54 % from the CS loop, -0.34 % from our ME loop, as our loop gave before "
              "the Controller's two-step event (-0.53 %)")


@needs_oms
@pytest.mark.parametrize("case", ["passive", pytest.param("fuzzy", marks=pytest.mark.xfail(strict=True,
                                                                                            reason=OMS_EVENTS))])
def test_omsimulator_runs_paper_table4_with_every_fmu_me_within_half_a_percent(our_me_fmus, tmp_path, case):
    from mrcosim.exchange.libcosim import _kpis as host_kpis
    from mrcosim.exchange.ssp_export import export_ssp, read_ssp, remove
    ssp = export_ssp(PAPER, case, out=tmp_path / f"{case}.ssp", fmu_dir=our_me_fmus, seed=2, stop_time=2.0)
    host = omsimulator_me(ssp, 2.0, "euler", 2.5e-5, 1e-3)
    content = read_ssp(ssp)
    try:
        kpis = host_kpis(host.columns, content)
    finally:
        remove(content)
    cs = _kpis(our_me_fmus, 2.0, case)
    for kpi in TABLE:
        assert abs(kpis[kpi] / cs.kpis[kpi] - 1) < 0.005, (kpi, kpis[kpi], cs.kpis[kpi])


@needs_fmusim
@pytest.mark.parametrize("component", ["Road", "Damper", "Controller"])
def test_fmusim_reproduces_each_fmus_cs_outputs_from_the_recorded_inputs(our_me_fmus, component):
    """fmusim runs one FMU, so each FMU gets the inputs the CS loop recorded (held over each step)."""
    import sys
    sys.path.insert(0, str(REPO / "tools"))
    from me_loop import INPUTS, _every_output
    from mrcosim.spec import selector_code
    overrides = ["experiment.stop_time=2.0", "experiment.seeds=[2]", 'experiment.engine="master"',
                 f"record={json.dumps(_every_output())}"]
    scenario = load_scenario(PAPER, overrides)
    result = run(scenario, fmu_dir=our_me_fmus).runs_of("fuzzy")[0]
    _, plans = prepare(scenario, our_me_fmus)
    cosim = next(p[2] for p in plans if p[0].name == "fuzzy")
    slave = cosim.slaves[component]
    starts = {n: selector_code(n, slave.choices[n], v) if n in slave.choices and isinstance(v, str) else v
              for n, v in cosim.parameters.get(component, {}).items()}
    cols = result.columns
    outputs = [c.split(".", 1)[1] for c in cols if c.startswith(component + ".")]
    host = fmusim_me(slave.path, 2.0, 1e-3, starts, {i: np.asarray(cols[s]) for i, s in INPUTS[component].items()},
                     np.asarray(cols["time"]), outputs, tolerance=1e-6, name=component)
    for out in outputs:
        ref = np.asarray(cols[f"{component}.{out}"])
        scale = float(np.ptp(ref)) or 1.0
        # measured at most 2.1e-12 of the range (Road.road_velocity; fmusim's clock differs in the last bits)
        assert np.max(np.abs(host.columns[f"{component}.{out}"] - ref)) <= 1e-10 * scale, out
