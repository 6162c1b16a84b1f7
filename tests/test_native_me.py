"""FMI 2.0 Model Exchange of the native FMUs (issue 15): the same archive, the same model code.

- modelDescription: <ModelExchange>, the spec's states with their der(...) variables, Derivatives
  and InitialUnknowns, numberOfEventIndicators 0 (every event is a time event);
- derivatives bit-equal to the Python physics core's (vehicle.derivative, DamperModel.derivative)
  at seeded random states and inputs, every Damper variant with and without the current lag;
- fmpy's ModelExchange simulation (explicit Euler at shrinking steps, CVODE at shrinking tolerances)
  converges to the co-simulation result (RK4 sub-steps, exact inputs), Euler at first order; the
  functions of time (Road, Actuator) and the sampled Controller give co-simulation's values;
- the ME state machine refuses illegal calls with fmi2Error and a message naming the call.
"""
from __future__ import annotations

import ctypes
import math
import random
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model, FMU2Slave
from fmu_harness import _LOG, logging_callbacks

from mrcosim.physics import damper as dm
from mrcosim.physics import vehicle as vh
from mrcosim.spec import COMPONENTS, DAMPER, VEHICLE

NAMES = [c.name for c in COMPONENTS]
SPECS = {c.name: c for c in COMPONENTS}
DAMPER_CASES = [(v, tau) for v in DAMPER.variants for tau in (0.0, 0.02)]


def _fmu(native_fmu_dir: Path, name: str) -> Path:
    return native_fmu_dir / f"{name}.fmu"


class MEInstance:
    """One Model Exchange instance through fmpy's FMU2Model, set up and in continuous-time mode;
    ``errors()``: the error messages it logged (tests/fmu_harness.py's one logger)."""

    count = 0

    def __init__(self, path: Path, unzip: Path, start: dict | None = None, interface: str = "me"):
        extract(str(path), unzipdir=str(unzip))
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        cls = FMU2Model if interface == "me" else FMU2Slave
        identifier = (self.md.modelExchange if interface == "me" else self.md.coSimulation).modelIdentifier
        MEInstance.count += 1
        self.name = f"me_{interface}_{MEInstance.count}"
        self.fmu = cls(guid=self.md.guid, unzipDirectory=str(unzip), modelIdentifier=identifier, instanceName=self.name)
        self._callbacks = logging_callbacks()
        self.fmu.instantiate(loggingOn=False, callbacks=self._callbacks)
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        for key, value in (start or {}).items():
            if isinstance(value, int):
                self.fmu.setInteger([self.vr[key]], [value])
            else:
                self.fmu.setReal([self.vr[key]], [value])
        self.fmu.exitInitializationMode()
        if interface == "me":   # the initial event iteration, as FMI 2.0 section 3.2.3 has a host do it
            self.iterations = 0
            while True:
                self.event = self.fmu.newDiscreteStates()
                self.iterations += 1
                if not self.event[0] or self.iterations == 10:
                    break
            self.fmu.enterContinuousTimeMode()
        self.nx = len(self.md.derivatives)

    def set_states(self, x):
        self.fmu.setContinuousStates((ctypes.c_double * self.nx)(*x), self.nx)

    def states(self) -> list[float]:
        x = (ctypes.c_double * self.nx)()
        self.fmu.getContinuousStates(x, self.nx)
        return list(x)

    def derivatives(self) -> list[float]:
        dx = (ctypes.c_double * self.nx)()
        self.fmu.getDerivatives(dx, self.nx)
        return list(dx)

    def set(self, **values):
        self.fmu.setReal([self.vr[k] for k in values], list(values.values()))

    def get(self, *names) -> list[float]:
        return self.fmu.getReal([self.vr[k] for k in names])

    def errors(self) -> list[str]:
        return [text for who, status, _, text in _LOG if who == self.name and status >= 3]

    def close(self):
        self.fmu.freeInstance()
        self.fmu.freeLibrary()


@pytest.fixture
def me(native_fmu_dir, tmp_path):
    made = []

    def make(name: str, start: dict | None = None, interface: str = "me") -> MEInstance:
        inst = MEInstance(_fmu(native_fmu_dir, name), tmp_path / f"{name}-{len(made)}", start, interface)
        made.append(inst)
        return inst
    yield make
    for inst in made:
        inst.close()


