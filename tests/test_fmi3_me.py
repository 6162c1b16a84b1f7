"""FMI 3.0 Model Exchange of the native FMUs (native/fmi3/fmi3_me.c over native/fmi2/fmi2_me.c;
the modelDescription's Model Exchange part from mrcosim.build_fmi3).

- every FMI 3.0 archive declares both interfaces with the FMI 2.0 archive's capabilities, the same
  continuous states (value references, order, derivative attributes, nominals) and event indicators,
  and fmpy validates it;
- PARITY, for every FMU x variant (parameter sets included): driven through fmpy's FMI 3 and FMI 2
  Model Exchange APIs along the same trajectory (seeded random inputs, explicit Euler steps with
  seeded perturbations of the states, every time event met and handled), FMI 3.0 gives the same
  states, derivatives, event indicators, outputs and event information (nextEventTime included) as
  FMI 2.0, bit for bit; fmpy's simulate_fmu through Model Exchange with its Euler solver gives the
  same result for both versions, bit for bit (and with CVode for the default variants); fmusim
  (``--interface-type me``, Euler and CVODE) writes the same file for both;
- FMI 3.0's Model Exchange state machine: illegal calls are refused with fmi3Error and a message
  naming the FMI 3.0 function (never an fmi2 name), also where FMI 3.0's table is stricter than
  FMI 2.0's (fmi3SetTime in eventMode);
- an ME run under ASan/UBSan/LSan (native/fmi3/fmi3_check_host.c --me): time events, FMU state
  restored and deserialized (the same bits after), illegal calls, reset, free without terminate;
- ``mrcosim validate``'s Model Exchange check (reference-me) runs on the FMI 3.0 archives and passes.
"""
from __future__ import annotations

import math
import os
import subprocess
import zipfile
from ctypes import POINTER, byref, c_bool, c_double, c_int, c_size_t
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Model
from fmpy.fmi3 import FMU3Model, FMU3Slave
from fmpy.util import read_csv, read_ref_opt_file
from fmpy.validation import validate_fmu

from fmu_harness import SPECS, Instance, cases, logging_callbacks, random_inputs, resolve
from mrcosim import build
from mrcosim.exchange import compliance
from mrcosim.master.cosim import selector_choices
from mrcosim.spec import selector_code
# unzipped ((version, name) -> (model description, unzipped folder)) and sanitized_hosts: fixtures
from test_fmi3_native import SANITIZER_ENV, check_host_args, sanitized_hosts, unzipped  # noqa: F401
from test_native_fmus import road_csv  # noqa: F401 (a fixture used here)

NAMES = sorted(SPECS)
CASES = cases()
CASE_IDS = [f"{name}-{label}" for name, label, _ in CASES]
FMUSIM = Path(__file__).resolve().parents[1].parent / "shared" / "hosts" / "fmusim"
VERSIONS = ("2", "3")


# ------------------------------------------------------------------ one ME instance of either version

