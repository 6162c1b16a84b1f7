"""The master integrates Model Exchange FMUs (issue 15, item 2 of the ME loop; master/me.py).

On the Reference-FMUs corpus (``../shared/hosts/reference-fmus``, FMI 2.0 and 3.0): VanDerPol alone
against fmpy.simulate_fmu's CVODE and against the FMU's own reference results (made with forward Euler
at the output interval: our ``euler`` solver reproduces them), BouncingBall with its state events against
fmpy and against the analytic bounce times, the solver's order measured, and a system that mixes ME and
CS FMUs of both versions from a scenario and from its SSP. Where the corpus is absent, these skip.
"""
from __future__ import annotations

import math
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from mrcosim import cli
from mrcosim.master.cosim import ConfigurationError, CoSimulation, CoSimulationError, Recorder, run_loop
from mrcosim.master.me import MeSolver, Transfer, transfer_order
from mrcosim.master.run import run
from mrcosim.master.scenario import ScenarioError, load_scenario
from mrcosim.master.ssp import Component, SystemStructure

from corpus import CORPUS, copy_mixed_fmus, mixed_scenario, needs_corpus
VERSIONS = ("2.0", "3.0")
G, BOUNCE = 9.81, 0.7   # BouncingBall's defaults (its modelDescription: g = -9.81 m/s2, e = 0.7, h0 = 1 m)


def _alone(version: str, name: str, step: float, stop: float, solver: MeSolver) -> CoSimulation:
    system = SystemStructure(name, (Component(name, f"resources/{name}.fmu", ()),), ())
    return CoSimulation(system, {name: CORPUS / version / f"{name}.fmu"}, {}, step, coupling="jacobi",
                        stop_time=stop, interfaces={name: "me"}, me_solver=solver)


def _run_alone(version, name, outputs, step, stop, solver):
    cosim = _alone(version, name, step, stop, solver)
    recorder = Recorder([(name, o) for o in outputs], 1)
    events = []
    original = cosim.initialize

    def initialize():   # keep the ME system's event record for the test (terminate drops the system)
        original()
        events.append(cosim.me_system)
    cosim.initialize = initialize
    run_loop(cosim, recorder, round(stop / step))
    return recorder, events[0]


def _fmpy_me(version, name, outputs, step, stop):
    from fmpy import simulate_fmu
    return simulate_fmu(str(CORPUS / version / f"{name}.fmu"), fmi_type="ModelExchange", stop_time=stop,
                        output_interval=step, output=outputs, relative_tolerance=1e-10, record_events=False)


def _reference(version, name) -> np.ndarray:
    with zipfile.ZipFile(CORPUS / version / f"{name}.fmu") as archive:
        text = archive.read(f"extra/org.fmi-standard.fmi-ls-ref/{name}_out.csv").decode()
    return np.genfromtxt(text.splitlines(), delimiter=",", names=True)


# ---------------------------------------------------------------- VanDerPol: smooth, no events
@needs_corpus
@pytest.mark.parametrize("version", VERSIONS)
def test_vanderpol_me_with_rk4_agrees_with_fmpys_cvode(version):
    rec, _ = _run_alone(version, "VanDerPol", ["x0", "x1"], 0.01, 5.0, MeSolver("rk4", 1))
    ref = _fmpy_me(version, "VanDerPol", ["x0", "x1"], 0.01, 5.0)
    np.testing.assert_array_equal(rec.time, ref["time"])
    for j, out in enumerate(["x0", "x1"]):   # measured 5.7e-9 and 1.4e-8 (RK4 at 10 ms against CVODE at 1e-10)
        assert np.max(np.abs(rec.rows[:, j] - ref[out])) < 1e-7, out


@needs_corpus
@pytest.mark.parametrize("method", ["rk4", "cvode"])
def test_an_me_run_gives_the_same_bytes_twice(method):
    first, _ = _run_alone("3.0", "BouncingBall", ["h", "v"], 0.01, 3.0, MeSolver(method, 2, 1e-8))
    again, _ = _run_alone("3.0", "BouncingBall", ["h", "v"], 0.01, 3.0, MeSolver(method, 2, 1e-8))
    assert first.rows.tobytes() == again.rows.tobytes()