# ------------------------------------------------------------------ modelDescription

@pytest.mark.parametrize("name", NAMES)
def test_model_description_declares_model_exchange_from_the_spec(native_fmu_dir, name):
    spec = SPECS[name]
    md = read_model_description(str(_fmu(native_fmu_dir, name)))
    assert md.modelExchange is not None and md.coSimulation is not None
    assert md.modelExchange.modelIdentifier == md.coSimulation.modelIdentifier == name
    assert md.numberOfEventIndicators == 0
    states = [d.variable.derivative.name for d in md.derivatives]
    assert states == [s.name for s in spec.me.states]
    assert [d.variable.name for d in md.derivatives] == [s.derivative_name for s in spec.me.states]
    by_name = {v.name: v for v in md.modelVariables}
    for s in spec.me.states:
        der = by_name[s.derivative_name]
        assert der.causality == "local" and der.variability == "continuous" and der.initial == "calculated"
        assert der.unit == {"m": "m/s", "m/s": "m/s2", "V": "V/s", "A": "A/s"}[by_name[s.name].unit]
    # every co-simulation value reference stays where it was: ME variables come after them
    assert [v.name for v in md.modelVariables[:len(spec.variables)]] == [v.name for v in spec.variables]
    initial = {u.variable.name for u in md.initialUnknowns}
    assert {s.derivative_name for s in spec.me.states} <= initial


# ------------------------------------------------------------------ derivative parity

def _random(rng: random.Random, scale: float) -> float:
    return rng.uniform(-scale, scale)


def test_vehicle_derivatives_bit_equal_python(me):
    params = vh.QuarterCarParameters.from_dict(VEHICLE.defaults())
    inst = me("Vehicle")
    rng = random.Random(15)
    for k in range(200):
        x = [_random(rng, 0.05), _random(rng, 1.0), _random(rng, 0.02), _random(rng, 2.0)]
        zr, force = _random(rng, 0.05), _random(rng, 3000.0)
        inst.fmu.setTime(0.001 * k)
        inst.set_states(x)
        inst.set(road_height=zr, damper_force=force, road_velocity=_random(rng, 1.0),
                 damper_force_velocity_gradient=rng.uniform(0.0, 5000.0))
        expected = vh.derivative(x, params, zr, force)
        got = inst.derivatives()
        assert got == expected, (k, x, zr, force)
        # the der(...) variables read the same bits
        assert inst.get(*(s.derivative_name for s in VEHICLE.me.states)) == expected


def _damper_params(variant: str, tau: float) -> dict:
    params = DAMPER.defaults()
    params.update({"variant": variant, "lag.time_constant": tau})
    return params


def _damper_start(variant: str, tau: float) -> dict:
    code = list(DAMPER.variants).index(variant) + 1
    return {"variant": code, "lag.time_constant": tau}


@pytest.mark.parametrize("variant,tau", DAMPER_CASES, ids=[f"{v}-lag{t}" for v, t in DAMPER_CASES])
def test_damper_derivatives_bit_equal_python(me, variant, tau):
    params = _damper_params(variant, tau)
    model = dm.make_damper(variant, params)
    current_max = params["current_max"]
    inst = me("Damper", _damper_start(variant, tau))
    rng = random.Random(1500 + len(variant))
    n = model.n_states
    inner = n - (1 if tau > 0 else 0)
    slots = list(range(inner)) + ([3] if tau > 0 else [])
    for k in range(200):
        full = [_random(rng, 1e-3), _random(rng, 0.02), rng.uniform(0.0, 3.0), rng.uniform(0.0, current_max)]
        state = [full[s] for s in slots]
        x, v = _random(rng, 0.03), _random(rng, 0.5)
        current = rng.uniform(-0.2, current_max * 1.2)   # beyond the clamp too
        inst.fmu.setTime(0.001 * k)
        inst.set_states(full)
        inst.set(suspension_deflection=x, suspension_velocity=v, current=current)
        clamped = min(max(current, 0.0), current_max)
        expected_used = model.derivative(state, x, v, clamped)
        expected = [0.0] * 4
        for slot, value in zip(slots, expected_used):
            expected[slot] = value
        assert inst.derivatives() == expected, (k, full, x, v, current)
        # unused slots read 0 whatever was set, used ones what was set
        assert inst.states() == [full[s] if s in slots else 0.0 for s in range(4)]