class ModelExchange:
    """One Model Exchange instance through fmpy's FMU2Model or FMU3Model, the calls named as in FMI 3.0;
    ``messages`` are what it logged (status, text)."""

    def __init__(self, version: str, md, directory, label: str):
        self.version, self.md = version, md
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.types = {v.name: {"Float64": "Real", "Int32": "Integer"}.get(v.type, v.type) for v in md.modelVariables}
        self.choices = selector_choices(md)
        self.inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        self.input_vrs = [self.vr[n] for n in self.inputs]
        self.output_vrs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
        self.nx, self.nz = len(md.derivatives), md.numberOfEventIndicators
        self.messages: list[tuple[int, str]] = []
        args = dict(guid=md.guid, unzipDirectory=directory, modelIdentifier=md.modelExchange.modelIdentifier,
                    instanceName=f"me{version}_{label}")
        if version == "2":
            self.fmu = FMU2Model(**args)
            self._callbacks = logging_callbacks()
            self.fmu.instantiate(callbacks=self._callbacks)
        else:
            self.fmu = FMU3Model(**args)
            self.fmu.instantiate(logMessage=self._log)
        self._x, self._dx, self._z = np.zeros(self.nx), np.zeros(self.nx), np.zeros(self.nz)

    def _log(self, env, status, category, message):
        self.messages.append((status, message.decode("utf-8", "replace")))

    def set(self, values: dict):
        for name, value in values.items():
            vr = [self.vr[name]]
            kind = self.types[name]
            if kind == "Integer" and isinstance(value, str) and name in self.choices:
                value = selector_code(name, self.choices[name], value)
            if self.version == "2":
                {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
                 "String": self.fmu.setString}[kind](vr, [value])
            else:
                {"Real": self.fmu.setFloat64, "Integer": self.fmu.setInt32,
                 "String": self.fmu.setString}[kind](vr, [value])

    def set_inputs(self, values):
        if self.inputs:
            (self.fmu.setReal if self.version == "2" else self.fmu.setFloat64)(self.input_vrs, list(values))

    def outputs(self) -> list[float]:
        return (self.fmu.getReal if self.version == "2" else self.fmu.getFloat64)(self.output_vrs)

    def initialize(self, params: dict, inputs=None):
        if self.version == "2":
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=0.0)
        self.set(params)
        if inputs is not None:
            self.set_inputs(inputs)
        self.fmu.exitInitializationMode()

    def update(self) -> tuple:
        """(discreteStatesNeedUpdate, terminateSimulation, nominalsChanged, valuesChanged, nextEventTimeDefined,
        nextEventTime)."""
        return self.fmu.newDiscreteStates() if self.version == "2" else self.fmu.updateDiscreteStates()

    def _pointer(self, array):
        return array.ctypes.data_as(POINTER(c_double))

    def states(self) -> np.ndarray:
        self.fmu.getContinuousStates(self._pointer(self._x), self.nx)
        return self._x.copy()

    def derivatives(self) -> np.ndarray:
        (self.fmu.getDerivatives if self.version == "2" else self.fmu.getContinuousStateDerivatives)(
            self._pointer(self._dx), self.nx)
        return self._dx.copy()

    def indicators(self) -> np.ndarray:
        self.fmu.getEventIndicators(self._pointer(self._z), self.nz)
        return self._z.copy()

    def nominals(self) -> np.ndarray:
        out = np.zeros(self.nx)
        self.fmu.getNominalsOfContinuousStates(self._pointer(out), self.nx)
        return out

    def set_states(self, x: np.ndarray):
        x = np.ascontiguousarray(x, dtype=float)
        self.fmu.setContinuousStates(self._pointer(x), self.nx)

    close = Instance.close   # terminate (whatever it answers), then free


def _iterate(inst: ModelExchange) -> list[float]:
    """The event iteration; the last event information as numbers."""
    for _ in range(100):
        info = inst.update()
        if not info[0]:
            return [float(v) for v in info]
    raise AssertionError("the event iteration did not converge in 100 rounds")


def _trajectory(inst: ModelExchange, params: dict, inputs: np.ndarray, steps: np.ndarray,
                kicks: np.ndarray) -> np.ndarray:
    """Euler steps of ``steps`` with the states kicked by ``kicks`` x nominal after each, every time event
    met exactly and handled; a row per step: t, states, derivatives, event indicators, outputs,
    completedIntegratorStep's results, 1 where an event was handled, the event information (zeros
    without an event)."""
    inst.initialize(params, inputs[0] if inst.inputs else None)
    info = _iterate(inst)
    rows = [[0.0] * (1 + 2 * inst.nx + inst.nz) + inst.outputs() + [0.0, 0.0, 1.0] + info]
    inst.fmu.enterContinuousTimeMode()
    nominals = inst.nominals()
    t, next_event = 0.0, info[5] if info[4] else math.inf
    for k, h in enumerate(steps):
        t_new = t + float(h)
        event = t_new >= next_event
        if event:
            t_new = next_event
        x = inst.states() + (t_new - t) * inst.derivatives() + kicks[k] * nominals
        inst.fmu.setTime(t_new)
        inst.set_states(x)
        inst.set_inputs(inputs[k])
        enter, terminate = inst.fmu.completedIntegratorStep()
        row = [t_new, *inst.states(), *inst.derivatives(), *inst.indicators(), *inst.outputs(),
               float(enter), float(terminate)]
        info = [0.0] * 7
        if event or enter:
            inst.fmu.enterEventMode()
            info = [1.0] + _iterate(inst)
            next_event = info[6] if info[5] else math.inf
            inst.fmu.enterContinuousTimeMode()
        rows.append(row + info)
        t = t_new
    return np.array(rows, dtype=float)


