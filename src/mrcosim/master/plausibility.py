"""Divergence detection: the plausibility bounds declared with the ports, checked while a run goes.

A co-simulation that is numerically unstable does not always blow up to
NaN: the bump road with the passive 0.3 A damper, jacobi-transfer at 10 ms,
settles in an oscillation of 132 m/s2 RMS (peak 411) where the right answer
is 3.14, and would pass as a result. ``mrcosim.spec`` declares, per output
port, a bound on |value| no physical run reaches (``Plausible``, scaled by the
component's parameters); this module checks the bounds of every FMU of the
project in the system (found by the FMU's file name, as ``run`` does) and
stops the run with a ``DivergenceError``::

    diverged at t = 1.23 s: Vehicle.body_acceleration = 411 m/s2 beyond 98.1 m/s2 (10 g0); try a smaller step

Hook: ``PlausibleRecorder`` wraps the run's ``Recorder`` (``run.prepare``
builds every recorder through ``checked_recorder``), so the master loop
needs no change: the check happens where the recorder observes, at its
output interval, reading the recorded values when the recorder records the
signal and the FMU otherwise (one getReal per component). A DivergenceError
is a CoSimulationError: the run stops like a failed FMU call, keeps what was
recorded up to there, and ``converge`` reports the setting as diverged.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from ..build import all_specs
from .cosim import CoSimulation, CoSimulationError, Recorder


class DivergenceError(CoSimulationError):
    """A signal left its plausibility bound: the coupling diverged numerically."""


@dataclass(frozen=True)
class Bound:
    component: str
    variable: str
    limit: float    # bound on |value|, in the port's unit
    unit: str
    reason: str


def _parameter_values(cosim: CoSimulation, component: str) -> dict:
    """The component's parameters as the FMU runs them: the run's values over the FMU's start values."""
    slave = cosim.slaves[component]
    values = {}
    for v in slave.md.modelVariables:
        if v.causality != "parameter" or v.start is None:
            continue
        values[v.name] = v.start if v.type == "String" else float(v.start)
    values.update(cosim.parameters.get(component, {}))
    return values


def bounds(cosim: CoSimulation) -> list[Bound]:
    """Every declared bound of the system's project FMUs, evaluated for this run's parameters."""
    specs = all_specs()
    out = []
    for name, slave in cosim.slaves.items():
        spec = specs.get(Path(slave.path).stem)
        if spec is None:
            continue   # a third-party FMU declares no bounds
        declared = [v for v in spec.ports if v.causality == "output" and v.plausible is not None]
        if not declared:
            continue
        params = _parameter_values(cosim, name)
        for var in declared:
            try:
                limit = float(var.plausible.bound(params))
            except (KeyError, TypeError, ValueError, ZeroDivisionError):
                continue   # a parameter the bound needs is missing or invalid: the FMU refuses it itself
            if math.isfinite(limit) and limit > 0.0:
                out.append(Bound(name, var.name, limit, var.unit or "", var.plausible.reason))
    return out


class PlausibleRecorder:
    """A Recorder that also checks the plausibility bounds each time it observes (module docstring)."""

    def __init__(self, recorder: Recorder):
        self.recorder = recorder
        self.bounds: list[Bound] = []
        self._from_row: list[tuple[int, Bound]] = []            # bound checked on the recorded value
        self._to_read: list[tuple[str, list[str], list[Bound]]] = []

    def __getattr__(self, name):   # every other attribute is the recorder's (time, rows, every, ...)
        return getattr(self.recorder, name)

    def bind(self, cosim: CoSimulation):
        self.recorder.bind(cosim)
        self.bounds = bounds(cosim)
        column = {f"{c}.{v}": j for j, (c, v) in enumerate(self.recorder.variables)}
        self._from_row, unread = [], {}
        for b in self.bounds:
            j = column.get(f"{b.component}.{b.variable}")
            if j is not None:
                self._from_row.append((j, b))
            else:
                unread.setdefault(b.component, []).append(b)
        self._to_read = [(c, [b.variable for b in bs], bs) for c, bs in unread.items()]

    def observe(self, cosim: CoSimulation):
        recorded = len(self.recorder.rows)
        self.recorder.observe(cosim)
        if len(self.recorder.rows) == recorded:
            return   # not an output point
        row = self.recorder.rows[-1]
        for j, b in self._from_row:
            _check(b, row[j], cosim.time)
        for comp, names, bs in self._to_read:
            for b, value in zip(bs, cosim.get(comp, names)):
                _check(b, value, cosim.time)

    def columns(self):
        return self.recorder.columns()


def _check(b: Bound, value: float, time: float) -> None:
    if not abs(value) <= b.limit:   # NaN fails too
        raise DivergenceError(f"diverged at t = {time:.6g} s: {b.component}.{b.variable} = {value:.4g} {b.unit} "
                              f"beyond {b.limit:.4g} {b.unit} ({b.reason}); try a smaller step",
                              b.component, time)


def checked_recorder(recorder: Recorder) -> PlausibleRecorder:
    """The recorder of a run, with the plausibility bounds checked where it observes."""
    return PlausibleRecorder(recorder)