# ------------------------------------------------------------------ convergence to co-simulation

def _cs(path: Path, stop: float, step: float, **kw):
    return simulate_fmu(str(path), fmi_type="CoSimulation", stop_time=stop, step_size=step, output_interval=step,
                        **kw)


def _me(path: Path, stop: float, interval: float, solver: str, **kw):
    return simulate_fmu(str(path), fmi_type="ModelExchange", solver=solver, stop_time=stop,
                        output_interval=interval, **kw)


def _on_grid(result, times):
    """The rows of ``result`` at ``times`` (to 1e-9 s; the last row of a time recorded twice at an event)."""
    from mrcosim.exchange.me_hosts import rows_at
    picked = rows_at(result, times)
    assert len(picked) == len(times), (len(picked), len(times))
    return picked


def _error(me_result, cs_result, names) -> float:
    """Largest difference at the co-simulation output points, relative to each variable's range there."""
    grid = _on_grid(me_result, cs_result["time"])
    worst = 0.0
    for name in names:
        scale = float(np.ptp(cs_result[name])) or 1.0
        worst = max(worst, float(np.max(np.abs(grid[name] - cs_result[name]))) / scale)
    return worst


def _ramp_input(names_values: dict, stop: float):
    """A structured fmpy input: value(t) = a + b*t for each name -> (a, b), two points (linear: exact)."""
    dtype = [("time", float)] + [(n, float) for n in names_values]
    rows = [(t, *(a + b * t for a, b in names_values.values())) for t in (0.0, stop)]
    return np.array(rows, dtype=dtype)


# The co-simulation reference takes RK4 sub-steps of max_internal_step = 1 us (its own error far below
# what is measured). Compared: the states (fmpy records a co-simulation output before it sets the next
# input, so an output with direct feedthrough, the damper force, lags its input by one step there). Inputs: a + b*t, set exactly at each communication point in both interfaces.
# fmpy's ModelExchange loop sets inputs only at its output points (held in between), so CVODE is run
# on inputs that are constant (a moving input would give a floor of the hold's error, not of the
# tolerance); the ramp cases are for Euler, whose output interval is its step.
FINE = {"max_internal_step": 1e-6}
CONVERGENCE = {
    # case: (FMU, start values, inputs name -> (a, b), compared outputs, stop time, solvers)
    "Vehicle": ("Vehicle", {}, {"road_height": (0.01, 0.0), "damper_force": (50.0, 0.0)},
                ("body_displacement", "wheel_displacement", "body_velocity"), 0.3, ("Euler", "CVode")),
    # k0 = 0: the displacement leaves the states' equations, so a constant velocity drives the hysteresis
    # with inputs that are constant for CVODE and consistent for co-simulation's x0 + v*t
    "Damper-bouc_wen": ("Damper", {**_damper_start("bouc_wen", 0.0), "bouc_wen.k0": 0.0},
                        {"suspension_deflection": (0.0, 0.0), "suspension_velocity": (0.05, 0.0),
                         "current": (0.2, 0.0)}, ("bouc_wen.z", "bouc_wen.y", "bouc_wen.u"), 0.2, ("Euler", "CVode")),
    "Damper-bouc_wen-ramp": ("Damper", _damper_start("bouc_wen", 0.0),
                             {"suspension_deflection": (0.0, 0.05), "suspension_velocity": (0.05, 0.0),
                              "current": (0.2, 0.0)}, ("bouc_wen.z", "bouc_wen.y", "bouc_wen.u"), 0.2, ("Euler",)),
    "Damper-tanh-lag": ("Damper", _damper_start("tanh", 0.02),
                        {"suspension_deflection": (0.01, 0.0), "suspension_velocity": (0.05, 0.0),
                         "current": (0.3, 0.0)}, ("lag.i_eff",), 0.2, ("Euler", "CVode")),
    "Damper-bouc_wen-lag-ramp": ("Damper", _damper_start("bouc_wen", 0.01),
                                 {"suspension_deflection": (0.0, 0.05), "suspension_velocity": (0.05, 0.0),
                                  "current": (0.3, 0.0)}, ("bouc_wen.z", "bouc_wen.y", "bouc_wen.u", "lag.i_eff"),
                                 0.2, ("Euler",)),
}
EULER_STEPS = (4e-5, 2e-5, 1e-5)
CVODE_TOLERANCES = (1e-4, 1e-6, 1e-8)