# ------------------------------------------------------------------ the archive

def _interface_element(fmu: Path, tag: str) -> dict:
    with zipfile.ZipFile(fmu) as zf:
        return dict(ElementTree.fromstring(zf.read("modelDescription.xml")).find(tag).attrib)


@pytest.mark.parametrize("name", NAMES)
def test_fmi3_archive_has_both_interfaces_as_fmi2(native_fmu_dir, native_fmi3_fmu_dir, unzipped, name):
    assert validate_fmu(str(native_fmi3_fmu_dir / f"{name}.fmu")) == []
    md3, _ = unzipped["3", name]
    assert md3.modelExchange is not None and md3.coSimulation is not None
    assert md3.modelExchange.modelIdentifier == md3.coSimulation.modelIdentifier == name
    me2 = _interface_element(native_fmu_dir / f"{name}.fmu", "ModelExchange")
    me3 = _interface_element(native_fmi3_fmu_dir / f"{name}.fmu", "ModelExchange")
    # the same capabilities in each version's words (FMI 2.0 says "not needed", FMI 3.0 "needs")
    assert me3 == {"modelIdentifier": name,
                   "needsCompletedIntegratorStep": {"true": "false", "false": "true"}[
                       me2["completedIntegratorStepNotNeeded"]],
                   "canGetAndSetFMUState": me2["canGetAndSetFMUstate"],
                   "canSerializeFMUState": me2["canSerializeFMUstate"]}
    assert me3["canGetAndSetFMUState"] == me3["canSerializeFMUState"] == "true"
    assert md3.numberOfEventIndicators == unzipped["2", name][0].numberOfEventIndicators == 0


@pytest.mark.parametrize("name", NAMES)
def test_fmi3_declares_the_fmi2_states_and_derivatives(unzipped, name):
    md2, _ = unzipped["2", name]
    md3, _ = unzipped["3", name]

    def states(md):
        return [(d.variable.name, d.variable.valueReference, d.variable.derivative.name,
                 d.variable.derivative.valueReference, d.variable.unit) for d in md.derivatives]

    assert states(md3) == states(md2)
    spec = SPECS[name]
    assert [s[0] for s in states(md3)] == [state.derivative_name for state in spec.me.states]
    assert [s[2] for s in states(md3)] == [state.name for state in spec.me.states]
    # every ME variable of the FMI 2.0 description is in the FMI 3.0 one, with the same value reference
    by_name3 = {v.name: v for v in md3.modelVariables}
    for v in md2.modelVariables:
        assert by_name3[v.name].valueReference == v.valueReference
        assert by_name3[v.name].causality == v.causality and by_name3[v.name].initial == v.initial
    time, = [v for v in md3.modelVariables if v.causality == "independent"]
    assert time.valueReference == len(md2.modelVariables) == len(spec.native_variables)
    initial2 = sorted(u.variable.name for u in md2.initialUnknowns)
    assert sorted(u.variable.name for u in md3.initialUnknowns) == initial2


@pytest.mark.parametrize("name", NAMES)
def test_fmi3_counts_and_nominals_are_fmi2s(unzipped, name):
    spec = SPECS[name]
    got = {}
    for version in VERSIONS:
        md, directory = unzipped[version, name]
        inst = ModelExchange(version, md, directory, "count")
        try:
            inst.initialize({})
            got[version] = inst.nominals().tolist()
            if version == "3":
                assert inst.fmu.getNumberOfContinuousStates() == len(spec.me.states)
                assert inst.fmu.getNumberOfEventIndicators() == 0
        finally:
            inst.close()
    assert got["3"] == got["2"] == [state.nominal for state in spec.me.states]