@needs_corpus
@pytest.mark.parametrize("version", VERSIONS)
def test_vanderpol_me_with_euler_reproduces_the_fmus_own_reference_results(version):
    """The corpus's reference results were made with forward Euler at the 10 ms output interval."""
    ref = _reference(version, "VanDerPol")
    stop = float(ref["time"][-1])
    rec, _ = _run_alone(version, "VanDerPol", ["x0", "x1"], 0.01, stop, MeSolver("euler", 1))
    for j, out in enumerate(["x0", "x1"]):   # measured 1.6e-14 and 3.1e-14 over 20 s
        assert np.max(np.abs(rec.rows[:, j] - ref[out])) < 1e-12, out


def _vanderpol_x0(solver: MeSolver) -> np.ndarray:
    rec, _ = _run_alone("2.0", "VanDerPol", ["x0"], 0.2, 4.0, solver)
    return rec.rows[:, 0]


@needs_corpus
@pytest.mark.parametrize("method,order", [("rk4", 4), ("euler", 1)])
def test_the_solvers_error_shrinks_at_their_order_as_the_step_shrinks(method, order):
    """Against the same method at 1/256 of the step (RK4 there is within 1e-13 of the exact solution; for
    Euler that self-reference carries 1/256 of the coarse error into the measured rate, which stays ~1)."""
    exact = _vanderpol_x0(MeSolver("rk4", 256))
    errors = [float(np.max(np.abs(_vanderpol_x0(MeSolver(method, n)) - exact))) for n in (2, 4, 8)]
    rates = [math.log2(a / b) for a, b in zip(errors, errors[1:])]
    assert all(abs(rate - order) < 0.3 for rate in rates), (errors, rates)


@needs_corpus
def test_cvode_error_shrinks_with_its_tolerance():
    exact = _fmpy_me("3.0", "VanDerPol", ["x0"], 0.01, 5.0)["x0"]
    errors = []
    for tol in (1e-4, 1e-6, 1e-8):
        rec, _ = _run_alone("3.0", "VanDerPol", ["x0"], 0.01, 5.0, MeSolver("cvode", tolerance=tol))
        errors.append(float(np.max(np.abs(rec.rows[:, 0] - exact))))
    assert errors[0] > errors[1] > errors[2] and errors[2] < 1e-6, errors


# ---------------------------------------------------------------- BouncingBall: state events
def _bounce_times(n: int) -> list[float]:
    """Free fall from 1 m, rebound at 0.7 of the impact speed: t_1 = sqrt(2 h0 / g), then 2 v_k / g."""
    t, v = math.sqrt(2 / G), math.sqrt(2 * G)
    times = [t]
    for _ in range(n - 1):
        v *= BOUNCE
        t += 2 * v / G
        times.append(t)
    return times


@needs_corpus
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("method,tol", [("rk4", 1e-9), ("cvode", 1e-5)])
def test_bouncing_ball_bounces_at_the_analytic_times(version, method, tol):
    """RK4 integrates free fall exactly (a quadratic), so bisection finds each bounce to the last bits."""
    _, system = _run_alone(version, "BouncingBall", ["h", "v"], 0.01, 3.0, MeSolver(method, 1, 1e-8))
    found = list(system.state_event_times)[:4]
    assert len(found) == 4, found
    np.testing.assert_allclose(found, _bounce_times(4), atol=tol, rtol=0)


@needs_corpus
@pytest.mark.parametrize("version", VERSIONS)
def test_bouncing_ball_me_agrees_with_fmpys_cvode(version):
    rec, system = _run_alone(version, "BouncingBall", ["h", "v"], 0.01, 3.0, MeSolver("rk4", 1))
    ref = _fmpy_me(version, "BouncingBall", ["h", "v"], 0.01, 3.0)
    np.testing.assert_array_equal(rec.time, ref["time"])
    assert system.events["state"] >= 4
    # measured 7.8e-10 m and 5.4e-8 m/s: fmpy's CVODE at 1e-10 locates the bounces as closely
    assert np.max(np.abs(rec.rows[:, 0] - ref["h"])) < 1e-6
    assert np.max(np.abs(rec.rows[:, 1] - ref["v"])) < 1e-5


@needs_corpus
@pytest.mark.parametrize("version", VERSIONS)
def test_bouncing_ball_euler_equals_the_reference_results_until_the_first_bounce(version):
    """The reference results are Euler at 1 ms with each event taken at the end of the step it fell in;
    the master locates the event, so the two part at the first bounce (0.45 s), not before."""
    ref = _reference(version, "BouncingBall")
    rec, _ = _run_alone(version, "BouncingBall", ["h", "v"], 0.01, 3.0, MeSolver("euler", 10))
    before = rec.time < _bounce_times(1)[0]
    assert before.sum() == 46
    for j, out in enumerate(["h", "v"]):
        assert np.max(np.abs(rec.rows[before, j] - ref[out][:len(rec.time)][before])) < 1e-12, out