def _convergence_case(native_fmu_dir, case):
    name, start, inputs, names, stop, _ = CONVERGENCE[case]
    path = _fmu(native_fmu_dir, name)
    signal = _ramp_input(inputs, stop)
    reference = _cs(path, stop, 1e-3, start_values={**start, **FINE}, input=signal, output=list(names))
    return path, start, signal, names, stop, reference


@pytest.mark.parametrize("case", [c for c in CONVERGENCE if "Euler" in CONVERGENCE[c][5]])
def test_model_exchange_euler_converges_first_order_to_cosimulation(native_fmu_dir, case):
    path, start, signal, names, stop, reference = _convergence_case(native_fmu_dir, case)
    # fmpy's Euler takes one step per output interval (and sets the inputs there): the interval is h
    errors = [_error(_me(path, stop, h, "Euler", step_size=h, start_values=start, input=signal, output=list(names)),
                     reference, names) for h in EULER_STEPS]
    ratios = [a / b for a, b in zip(errors, errors[1:])]
    print(f"ME-CONVERGENCE Euler {case}: h {EULER_STEPS} errors {['%.3g' % e for e in errors]} "
          f"ratios {['%.3f' % r for r in ratios]}")
    assert errors[-1] < 1e-2
    for r in ratios:   # first order: halving h halves the error
        assert 1.7 < r < 2.3, (errors, ratios)


@pytest.mark.parametrize("case", [c for c in CONVERGENCE if "CVode" in CONVERGENCE[c][5]])
def test_model_exchange_cvode_converges_to_cosimulation(native_fmu_dir, case):
    path, start, signal, names, stop, reference = _convergence_case(native_fmu_dir, case)
    errors = [_error(_me(path, stop, 1e-3, "CVode", relative_tolerance=tol, start_values=start, input=signal,
                         output=list(names)), reference, names) for tol in CVODE_TOLERANCES]
    print(f"ME-CONVERGENCE CVode {case}: rtol {CVODE_TOLERANCES} errors {['%.3g' % e for e in errors]}")
    assert errors[0] > errors[1] > errors[2] or errors[2] < 1e-9, errors
    assert errors[-1] < 1e-5, errors


@pytest.mark.parametrize("name", ["Road", "Actuator"])
@pytest.mark.parametrize("solver", ["Euler", "CVode"])
def test_functions_of_time_equal_cosimulation(native_fmu_dir, name, solver):
    """No states: at the output points ME's outputs are the co-simulation outputs, bit for bit."""
    path = _fmu(native_fmu_dir, name)
    stop = 2.0
    cs = _cs(path, stop, 1e-3)
    me_result = _me(path, stop, 1e-3, solver, step_size=1e-3 if solver == "Euler" else None)
    me_grid = me_result[np.isin(me_result["time"], cs["time"])]
    # fmpy records an event time twice (before and after): keep the last value per time
    _, last = np.unique(me_grid["time"][::-1], return_index=True)
    me_grid = me_grid[::-1][last]
    assert len(me_grid) == len(cs)
    for var in cs.dtype.names[1:]:
        assert np.array_equal(me_grid[var], cs[var]), var