# ------------------------------------------------------------------ parity with FMI 2.0 ME

@pytest.mark.parametrize("name,label,params", CASES, ids=CASE_IDS)
def test_fmi3_me_equals_fmi2_me_along_a_trajectory(unzipped, road_csv, name, label, params):
    params = resolve(params, road_csv)
    results = {}
    for version in VERSIONS:
        md, directory = unzipped[version, name]
        inst = ModelExchange(version, md, directory, "traj")
        try:
            inputs, steps = random_inputs(inst.inputs, 400, seed=7)
            kicks = np.random.default_rng(11).normal(0.0, 1e-3, (len(steps), inst.nx))
            # 0.125-0.5 ms Euler steps where there are states; without states 2-8 ms, so that the run
            # (about 2 s) reaches the bump's corners (0.72 s) and the Actuator's first level change (1.5 s)
            scale = 0.25 if inst.nx else 4.0
            results[version] = _trajectory(inst, params, inputs, steps * scale, kicks)
        finally:
            inst.close()
    events = int(np.count_nonzero(results["2"][1:, -7]))   # rows where an event was handled
    same = results["3"].shape == results["2"].shape and results["3"].tobytes() == results["2"].tobytes()
    print(f"PARITY fmi3-me trajectory {name} {label}: {len(results['2']) - 1} steps, {events} time events, "
          f"bit-identical {same}")
    assert np.isfinite(results["2"]).all()
    assert same


def _me_simulation(path: Path, name: str, params: dict, solver: str = "Euler", stop: float = 1.0):
    """fmpy's simulate_fmu through Model Exchange over the cross-check experiment (its inputs, its output
    interval), to ``stop`` s at most: Euler at 0.2 ms or CVode at rtol 1e-6."""
    exp_dir = build.FMUS_DIR / name
    opts = read_ref_opt_file(str(exp_dir / f"{name}_ref.opt"))
    in_csv = exp_dir / f"{name}_in.csv"
    return simulate_fmu(str(path), fmi_type="ModelExchange", solver=solver,
                        **({"step_size": 2e-4} if solver == "Euler" else {"relative_tolerance": 1e-6}),
                        output_interval=opts["StepSize"], start_time=opts["StartTime"],
                        stop_time=min(opts["StopTime"], stop),
                        input=read_csv(str(in_csv)) if in_csv.is_file() else None,
                        start_values=compliance.with_codes(read_model_description(str(path)), params))


def _assert_same_columns(fmi2, fmi3):
    assert fmi3.dtype.names == fmi2.dtype.names and len(fmi3) == len(fmi2) > 100
    different = [n for n in fmi2.dtype.names if fmi3[n].tobytes() != fmi2[n].tobytes()]
    assert different == []


@pytest.mark.parametrize("name,label,params", CASES, ids=CASE_IDS)
def test_fmi3_me_euler_simulation_equals_fmi2s(native_fmu_dir, native_fmi3_fmu_dir, road_csv, name, label, params):
    params = resolve(params, road_csv)
    _assert_same_columns(_me_simulation(native_fmu_dir / f"{name}.fmu", name, params),
                         _me_simulation(native_fmi3_fmu_dir / f"{name}.fmu", name, params))


@pytest.mark.parametrize("name", NAMES)
def test_fmi3_me_cvode_simulation_equals_fmi2s(native_fmu_dir, native_fmi3_fmu_dir, name):
    _assert_same_columns(_me_simulation(native_fmu_dir / f"{name}.fmu", name, {}, "CVode", 2.0),
                         _me_simulation(native_fmi3_fmu_dir / f"{name}.fmu", name, {}, "CVode", 2.0))


