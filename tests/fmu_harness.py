"""Drive one FMU instance of either flavour through fmpy in this process (tests of the native flavour).

``Instance`` wraps fmpy's FMU2Slave with a logger that records every message per instance name
(fmpy's logger proxy keeps one Python logger per process, so messages are routed by the
instance name the FMU passes). ``cases()`` lists every FMU x variant (parameter sets included)
as (fmu, label, parameters); ``random_inputs`` gives seeded input sequences per FMU.
"""
from __future__ import annotations

import math
from ctypes import byref

import numpy as np
from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, free)
from fmpy.logging import addLoggerProxy

from mrcosim.build import all_specs
from mrcosim.master.cosim import selector_choices
from mrcosim.spec import selector_code
from mrcosim.physics.params import available_sets, load_parameter_set

SPECS = all_specs()
CSV_PLACEHOLDER = "<csv>"   # replaced by the path of a road CSV file written by the test

# fmpy's logger proxy (fmpy.logging.addLoggerProxy), which formats the variadic message, keeps ONE
# static Python logger per process: the last one registered receives the messages of every instance.
# So all instances of every test module share this one callback, kept alive for the whole session, and
# messages are routed by the instance name the FMU passes with each message.
_LOG: list[tuple[str, int, str, str]] = []   # (instance name, status, category, message)


def _log(env, instance, status, category, message):
    _LOG.append((instance.decode("utf-8", "replace") if instance else "", status,
                 category.decode("utf-8", "replace") if category else "",
                 message.decode("utf-8", "replace") if message else ""))


_LOGGER = fmi2CallbackLoggerTYPE(_log)
_COUNT = iter(range(10_000_000))


def logging_callbacks() -> fmi2CallbackFunctions:
    """Host callbacks with the process's one logger (_LOGGER) and calloc/free; keep them alive with the FMU."""
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _LOGGER
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(byref(callbacks))
    return callbacks


class Instance:
    """One FMU instance; ``messages`` are the (status, text) pairs it logged."""

    def __init__(self, md, directory, label: str = "t", logging_on: bool = False):
        self.md = md
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.types = {v.name: v.type for v in md.modelVariables}
        self.choices = selector_choices(md)   # a selector is set by its name, as the master does
        self.inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        self.outputs = [v.name for v in md.modelVariables if v.causality == "output"]
        self.input_vrs = [self.vr[n] for n in self.inputs]
        self.output_vrs = [self.vr[n] for n in self.outputs]
        self.instance_name = f"{label}_{next(_COUNT)}"
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=directory,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=self.instance_name)
        self._callbacks = logging_callbacks()
        self.fmu.instantiate(callbacks=self._callbacks, loggingOn=logging_on)

    @property
    def messages(self) -> list[tuple[int, str]]:
        return [(status, text) for who, status, _, text in _LOG if who == self.instance_name]

    def errors(self) -> list[str]:
        return [text for status, text in self.messages if status >= 3]

    def set(self, values: dict):
        for name, value in values.items():
            kind = self.types[name]
            if kind == "Real":
                self.fmu.setReal([self.vr[name]], [float(value)])
            elif kind == "Integer":
                if isinstance(value, str) and name in self.choices:
                    value = selector_code(name, self.choices[name], value)
                self.fmu.setInteger([self.vr[name]], [int(value)])
            else:
                self.fmu.setString([self.vr[name]], [str(value)])

    def initialize(self, params: dict, inputs=None, start_time: float = 0.0):
        self.fmu.setupExperiment(startTime=start_time)
        self.fmu.enterInitializationMode()
        self.set(params)
        if inputs is not None and self.inputs:
            self.fmu.setReal(self.input_vrs, list(inputs))
        self.fmu.exitInitializationMode()

    def read(self) -> list[float]:
        return self.fmu.getReal(self.output_vrs)

    def close(self):
        try:
            self.fmu.terminate()
        except Exception:
            pass
        self.fmu.freeInstance()


def run_sequence(inst: Instance, inputs: np.ndarray, steps: np.ndarray, t0: float = 0.0) -> np.ndarray:
    """Set inputs[k], read the outputs (direct feedthrough), step by steps[k], read again; rows of
    [outputs after set, outputs after step] per step."""
    rows = []
    t = t0
    for k in range(len(steps)):
        if inst.inputs:
            inst.fmu.setReal(inst.input_vrs, list(inputs[k]))
        before = inst.read()
        inst.fmu.doStep(t, float(steps[k]))
        t += float(steps[k])
        rows.append(before + inst.read())
    return np.array(rows, dtype=float)


# ------------------------------------------------------------------ cases: FMU x variant