def test_controller_samples_as_cosimulation(native_fmu_dir):
    """ME with sample_period = the CS step: the same currents (one sample of delay), bit for bit."""
    path = _fmu(native_fmu_dir, "Controller")
    stop = 0.5
    code = list(SPECS["Controller"].variants).index("skyhook_continuous") + 1 \
        if "skyhook_continuous" in SPECS["Controller"].variants else 2
    start = {"variant": code}
    t = np.round(np.arange(0.0, stop + 1e-9, 1e-3), 12)
    signal = np.array([(ti, math.sin(20 * ti), 0.3 * math.cos(15 * ti), 0.1 * math.sin(40 * ti), 0.01 * math.sin(7 * ti),
                        0.2 * math.cos(9 * ti)) for ti in t],
                      dtype=[("time", float), ("body_acceleration", float), ("body_velocity", float),
                             ("wheel_velocity", float), ("suspension_deflection", float),
                             ("suspension_velocity", float)])
    cs = _cs(path, stop, 1e-3, start_values=start, input=signal)
    me_result = _me(path, stop, 1e-3, "Euler", step_size=1e-3, start_values=start, input=signal)
    _, last = np.unique(me_result["time"][::-1], return_index=True)
    me_grid = me_result[::-1][last]
    n = min(len(cs), len(me_grid))
    assert n > 400
    assert np.ptp(cs["current"]) > 0, "the law's output should vary with these inputs"
    assert np.array_equal(me_grid["current"][:n], cs["current"][:n])


# ------------------------------------------------------------------ the state machine

def _restart(fmu, until: str) -> None:
    """fmi2Reset, then the ME sequence up to ``until``: init, event or cont."""
    fmu.reset()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    if until == "init":
        return
    fmu.exitInitializationMode()
    if until == "event":
        return
    fmu.newDiscreteStates()
    fmu.enterContinuousTimeMode()


@pytest.mark.parametrize("name", NAMES)
def test_model_exchange_illegal_calls_are_refused(me, name):
    inst = me(name)
    fmu, nx = inst.fmu, inst.nx
    buf = (ctypes.c_double * max(nx, 1))()
    wrong = (ctypes.c_double * (nx + 1))()
    # (state to start from, call, arguments, what the message says)
    cases = [
        ("cont", fmu.enterContinuousTimeMode, (), "fmi2EnterContinuousTimeMode: illegal call sequence: not allowed "
                                                  "in state continuousTimeMode (allowed in: eventMode)"),
        ("cont", fmu.newDiscreteStates, (), "fmi2NewDiscreteStates: illegal call sequence: not allowed in state "
                                            "continuousTimeMode"),
        ("init", fmu.getDerivatives, (buf, nx), "fmi2GetDerivatives: the continuous states and derivatives exist "
                                                "from fmi2ExitInitializationMode on"),
        ("event", fmu.setContinuousStates, (buf, nx), "fmi2SetContinuousStates: illegal call sequence: not allowed "
                                                      "in state eventMode (allowed in: continuousTimeMode)"),
        ("event", fmu.completedIntegratorStep, (), "fmi2CompletedIntegratorStep: illegal call sequence"),
        ("init", fmu.enterEventMode, (), "fmi2EnterEventMode: illegal call sequence: not allowed in state "
                                         "initializationMode"),
        ("cont", fmu.getDerivatives, (wrong, nx + 1), f"fmi2GetDerivatives: nx = {nx + 1}, but this FMU has {nx}"),
        ("cont", fmu.setTime, (float("nan"),), "fmi2SetTime: time must be finite, got nan"),
        ("event", _raw(fmu, "fmi2DoStep", ctypes.c_double, ctypes.c_double, ctypes.c_int),
         (fmu.component, 0.0, 1e-3, 1), "fmi2DoStep: illegal call: not a function of Model Exchange"),
    ]
    for until, call, args, says in cases:
        _restart(fmu, until)
        before = len(inst.errors())
        if call.__name__ == "fmi2DoStep":
            assert call(*args) == 3
        else:
            with pytest.raises(FMICallException, match="error"):
                call(*args)
        new = inst.errors()[before:]
        assert new and says in new[0], (says, new)


def _raw(fmu, name, *argtypes):
    """An FMI function of the binary as fmpy does not wrap it for this interface: (component, *argtypes)."""
    function = getattr(fmu.dll, name)
    function.argtypes = [ctypes.c_void_p, *argtypes]
    function.restype = ctypes.c_int
    return function


@pytest.mark.parametrize("name", NAMES)
def test_cosimulation_instance_has_no_model_exchange_functions(me, name):
    inst = me(name, interface="cs")
    assert _raw(inst.fmu, "fmi2SetTime", ctypes.c_double)(inst.fmu.component, 0.0) == 3
    assert "fmi2SetTime: illegal call: a Model Exchange function, and this instance was instantiated as " \
           "fmi2CoSimulation" in inst.errors()[-1]
    inst.fmu.reset()
    x = (ctypes.c_double * 4)()
    assert _raw(inst.fmu, "fmi2GetDerivatives", ctypes.c_void_p, ctypes.c_size_t)(
        inst.fmu.component, ctypes.cast(x, ctypes.c_void_p), len(SPECS[name].me.states)) == 3