@pytest.mark.skipif(not FMUSIM.is_file(), reason=f"fmusim not found at {FMUSIM} (../shared/hosts absent)")
@pytest.mark.parametrize("solver", ["euler", "cvode"])
@pytest.mark.parametrize("name", NAMES)
def test_fmusim_me_gives_the_same_file_for_both_versions(native_fmu_dir, native_fmi3_fmu_dir, tmp_path, name,
                                                         solver):
    exp_dir = build.FMUS_DIR / name
    opts = dict(line.split(",") for line in (exp_dir / f"{name}_ref.opt").read_text().split())
    outputs = {}
    for version, folder in (("2", native_fmu_dir), ("3", native_fmi3_fmu_dir)):
        out = tmp_path / f"fmi{version}.csv"
        cmd = [str(FMUSIM), "--interface-type", "me", "--solver", solver, "--start-time", opts["StartTime"],
               "--stop-time", opts["StopTime"], "--output-interval", opts["StepSize"], "--output-file", str(out)]
        if (exp_dir / f"{name}_in.csv").is_file():
            cmd += ["--input-file", str(exp_dir / f"{name}_in.csv")]
        done = subprocess.run([*cmd, str(folder / f"{name}.fmu")], capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-2000:]
        outputs[version] = out.read_bytes()
    assert outputs["3"].count(b"\n") > 100
    assert outputs["3"] == outputs["2"]


# ------------------------------------------------------------------ the state machine

def _raw(inst: ModelExchange, function: str, *args) -> int:
    """Call an fmi3 function of the binary directly (fmpy binds no fmi3DoStep for a Model Exchange
    instance, and never passes a null pointer); its status."""
    fn = getattr(inst.fmu.dll, function)
    fn.restype = c_int
    return fn(inst.fmu.component, *args)


def _in_event_mode(inst):
    inst.initialize({})


def _in_continuous_time_mode(inst):
    inst.initialize({})
    _iterate(inst)
    inst.fmu.enterContinuousTimeMode()


def _instantiated(inst):
    pass


def _initialization_mode(inst):
    inst.fmu.enterInitializationMode(startTime=0.0)


_BUFFER = np.zeros(8)
P = _BUFFER.ctypes.data_as(POINTER(c_double))   # room for any FMU's states here
# (id, FMU, state it starts from, the call, what its message says); each call must return fmi3Error
ILLEGAL = [
    ("set-states-in-event-mode", "Vehicle", _in_event_mode,
     lambda i: i.fmu.setContinuousStates(P, 4), "fmi3SetContinuousStates: illegal call sequence: not allowed in "
                                                "state eventMode (allowed in: continuousTimeMode)"),
    ("set-time-in-event-mode (FMI 2.0 allows it)", "Vehicle", _in_event_mode,
     lambda i: i.fmu.setTime(0.5), "fmi3SetTime: illegal call sequence: not allowed in state eventMode"),
    ("enter-continuous-time-mode-when-instantiated", "Vehicle", _instantiated,
     lambda i: i.fmu.enterContinuousTimeMode(), "fmi3EnterContinuousTimeMode: illegal call sequence: not allowed "
                                                "in state instantiated"),
    ("update-discrete-states-in-continuous-time-mode", "Controller", _in_continuous_time_mode,
     lambda i: i.fmu.updateDiscreteStates(), "fmi3UpdateDiscreteStates: illegal call sequence: not allowed in "
                                             "state continuousTimeMode (allowed in: eventMode)"),
    ("enter-event-mode-in-event-mode", "Controller", _in_event_mode,
     lambda i: i.fmu.enterEventMode(), "fmi3EnterEventMode: illegal call sequence: not allowed in state eventMode"),
    ("completed-integrator-step-in-event-mode", "Vehicle", _in_event_mode,
     lambda i: i.fmu.completedIntegratorStep(), "fmi3CompletedIntegratorStep: illegal call sequence"),
    ("nominals-when-instantiated (FMI 2.0 allows it)", "Vehicle", _instantiated,
     lambda i: i.fmu.getNominalsOfContinuousStates(P, 4), "fmi3GetNominalsOfContinuousStates: illegal call "
                                                          "sequence: not allowed in state instantiated"),
    ("states-in-initialization-mode (not set up)", "Vehicle", _initialization_mode,
     lambda i: i.fmu.getContinuousStates(P, 4), "fmi3GetContinuousStates: the continuous states and derivatives "
                                                "exist from fmi3ExitInitializationMode on"),
    ("wrong-number-of-states", "Vehicle", _in_continuous_time_mode,
     lambda i: i.fmu.setContinuousStates(P, 3), "fmi3SetContinuousStates: nx = 3, but this FMU has 4"),
    ("non-finite-state", "Vehicle", _in_continuous_time_mode,
     lambda i: i.fmu.setContinuousStates(np.array([0.0, math.nan, 0.0, 0.0]).ctypes.data_as(POINTER(c_double)), 4),
     "fmi3SetContinuousStates: state 'body_velocity' set to nan"),
    ("do-step-on-model-exchange", "Damper", _in_event_mode,
     lambda i: _raw(i, "fmi3DoStep", c_double(0.0), c_double(1e-3), c_bool(True), byref(c_bool()), byref(c_bool()),
                    byref(c_bool()), byref(c_double())),
     "fmi3DoStep: illegal call: not a function of Model Exchange"),
    ("update-discrete-states-null-pointer", "Controller", _in_event_mode,
     lambda i: _raw(i, "fmi3UpdateDiscreteStates", byref(c_bool()), byref(c_bool()), byref(c_bool()),
                    byref(c_bool()), byref(c_bool()), None),
     "fmi3UpdateDiscreteStates: a null pointer for nextEventTime"),
    ("count-null-pointer", "Damper", _instantiated,
     lambda i: _raw(i, "fmi3GetNumberOfContinuousStates", None), "fmi3GetNumberOfContinuousStates: a null pointer"),
]