def cases() -> list[tuple[str, str, dict]]:
    """(fmu, label, parameters) for every variant at its defaults, every parameter set under models/,
    and the current lag on the stateful damper variants."""
    out = []
    for name, spec in SPECS.items():
        labels = set()
        if spec.variant_key:
            for variant in spec.variants:
                params = {spec.variant_key: variant}
                if name == "Road" and variant == "csv":
                    params["csv.file"] = CSV_PLACEHOLDER
                out.append((name, variant, params))
                labels.add(variant)
        else:
            out.append((name, "default", {}))
        for set_name in available_sets(spec.kind):
            pset = load_parameter_set(set_name)
            params = dict(pset.values)
            if spec.variant_key and pset.variant in spec.variants:
                params[spec.variant_key] = pset.variant
            known = {v.name for v in spec.variables}
            out.append((name, f"set:{set_name}", {k: v for k, v in params.items() if k in known}))
        if name == "Damper":
            for variant in ("tanh", "bouc_wen"):
                out.append((name, f"{variant}+lag", {"variant": variant, "lag.time_constant": 0.01}))
    return out


def resolve(params: dict, csv_path) -> dict:
    return {k: (str(csv_path) if v == CSV_PLACEHOLDER else v) for k, v in params.items()}


# Ranges of the randomized inputs (SI): wide enough to reach every branch (the Damper's current
# beyond its clamp, both signs of every velocity), narrow enough to stay physical.
INPUT_RANGES = {
    "road_height": (-0.05, 0.05), "road_velocity": (-0.5, 0.5), "damper_force": (-3000.0, 3000.0),
    "damper_force_velocity_gradient": (0.0, 4000.0),
    "suspension_deflection": (-0.03, 0.03), "suspension_velocity": (-0.8, 0.8), "current": (-0.1, 0.5),
    "body_acceleration": (-5.0, 5.0), "body_velocity": (-0.6, 0.6), "wheel_velocity": (-1.0, 1.0),
}


def random_inputs(input_names, n_steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(inputs n_steps x n_inputs, step sizes): a smoothed random walk inside INPUT_RANGES (a
    new target every 20 steps, interpolated), step sizes 0.5..2 ms (variable steps)."""
    rng = np.random.default_rng(seed)
    n_knots = n_steps // 20 + 2
    columns = []
    for name in input_names:
        lo, hi = INPUT_RANGES[name]
        knots = rng.uniform(lo, hi, n_knots)
        columns.append(np.interp(np.arange(n_steps) / 20.0, np.arange(n_knots), knots))
    inputs = np.array(columns).T if columns else np.zeros((n_steps, 0))
    steps = rng.uniform(0.5e-3, 2e-3, n_steps)
    return inputs, steps


def scaled_error(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| over a column divided by max |b| of that column (absolute if b is all zero), worst column."""
    worst = 0.0
    for j in range(b.shape[1]):
        scale = float(np.max(np.abs(b[:, j]), initial=0.0))
        err = float(np.max(np.abs(a[:, j] - b[:, j]), initial=0.0))
        worst = max(worst, err / scale if scale > 0 else err)
    return worst


def finite(values) -> bool:
    return all(math.isfinite(v) for v in values)


# ------------------------------------------------------------------ FMI 3.0 co-simulation

class _FMI3Calls:
    """The FMI 2.0 calls run_sequence and the tests make, on fmpy's FMU3Slave (FMI 3.0 names)."""

    def __init__(self, slave):
        self.slave = slave
        self._start = 0.0

    def setReal(self, vr, values):
        self.slave.setFloat64(vr, values)

    def getReal(self, vr):
        return self.slave.getFloat64(vr)

    def setInteger(self, vr, values):
        self.slave.setInt32(vr, values)

    def setString(self, vr, values):
        self.slave.setString(vr, values)

    def setupExperiment(self, startTime=0.0):
        self._start = startTime

    def enterInitializationMode(self):
        self.slave.enterInitializationMode(startTime=self._start)

    def exitInitializationMode(self):
        self.slave.exitInitializationMode()

    def doStep(self, t, h):
        self.slave.doStep(t, h)

    def terminate(self):
        self.slave.terminate()

    def freeInstance(self):
        self.slave.freeInstance()


class Instance3(Instance):
    """One FMI 3.0 co-simulation instance through fmpy's FMU3Slave, with Instance's interface;
    ``messages`` are what its logMessage callback received (FMI 3.0 has no instance name in it)."""

    def __init__(self, md, directory, label: str = "t", logging_on: bool = False):
        from fmpy.fmi3 import FMU3Slave
        self.md = md
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.types = {v.name: {"Float64": "Real", "Int32": "Integer"}.get(v.type, v.type) for v in md.modelVariables}
        self.choices = selector_choices(md)
        self.inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        self.outputs = [v.name for v in md.modelVariables if v.causality == "output"]
        self.input_vrs = [self.vr[n] for n in self.inputs]
        self.output_vrs = [self.vr[n] for n in self.outputs]
        self.instance_name = f"{label}_{next(_COUNT)}"
        self._messages: list[tuple[int, str]] = []
        self.slave = FMU3Slave(guid=md.guid, unzipDirectory=directory,
                               modelIdentifier=md.coSimulation.modelIdentifier, instanceName=self.instance_name)
        self.slave.instantiate(loggingOn=logging_on, logMessage=self._log)
        self.fmu = _FMI3Calls(self.slave)

    def _log(self, env, status, category, message):
        self._messages.append((status, message.decode("utf-8", "replace") if message else ""))

    @property
    def messages(self) -> list[tuple[int, str]]:
        return list(self._messages)