@pytest.mark.parametrize("name", [c.name for c in COMPONENTS if c.me.states])
def test_nonfinite_state_is_refused_naming_it(me, name):
    inst = me(name)
    x = [0.0] * inst.nx
    x[0] = float("inf")
    with pytest.raises(FMICallException):
        inst.set_states(x)
    state = SPECS[name].me.states[0].name
    assert f"fmi2SetContinuousStates: state '{state}' set to inf at t = 0 s" in inst.errors()[-1]


@pytest.mark.parametrize("name", [c.name for c in COMPONENTS if c.by_causality("input")])
def test_nonfinite_input_refuses_the_derivatives_naming_it(me, name):
    inst = me(name)
    first = SPECS[name].by_causality("input")[0].name
    inst.set(**{first: float("nan")})
    with pytest.raises(FMICallException):
        inst.derivatives() if inst.nx else inst.fmu.enterEventMode() or inst.fmu.newDiscreteStates()
    assert f"input '{first}' is nan at t = 0 s" in inst.errors()[-1]


# ------------------------------------------------------------------ events

def _event_iteration(fmu) -> list[tuple]:
    """fmi2NewDiscreteStates until no further iteration is needed: (needed, next defined, next time) each."""
    out = []
    for _ in range(10):
        info = fmu.newDiscreteStates()
        needed, _, _, _, defined, next_time = info
        out.append((bool(needed), bool(defined), next_time))
        if not needed:
            return out
    raise AssertionError(f"no end to the event iteration: {out}")


def test_controller_sample_is_two_event_iterations_at_each_period(me):
    """Output first (newDiscreteStatesNeeded), then the inputs: the law sees what the new current made."""
    period = 0.002
    inst = me("Controller", {"variant": list(SPECS["Controller"].variants).index("skyhook_continuous") + 1,
                             "sample_period": period})
    assert inst.iterations == 2 and inst.event[4] and inst.event[5] == period   # the sample at t0: two iterations
    fmu = inst.fmu
    for k in range(1, 4):
        fmu.enterEventMode()
        fmu.setTime(k * period)
        inst.set(body_velocity=0.1 * k, suspension_velocity=-0.2)
        steps = _event_iteration(fmu)
        assert [s[0] for s in steps] == [True, False]
        assert steps[-1][1] and steps[-1][2] == pytest.approx((k + 1) * period, rel=0, abs=1e-15)
        fmu.enterContinuousTimeMode()
    fmu.enterEventMode()
    fmu.setTime(3.5 * period)     # an event between samples (another FMU's): nothing to do
    assert _event_iteration(fmu) == [(False, True, pytest.approx(4 * period, rel=0, abs=1e-15))]


def test_road_bump_time_events_at_its_ends(me):
    d = SPECS["Road"].defaults()
    inst = me("Road", {"profile": list(SPECS["Road"].variants).index("bump") + 1})
    start, end = ((d["bump.position"] + x - d["start_distance"]) / d["speed"] for x in (0.0, d["bump.length"]))
    assert inst.event[4] and inst.event[5] == start
    fmu = inst.fmu
    fmu.enterEventMode()
    fmu.setTime(start)
    assert _event_iteration(fmu)[-1][1:] == (True, end)
    fmu.enterContinuousTimeMode()
    fmu.enterEventMode()
    fmu.setTime(end)
    assert _event_iteration(fmu)[-1][1] is False   # nothing after the bump


def test_actuator_time_event_at_each_level(me):
    d = SPECS["Actuator"].defaults()
    levels = len(d["currents"].split())
    duration = d["cycles_per_level"] / d["frequency"]
    inst = me("Actuator")
    fmu = inst.fmu
    assert inst.event[4] and inst.event[5] == duration
    for k in range(1, levels):
        fmu.enterEventMode()
        fmu.setTime(k * duration)
        last = _event_iteration(fmu)[-1]
        assert last[1:] == ((True, (k + 1) * duration) if k + 1 < levels else (False, last[2]))
        fmu.enterContinuousTimeMode()