@pytest.mark.parametrize("name,setup,call,message", [p[1:] for p in ILLEGAL], ids=[p[0] for p in ILLEGAL])
def test_fmi3_me_refuses_an_illegal_call(unzipped, name, setup, call, message):
    md, directory = unzipped["3", name]
    inst = ModelExchange("3", md, directory, "illegal")
    try:
        setup(inst)
        try:
            status = call(inst)
        except Exception as exc:   # fmpy raises on fmi3Error
            status = getattr(exc, "status", exc)
        assert status == 3, status
        errors = [text for s, text in inst.messages if s >= 3]
        assert any(message in e for e in errors), errors
        assert not any("fmi2" in e for e in errors), errors
        inst.fmu.reset()   # the error state allows fmi3Reset; the instance runs again
        _in_continuous_time_mode(inst)
        assert np.isfinite(inst.derivatives()).all()
    finally:
        inst.close()


@pytest.mark.parametrize("call", ["getNumberOfContinuousStates", "getNumberOfEventIndicators",
                                  "enterContinuousTimeMode", "updateDiscreteStates", "enterEventMode"])
def test_a_co_simulation_instance_refuses_model_exchange_calls(unzipped, call):
    md, directory = unzipped["3", "Vehicle"]
    messages = []
    slave = FMU3Slave(guid=md.guid, unzipDirectory=directory, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="cs")
    slave.instantiate(logMessage=lambda env, status, cat, msg: messages.append(msg.decode()))
    try:
        slave.enterInitializationMode(startTime=0.0)
        slave.exitInitializationMode()
        fn = getattr(slave.dll, "fmi3" + call[0].upper() + call[1:])
        if call.startswith("getNumber"):
            status = fn(slave.component, byref(c_size_t()))
        elif call == "updateDiscreteStates":
            status = fn(slave.component, *(byref(c_bool()) for _ in range(5)), byref(c_double()))
        else:
            status = fn(slave.component)
        assert status == 3
        assert any("instantiated by fmi3InstantiateCoSimulation" in m or "no event mode in co-simulation" in m
                   for m in messages), messages
    finally:
        slave.freeInstance()