# ---------------------------------------------------------------- systems
RECORD = ["Oscillator.x0", "Through2.Float64_continuous_output", "Through3.Float64_continuous_output"]
STEP, STOP = 0.01, 1.0


def _scenario(folder: Path, interfaces: dict[str, str], engine: str = "master", extra: str = "") -> Path:
    table = "\n".join(f'{k} = "{v}"' for k, v in interfaces.items())
    return mixed_scenario(folder, "mixed-me", RECORD, engine, STEP, STOP, experiment=extra,
                          tables=f"[experiment.interfaces]\n{table}\n")


@pytest.fixture(scope="module")
def mixed(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("mixed-me")
    copy_mixed_fmus(folder)
    return folder


INTERFACE_MIXES = {
    "all-me": {"Oscillator": "me", "Through2": "me", "Through3": "me"},
    "me-cs-me": {"Oscillator": "me", "Through2": "cs", "Through3": "me"},
    "cs-me-cs": {"Oscillator": "cs", "Through2": "me", "Through3": "cs"},
}


@needs_corpus
@pytest.mark.parametrize("coupling", ["jacobi", "gauss-seidel"])
@pytest.mark.parametrize("mix", sorted(INTERFACE_MIXES))
def test_a_system_mixing_me_and_cs_fmus_of_both_versions_runs_from_a_scenario(mixed, mix, coupling):
    folder = mixed / f"{mix}-{coupling}"
    folder.mkdir(exist_ok=True)
    for fmu in mixed.glob("*.fmu"):
        shutil.copy(fmu, folder)
    scenario = load_scenario(_scenario(folder, INTERFACE_MIXES[mix]), [f'experiment.coupling="{coupling}"'])
    result = run(scenario, fmu_dir=folder)
    assert result.complete, [r.error for r in result.runs]
    columns = result.runs[0].columns
    x0 = columns["Oscillator.x0"]
    assert len(x0) == round(STOP / STEP) + 1 and np.ptp(x0) > 0.1
    # every feedthrough's input is set before the next one reads (inside the ME system at every evaluation,
    # at the communication points from and to CS FMUs): the same value all along
    np.testing.assert_array_equal(columns["Through2.Float64_continuous_output"], x0)
    np.testing.assert_array_equal(columns["Through3.Float64_continuous_output"], x0)
    if INTERFACE_MIXES[mix]["Oscillator"] == "me":   # the oscillator as ME: close to its CS result (Euler 10 ms)
        cs = run(_scenario(folder, {"Oscillator": "cs"}), fmu_dir=folder).runs[0].columns["Oscillator.x0"]
        assert 1e-4 < np.max(np.abs(x0 - cs)) < 0.05   # CS VanDerPol is forward Euler at 10 ms, ME here RK4


@needs_corpus
def test_me_from_an_exported_ssp_with_the_interface_set_on_the_command_line(mixed, tmp_path):
    from mrcosim.exchange.ssp_export import export_ssp
    from mrcosim.master.bindings import open_ssp
    scenario = _scenario(mixed, {})
    ssp = export_ssp(scenario, "only", out=tmp_path / "mixed.ssp", fmu_dir=mixed)
    direct = run(load_scenario(scenario, ['experiment.interface="me"']), fmu_dir=mixed).runs[0].columns
    assert cli.main(["run", str(ssp), "--out", str(tmp_path / "out"), "--jobs", "1", "--interface", "me"]) == 0
    written = np.genfromtxt(tmp_path / "out" / "mixed-me-only" / "results.csv", delimiter=",", names=True,
                            deletechars="")
    np.testing.assert_allclose(written["Oscillator.x0"], direct["Oscillator.x0"], rtol=1e-15, atol=0)
    data, fmus, extracted = open_ssp(ssp)
    try:
        again = run(load_scenario(data, ['experiment.interface="me"'], origin=str(ssp)), fmu_dir=fmus).runs[0]
    finally:
        shutil.rmtree(extracted, ignore_errors=True)
    for name in RECORD:
        np.testing.assert_array_equal(again.columns[name], direct[name], err_msg=name)


# ---------------------------------------------------------------- refusals, one line each
def _without_model_exchange(source: Path, out: Path) -> Path:
    """A copy of ``source`` whose model description offers co-simulation only."""
    import re
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = re.sub(rb"<ModelExchange[^>]*?(/>|>.*?</ModelExchange>)", b"", data, flags=re.S)
            dst.writestr(item, data)
    return out


@needs_corpus
@pytest.mark.parametrize("version", VERSIONS)
def test_an_fmu_without_model_exchange_is_refused_by_name(tmp_path, version):
    fmu = _without_model_exchange(CORPUS / version / "VanDerPol.fmu", tmp_path / "VanDerPol.fmu")
    system = SystemStructure("v", (Component("Oscillator", "resources/VanDerPol.fmu", ()),), ())
    with pytest.raises(ConfigurationError, match=r"^component 'Oscillator': .*VanDerPol.fmu has no Model Exchange "
                                                 r"interface \(experiment.interfaces.Oscillator = \"me\"\); it offers "
                                                 r"co-simulation only$"):
        CoSimulation(system, {"Oscillator": fmu}, {}, 0.01, interfaces={"Oscillator": "me"})


@needs_corpus
@pytest.mark.parametrize("coupling", ["jacobi-transfer", "sequential-transfer"])
def test_a_transfer_coupling_refuses_me_fmus_by_name(coupling):
    system = SystemStructure("v", (Component("VanDerPol", "resources/VanDerPol.fmu", ()),), ())
    with pytest.raises(ConfigurationError, match=rf"^coupling '{coupling}' .*Model Exchange FMUs \(VanDerPol\) run "
                                                 r"with 'jacobi' or 'gauss-seidel'$"):
        CoSimulation(system, {"VanDerPol": CORPUS / "3.0" / "VanDerPol.fmu"}, {}, 0.01, coupling=coupling,
                     interfaces={"VanDerPol": "me"})


@needs_corpus
def test_the_container_engine_refuses_me_fmus_by_name(mixed, tmp_path):
    for fmu in mixed.glob("*.fmu"):
        shutil.copy(fmu, tmp_path)
    with pytest.raises(ConfigurationError, match=r"experiment.engine: the container engine runs co-simulation FMUs "
                                                 r"only; Oscillator are Model Exchange"):
        run(_scenario(tmp_path, {"Oscillator": "me"}, engine="container"), fmu_dir=tmp_path)


@needs_corpus
def test_an_interface_for_an_unknown_component_is_refused_by_name(mixed, tmp_path):
    for fmu in mixed.glob("*.fmu"):
        shutil.copy(fmu, tmp_path)
    with pytest.raises(ConfigurationError, match=r"experiment.interfaces: unknown component\(s\) \['Oscilator'\]"):
        run(_scenario(tmp_path, {"Oscilator": "me"}), fmu_dir=tmp_path)


@pytest.mark.parametrize("key,value,message", [
    ("interface", '"model-exchange"', r"key 'experiment.interface': expected one of cs, me, got 'model-exchange'"),
    ("interfaces.Road", '"ME"', r"key 'experiment.interfaces.Road': expected one of cs, me, got 'ME'"),
    ("me_solver", '"rk45"', r"key 'experiment.me_solver': expected one of rk4, euler, cvode, got 'rk45'"),
    ("me_substeps", "0", r"key 'experiment.me_substeps': expected an integer from 1 to 100000, got 0"),
    ("me_tolerance", "2.0", r"key 'experiment.me_tolerance': expected a relative tolerance below 1, got 2.0"),
])
def test_bad_me_keys_are_one_line_naming_the_key(key, value, message):
    scenario = Path(__file__).resolve().parents[1] / "scenarios" / "paper-table4.toml"
    with pytest.raises(ScenarioError, match=message):
        load_scenario(scenario, [f"experiment.{key}={value}"])


def test_connections_between_me_fmus_are_ordered_by_their_dependencies():
    # A.y depends on A.u; B feeds A.u: B -> A must be transferred before A -> C
    a_to_c = Transfer("A", 1, "y", "C", 10, "u")
    b_to_a = Transfer("B", 2, "y", "A", 3, "u")
    depends = {"A": {1: {3}}, "B": {2: set()}, "C": {}}
    assert transfer_order([a_to_c, b_to_a], depends) == [b_to_a, a_to_c]


def test_an_algebraic_loop_between_me_fmus_is_refused_naming_its_variables():
    loop = [Transfer("A", 1, "y", "B", 2, "u"), Transfer("B", 3, "y", "A", 4, "u")]
    with pytest.raises(ValueError, match=r"algebraic loop between Model Exchange FMUs .*: B.u <- A.y, A.u <- B.y"):
        transfer_order(loop, {"A": {1: {4}}, "B": {3: {2}}})


@needs_corpus
@pytest.mark.parametrize("version", VERSIONS)
def test_dahlquist_me_decays_as_the_exponential_with_rk4s_own_error(version):
    """x' = -k x, x(0) = 1: RK4's step multiplies by 1 - kh + ... + (kh)^4/24 = exp(-kh) - (kh)^5/120 + ...,
    so at t it is too large by k t (k h)^4 / 120 (relative): 2.67e-9 at t = 1 s for k = 2, h = 10 ms."""
    k, h = 2.0, 0.01
    system = SystemStructure("d", (Component("Dahlquist", "resources/Dahlquist.fmu", ()),), ())
    cosim = CoSimulation(system, {"Dahlquist": CORPUS / version / "Dahlquist.fmu"}, {"Dahlquist": {"k": k}}, h,
                         interfaces={"Dahlquist": "me"}, stop_time=1.0)
    recorder = Recorder([("Dahlquist", "x")], 1)
    run_loop(cosim, recorder, 100)
    t, x = recorder.time, recorder.rows[:, 0]
    relative = (x - np.exp(-k * t))[1:] / np.exp(-k * t[1:])
    # the leading term; the next ones add 1.7 % at k h = 0.02
    np.testing.assert_allclose(relative, k * t[1:] * (k * h) ** 4 / 120, rtol=0.025)


@needs_corpus
def test_a_do_step_at_another_time_than_the_me_systems_is_one_line():
    system = SystemStructure("d", (Component("Dahlquist", "resources/Dahlquist.fmu", ()),), ())
    cosim = CoSimulation(system, {"Dahlquist": CORPUS / "3.0" / "Dahlquist.fmu"}, {}, 0.01,
                         interfaces={"Dahlquist": "me"}, stop_time=1.0)
    cosim.initialize()
    try:
        with pytest.raises(CoSimulationError, match=r"^doStep from t = 0.5 s, but the Model Exchange FMUs are at "
                                                     r"t = 0 s$"):
            cosim.slaves["Dahlquist"].fmu.doStep(0.5, 0.01)
    finally:
        cosim.terminate()


# ---------------------------------------------------------------- the ME system alone, on a model in Python
class _Falling:
    """A member of the ME system in pure Python: h' = -1 from h = 1; a state event where h crosses 0.25
    (h is reset to 1), a time event at 0.6 s (a counter), a step event asked once after 0.3 s."""
    name, nx, nz = "Falling", 1, 1

    def __init__(self):
        self.t, self.h, self.count, self.asked = 0.0, 1.0, 0, False
        self.calls: list[str] = []

    def set_time(self, t):
        self.t = t

    def set_states(self, x):
        self.h = float(x[0])

    def get_states(self, x):
        x[0] = self.h

    def get_nominals(self, x):
        x[0] = 1.0

    def get_derivatives(self, dx):
        dx[0] = -1.0

    def get_event_indicators(self, z):
        z[0] = self.h - 0.25

    def enter_event_mode(self):
        self.calls.append(f"event {self.t:.6f}")

    def update_discrete_states(self):
        if self.h <= 0.25 + 1e-12:
            self.h = 1.0
        if abs(self.t - 0.6) < 1e-12:
            self.count += 1
        return False, False, True, (0.6 if self.t < 0.6 - 1e-12 else None)

    def enter_continuous_time_mode(self):
        pass

    def completed_integrator_step(self):
        if self.t >= 0.3 - 1e-12 and not self.asked:
            self.asked = True
            return True, False
        return False, False

    def transfer_reader(self, vrs):
        raise AssertionError("no connections")

    transfer_writer = transfer_reader


@pytest.mark.parametrize("method", ["rk4", "euler", "cvode"])
def test_the_me_system_handles_state_time_and_step_events(method):
    from mrcosim.master.me import MeSystem
    member = _Falling()
    system = MeSystem([member], [], MeSolver(method, 1, 1e-10), 0.1)
    system.start(0.0)
    for k in range(10):
        system.advance(k * 0.1, 0.1)
    assert system.events == {"time": 1, "state": 1, "step": 1}
    assert member.count == 1
    # h = 1 - t reaches 0.25 at t = 0.75 (every solver is exact on a constant slope), then restarts at 1
    assert list(system.state_event_times) == pytest.approx([0.75], abs=1e-9)
    assert member.h == pytest.approx(1.0 - 0.25, abs=1e-9)
    assert [c.split()[1][:4] for c in member.calls] == ["0.30", "0.60", "0.75"]   # step, time, state event