@pytest.mark.parametrize("name", NAMES)
def test_state_of_one_interface_is_refused_by_the_other(me, name):
    """A serialized co-simulation state (stepComplete) is no Model Exchange state, and the reverse."""
    for source, target, says in ((me(name, interface="cs"), me(name),
                                  "state stepComplete, which a Model Exchange instance has not"),
                                 (me(name), me(name, interface="cs"),
                                  "state continuousTimeMode, which a co-simulation instance has not")):
        state = source.fmu.getFMUstate()
        data = source.fmu.serializeFMUstate(state)
        source.fmu.freeFMUstate(state)
        restored = target.fmu.deSerializeFMUstate(data)
        with pytest.raises(FMICallException, match="error"):
            target.fmu.setFMUstate(restored)
        assert says in target.errors()[-1]
        target.fmu.freeFMUstate(restored)


# ------------------------------------------------------------------ fmusim (Reference-FMUs' host)

FMUSIM_CASES = {   # FMU: (start values, inputs name -> (a, b) of a + b*t, compared variables, CVODE limit)
    "Road": ({}, {}, ("road_height", "road_velocity"), 0.0),
    "Actuator": ({"cycles_per_level": "1"}, {}, ("suspension_deflection", "current"), 0.0),
    "Controller": ({"variant": "5"}, {"body_velocity": (0.1, 2.0), "suspension_velocity": (-0.1, 1.5)},
                   ("current",), 0.0),
    "Vehicle": ({}, {"road_height": (0.01, 0.0), "damper_force": (50.0, 0.0)},
                ("body_displacement", "wheel_displacement"), 1e-5),
    "Damper": ({"variant": "2", "max_internal_step": "1e-6"},
               {"suspension_deflection": (0.0, 0.05), "suspension_velocity": (0.05, 0.0), "current": (0.2, 0.0)},
               ("bouc_wen.z", "bouc_wen.y", "bouc_wen.u"), 1e-3),
}


def _fmusim(path: Path, interface: str, extra, start: dict, inputs: Path | None, out: Path, names) -> np.ndarray:
    from mrcosim.exchange.me_hosts import fmusim_args
    import subprocess
    done = subprocess.run(fmusim_args(path, interface, "0.3", "0.001", out, start_values=start, inputs=inputs,
                                      outputs=names, extra=extra), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, (done.stdout + done.stderr)[-2000:]
    return np.genfromtxt(out, delimiter=",", names=True, deletechars="")


@pytest.mark.parametrize("name", list(FMUSIM_CASES))
def test_fmusim_runs_model_exchange_to_the_cosimulation_result(native_fmu_dir, tmp_path, name):
    """fmusim --interface-type me (CVODE, rtol 1e-8) against its own --interface-type cs: the functions of
    time and the sampled Controller bit for bit, the ODEs within their limit (tools/me_fmusim.py: more)."""
    from mrcosim.exchange.hosts import FMUSIM
    if not FMUSIM.is_file():
        pytest.skip(f"fmusim not found at {FMUSIM} (../shared/hosts/README.md)")
    start, inputs, names, limit = FMUSIM_CASES[name]
    signal = None
    if inputs:
        signal = tmp_path / "in.csv"
        rows = ["time," + ",".join(inputs)]
        rows += [",".join([repr(k * 1e-3)] + [repr(a + b * k * 1e-3) for a, b in inputs.values()]) for k in range(301)]
        signal.write_text("\n".join(rows) + "\n", encoding="utf-8")
    path = _fmu(native_fmu_dir, name)
    cs = _fmusim(path, "cs", [], start, signal, tmp_path / "cs.csv", names)
    me_result = _on_grid(_fmusim(path, "me", ["--solver", "cvode", "--tolerance", "1e-8"], start, signal,
                                 tmp_path / "me.csv", names), cs["time"])
    worst = max(float(np.max(np.abs(me_result[n] - cs[n]))) / (float(np.ptp(cs[n])) or 1.0) for n in names)
    print(f"ME-FMUSIM {name}: CVODE rtol 1e-8 vs CS: {worst:.3g}")
    if name == "Controller":
        assert np.ptp(cs["current"]) > 0
    assert worst <= limit