def test_co_simulation_with_event_mode_is_refused(unzipped):
    md, directory = unzipped["3", "Actuator"]
    messages = []
    slave = FMU3Slave(guid=md.guid, unzipDirectory=directory, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="event")
    with pytest.raises(Exception, match="Failed to instantiate"):
        slave.instantiate(eventModeUsed=True, logMessage=lambda env, status, cat, msg: messages.append(msg.decode()))
    assert any("eventModeUsed is true, but this FMU has no event mode" in m for m in messages), messages


@pytest.mark.parametrize("name", ["Vehicle", "Controller"])
def test_a_co_simulation_state_is_refused_by_a_model_exchange_instance(unzipped, name):
    md, directory = unzipped["3", name]
    slave = FMU3Slave(guid=md.guid, unzipDirectory=directory, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="cs_state")
    slave.instantiate(logMessage=lambda *args: None)
    try:
        slave.enterInitializationMode(startTime=0.0)
        slave.exitInitializationMode()
        slave.doStep(0.0, 1e-3)
        state = slave.getFMUState()
        blob = slave.serializeFMUState(state)
        slave.freeFMUState(state)
    finally:
        slave.terminate()
        slave.freeInstance()
    inst = ModelExchange("3", md, directory, "me_state")
    try:
        _in_continuous_time_mode(inst)
        with pytest.raises(Exception):
            inst.fmu.setFMUState(inst.fmu.deserializeFMUState(blob))
        errors = [text for s, text in inst.messages if s >= 3]
        assert any("fmi3SetFMUState: the state was saved in state stepComplete, which a Model Exchange instance "
                   "has not" in e for e in errors), errors
        assert not any("fmi2" in e for e in errors), errors
    finally:
        inst.close()


# ------------------------------------------------------------------ sanitizers

# In the default run (about 7 s each): internal states with the lag (Damper) and time events with the
# two-step sample (Controller); the rest, the Vehicle's output states and the Road's corners among them,
# slow-marked.
DEFAULT_SANITIZED = {("Damper", "bouc_wen+lag"), ("Controller", "fuzzy")}
VARIANT_CASES = [pytest.param(n, label, p, id=f"{n}-{label}",
                              marks=() if (n, label) in DEFAULT_SANITIZED else pytest.mark.slow)
                 for n, label, p in CASES if not label.startswith("set:")]


@pytest.mark.parametrize("name,label,params", VARIANT_CASES)
def test_fmi3_me_under_sanitizers(sanitized_hosts, unzipped, road_csv, name, label, params):
    md, _ = unzipped["3", name]
    args = ["--me", *check_host_args(md, name, resolve(params, road_csv))]
    done = subprocess.run([str(sanitized_hosts(name)), *args], capture_output=True, text=True, timeout=300,
                          env={**os.environ, **SANITIZER_ENV})
    findings = [w for w in ("AddressSanitizer", "LeakSanitizer", "runtime error:", "FAIL") if w in done.stderr]
    assert done.returncode == 0 and findings == [], done.stderr[-3000:]
    for refused in ("fmi3EnterContinuousTimeMode: illegal call sequence", "fmi3DoStep: illegal call",
                    "fmi3SetTime: time must be finite", "fmi3GetNumberOfContinuousStates: illegal call"):
        assert refused in done.stderr, refused


# ------------------------------------------------------------------ mrcosim validate

@pytest.mark.parametrize("name", NAMES)
def test_validate_runs_its_model_exchange_check_on_fmi3(native_fmi3_fmu_dir, tmp_path, name):
    report = compliance.run_suite([native_fmi3_fmu_dir / f"{name}.fmu"], tree=tmp_path / "tree").fmus[0]
    check = report.check("reference-me")
    assert not check.skipped and check.ok, check.detail
    assert check.detail.startswith("fmpy (ME) reproduces the FMU's extra/org.fmi-standard.fmi-ls-ref/")
    print(f"VALIDATE fmi3 {name} reference-me: {check.detail}")
    assert report.ok, [(c.name, c.detail) for c in report.checks if not c.ok]
