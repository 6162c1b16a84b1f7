"""Model Exchange FMUs of a system, integrated by the master with one solver over all their states.

The ME FMUs of a system form one ``MeSystem`` (OMSimulator's "ME system"): one state vector, the
concatenation of every member's continuous states; one right-hand side, evaluated as

1. every member: setTime(t), setContinuousStates(its part of x);
2. the connections between members (``transfers``), in dependency order (``transfer_order``: a
   connection goes after every connection into an input its source output depends on, from the
   ModelStructure): getReal of the source output, setReal of the destination input;
3. every member: getDerivatives (FMI 3.0: getContinuousStateDerivatives) into its part of dx.

Inputs that come from co-simulation FMUs are set by the master at the communication points and held
between them (a zero-order hold, as a co-simulation FMU holds its inputs through a doStep); setting one
re-resolves the connections (``MeSystem.inputs_changed``), so that every output the master reads is
consistent at the communication point.

Call order of ``advance(t, h)`` (the doStep of any member; the others' doSteps at the same t are then
no-ops, so the system steps once per communication step, at the place of its first member):

    while time < t + h:
        t_end = min(t + h, the earliest nextEventTime of the members)
        integrate from time towards t_end (solver below); stop early at a state event (a change of
        sign of an event indicator, located by bisection on the solver's step) or when a member's
        completedIntegratorStep asks for an event
        at an event (time, state or step): every member enterEventMode; repeat {every member
        newDiscreteStates (FMI 3.0 updateDiscreteStates); resolve the connections} until no member
        needs more and no connected input changed; every member enterContinuousTimeMode; read the
        states again (an event may reset them) and the next event times

An event exactly at t + h is handled before advance returns, so what the master reads at the
communication point is the right limit, as fmpy.simulate_fmu records. Initialization: the master
sets parameters, enters initialization mode of every member, ``resolve()``, exits initialization
mode; ``start(t0)`` then runs the first event iteration and enters continuous-time mode.

Solvers (``MeSolver``):

- ``rk4``: classical Runge-Kutta, fixed step = communication step / ``substeps`` (shortened to land on
  every time event and on the communication points). Default: the quarter car's right-hand side is
  smooth between events (tanh damper, linear vehicle) and its inputs are piecewise constant per
  communication step, so a fixed-step 4th-order method at the communication grid is accurate to
  ~1e-9 and, more to the point, an exact, deterministic oracle: same inputs, same bytes, and its error
  shrinks by 16x per halving of the step (tests/test_me_loop.py measures it).
- ``euler``: explicit Euler at the same sub-steps: the simplest oracle, first order.
- ``cvode``: SUNDIALS CVODE (BDF, fmpy.sundials, the solver of fmpy.simulate_fmu), variable step with
  ``tolerance`` (relative; absolute = tolerance x nominal), root finding on the event indicators; at most
  one communication step per call. For stiff members or where a tolerance, not a step, is wanted.

This module knows only the member protocol (``MeMember``) that ``cosim.Fmi2MeInstance`` and
``cosim.Fmi3MeInstance`` implement; it imports nothing of the master.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np

METHODS = ("rk4", "euler", "cvode")
MAX_EVENT_ITERATIONS = 100
_BISECTIONS = 60   # halves the step 60 times: to the last bits of a double for any step below 1 s


class MeError(RuntimeError):
    """The ME system cannot go on: the message names the FMU, the call and the time."""

    def __init__(self, message: str, component: str | None = None, time: float | None = None):
        super().__init__(message)
        self.component = component
        self.time = time


@dataclass(frozen=True)
class MeSolver:
    """How the master integrates its ME FMUs (scenario keys experiment.me_solver, me_substeps,
    me_tolerance)."""
    method: str = "rk4"
    substeps: int = 1          # rk4/euler: sub-steps per communication step
    tolerance: float = 1e-8    # cvode: relative tolerance

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"ME solver must be one of {', '.join(METHODS)}, got {self.method!r}")
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, int) or self.substeps < 1:
            raise ValueError(f"ME sub-steps must be an integer >= 1, got {self.substeps!r}")
        if not (isinstance(self.tolerance, (int, float)) and 0 < self.tolerance < 1):
            raise ValueError(f"ME tolerance must be a number in (0, 1), got {self.tolerance!r}")


class MeMember(Protocol):
    """What the ME system needs of one FMU instance (cosim.Fmi2MeInstance / Fmi3MeInstance).
    Every call raises on a status above warning, with the FMU's log (``MeError``)."""
    name: str
    nx: int
    nz: int

    def set_time(self, t: float) -> None: ...
    def set_states(self, x: np.ndarray) -> None: ...
    def get_states(self, x: np.ndarray) -> None: ...
    def get_nominals(self, x: np.ndarray) -> None: ...
    def get_derivatives(self, dx: np.ndarray) -> None: ...
    def get_event_indicators(self, z: np.ndarray) -> None: ...
    def enter_event_mode(self) -> None: ...
    def update_discrete_states(self) -> tuple[bool, bool, bool, float | None]: ...
    def enter_continuous_time_mode(self) -> None: ...
    def completed_integrator_step(self) -> tuple[bool, bool]: ...
    def transfer_reader(self, vrs: list[int]) -> tuple: ...   # (ctypes values, read()): getReal of vrs
    def transfer_writer(self, vrs: list[int]) -> tuple: ...   # (ctypes values, write()): setReal of vrs


@dataclass(frozen=True)
class Transfer:
    """One connection between two ME FMUs: dest.input <- source.output * factor + offset."""
    source: str
    output_vr: int
    output: str
    dest: str
    input_vr: int
    input: str
    factor: float = 1.0
    offset: float = 0.0


def transfer_order(transfers: list[Transfer], depends: dict[str, dict[int, set[int]]]) -> list[Transfer]:
    """The connections in an order in which every source output is read after every input it depends
    on (``depends``: FMU -> output vr -> input vrs, from ModelStructure) was set. ValueError naming the
    variables of an algebraic loop (which an ME system would have to solve; this one does not)."""
    n = len(transfers)
    after = {i: set() for i in range(n)}    # i must come after each j in after[i]
    for i, t in enumerate(transfers):
        needs = depends.get(t.source, {}).get(t.output_vr, set())
        for j, u in enumerate(transfers):
            if u.dest == t.source and u.input_vr in needs:
                after[i].add(j)
    order, done = [], set()
    while len(order) < n:
        ready = [i for i in range(n) if i not in done and after[i] <= done]
        if not ready:
            loop = [f"{transfers[i].dest}.{transfers[i].input} <- {transfers[i].source}.{transfers[i].output}"
                    for i in range(n) if i not in done]
            raise ValueError("algebraic loop between Model Exchange FMUs (every connection feeds through): "
                             + ", ".join(loop) + "; run one of them as co-simulation")
        i = ready[0]   # the lowest index first: deterministic, and the SSD's order where it is free
        order.append(transfers[i])
        done.add(i)
    return order


class MeSystem:
    """The ME FMUs of one system under one solver (module docstring)."""

    def __init__(self, members: list, transfers: list[Transfer], solver: MeSolver, step: float):
        self.members = list(members)
        self.by_name = {m.name: m for m in self.members}
        self.transfers = list(transfers)
        self._plan = self._plan_transfers(self.transfers)
        self.solver = solver
        self.step = float(step)
        self.nx = sum(m.nx for m in self.members)
        self.nz = sum(m.nz for m in self.members)
        offs = np.cumsum([0] + [m.nx for m in self.members])
        zoffs = np.cumsum([0] + [m.nz for m in self.members])
        self._xs = [slice(int(a), int(b)) for a, b in zip(offs[:-1], offs[1:])]
        self._zs = [slice(int(a), int(b)) for a, b in zip(zoffs[:-1], zoffs[1:])]
        self.time = math.nan
        self.x = np.zeros(self.nx)
        self.z = np.zeros(self.nz)
        self._next_events: list[float | None] = [None] * len(self.members)
        self._cvode = None
        self.events = {"time": 0, "state": 0, "step": 0}   # counted for the notes and tests
        self.state_event_times: deque[float] = deque(maxlen=1000)   # the last located state events, s
        self.evaluations = 0

    # ---------------------------------------------------------------- the right-hand side
    def _plan_transfers(self, ordered: list[Transfer]) -> list:
        """The ordered connections as calls: consecutive connections from one source share one getReal
        (an input set in between belongs to another FMU, so it cannot change that source's outputs), and
        the inputs they feed in one FMU one setReal. Per read: (values, read, [(values, write, picks,
        held)]), picks = (index in the read, factor, offset, Transfer) per input, held = the values last
        written (NaN: never)."""
        plan = []
        i = 0
        while i < len(ordered):
            j = i
            while j + 1 < len(ordered) and ordered[j + 1].source == ordered[i].source:
                j += 1
            group = ordered[i:j + 1]
            outputs = list(dict.fromkeys(t.output_vr for t in group))
            values, read = self.by_name[group[0].source].transfer_reader(outputs)
            writes = []
            for dest in dict.fromkeys(t.dest for t in group):
                feeds = [t for t in group if t.dest == dest]
                dvalues, write = self.by_name[dest].transfer_writer([t.input_vr for t in feeds])
                picks = tuple((outputs.index(t.output_vr), t.factor, t.offset, t) for t in feeds)
                writes.append((dvalues, write, picks, [math.nan] * len(feeds)))
            plan.append((values, read, writes))
            i = j + 1
        return plan

    def resolve(self) -> bool:
        """Set every connected input from its source output, in dependency order. True if any input
        took a value other than the one it last had from a transfer."""
        changed = False
        isfinite = math.isfinite
        for values, read, writes in self._plan:
            read()
            for dvalues, write, picks, held in writes:
                new = False
                for k, (j, factor, offset, t) in enumerate(picks):
                    value = values[j] * factor + offset
                    if not isfinite(value):
                        raise MeError(f"non-finite value {value!r} for input {t.dest}.{t.input} from "
                                      f"{t.source}.{t.output} at t = {self.time:.9g} s", t.dest, self.time)
                    if held[k] != value:
                        held[k] = dvalues[k] = value
                        new = True
                if new:
                    write()
                    changed = True
        return changed

    def _set(self, t: float, x: np.ndarray) -> None:
        for m, s in zip(self.members, self._xs):
            m.set_time(t)
            if m.nx:
                m.set_states(x[s])
        self.resolve()

    def derivatives(self, t: float, x: np.ndarray) -> np.ndarray:
        self._set(t, x)
        dx = np.empty(self.nx)
        for m, s in zip(self.members, self._xs):
            if m.nx:
                m.get_derivatives(dx[s])
        self.evaluations += 1
        return dx

    def indicators(self) -> np.ndarray:
        """The event indicators at the time and states last set."""
        z = np.empty(self.nz)
        for m, s in zip(self.members, self._zs):
            if m.nz:
                m.get_event_indicators(z[s])
        return z

    def _read_states(self) -> None:
        for m, s in zip(self.members, self._xs):
            if m.nx:
                m.get_states(self.x[s])

    # ---------------------------------------------------------------- events
    def _event_iteration(self, t: float, enter: bool = True) -> None:
        if enter:
            for m in self.members:
                m.enter_event_mode()
        for _ in range(MAX_EVENT_ITERATIONS):
            more = False
            for i, m in enumerate(self.members):
                needs, terminate, _, next_time = m.update_discrete_states()
                if terminate:
                    raise MeError(f"FMU '{m.name}' asked to terminate the simulation at t = {t:.9g} s", m.name, t)
                more = more or needs
                self._next_events[i] = next_time
            if not self.resolve() and not more:
                break
        else:
            raise MeError(f"event iteration at t = {t:.9g} s did not settle in {MAX_EVENT_ITERATIONS} rounds",
                          None, t)
        for m in self.members:
            m.enter_continuous_time_mode()
        self._read_states()
        self.z = self.indicators()
        if self._cvode is not None:
            self._cvode.reset(t)

    def next_time_event(self) -> float:
        times = [t for t in self._next_events if t is not None]
        return min(times) if times else math.inf

    def start(self, t0: float) -> None:
        """After exitInitializationMode of every member (all in event mode): the first event iteration."""
        self.time = float(t0)
        for m in self.members:
            m.set_time(self.time)
        self._event_iteration(self.time, enter=False)
        if self.solver.method == "cvode":
            self._cvode = _Cvode(self, self.time)

    def inputs_changed(self) -> None:
        """The master set inputs from co-simulation FMUs: make the connected inputs consistent again."""
        self.resolve()

    # ---------------------------------------------------------------- stepping
    def advance(self, t: float, h: float) -> None:
        """Integrate every member from t to t + h (module docstring). Idempotent per communication step."""
        target = t + h
        eps = 1e-12 * max(1.0, abs(target))
        if self.time >= target - eps:
            return   # another member's doStep of this communication step already advanced the system
        if abs(self.time - t) > eps:
            raise MeError(f"doStep from t = {t:.9g} s, but the Model Exchange FMUs are at t = {self.time:.9g} s",
                          None, t)
        stuck = 0
        while self.time < target - eps:
            t_event = self.next_time_event()
            if t_event <= self.time + eps:
                stuck += 1
                if stuck > MAX_EVENT_ITERATIONS:
                    who = [m.name for m, te in zip(self.members, self._next_events) if te is not None and te <= t_event]
                    raise MeError(f"FMU '{who[0]}' gives a next event time of {t_event:.9g} s, not after t = "
                                  f"{self.time:.9g} s, after {MAX_EVENT_ITERATIONS} time events there", who[0],
                                  self.time)
            else:
                stuck = 0
            t_end = min(target, t_event) if t_event > self.time + eps else self.time
            if t_end > self.time:
                if self.solver.method == "cvode":
                    stopped = self._cvode.integrate(t_end)
                else:
                    stopped = self._integrate_fixed(t_end)
                if stopped:
                    continue
            if t_event <= self.time + eps:
                self.events["time"] += 1
                self._event_iteration(self.time)
        if self.next_time_event() <= self.time + eps:   # a state event that landed on a time event at t + h
            self.events["time"] += 1
            self._event_iteration(self.time)

    def _step_fixed(self, t: float, x: np.ndarray, h: float) -> np.ndarray:
        f = self.derivatives
        if self.solver.method == "euler":
            return x + h * f(t, x)
        k1 = f(t, x)
        k2 = f(t + h / 2, x + h / 2 * k1)
        k3 = f(t + h / 2, x + h / 2 * k2)
        k4 = f(t + h, x + h * k3)
        return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    def _crossed(self, z0: np.ndarray, z1: np.ndarray) -> bool:
        return bool(np.any((z0 * z1 < 0) | ((z0 != 0) & (z1 == 0))))

    def _integrate_fixed(self, t_end: float) -> bool:
        """Fixed steps to t_end; True if it stopped early at a state or step event (then handled)."""
        h_max = self.step / self.solver.substeps
        n = max(1, math.ceil((t_end - self.time) / h_max - 1e-9))
        t0 = self.time
        for i in range(n):
            ta = t0 + (t_end - t0) * i / n
            tb = t_end if i == n - 1 else t0 + (t_end - t0) * (i + 1) / n
            xa = self.x
            xb = self._step_fixed(ta, xa, tb - ta)
            self._set(tb, xb)
            zb = self.indicators() if self.nz else self.z
            if self.nz and self._crossed(self.z, zb):
                lo, hi = 0.0, tb - ta     # the sign changes within (ta + lo, ta + hi]
                for _ in range(_BISECTIONS):
                    mid = (lo + hi) / 2
                    if mid <= lo or mid >= hi:
                        break
                    xm = self._step_fixed(ta, xa, mid)
                    self._set(ta + mid, xm)
                    if self._crossed(self.z, self.indicators()):
                        hi = mid
                    else:
                        lo = mid
                tb = ta + hi   # the right side of the crossing: the indicator has changed sign
                xb = self._step_fixed(ta, xa, hi)
                self._set(tb, xb)
                self.time, self.x = tb, xb
                self._completed()
                self.events["state"] += 1
                self.state_event_times.append(tb)
                self._event_iteration(tb)
                return True
            self.time, self.x, self.z = tb, xb, zb
            if self._completed():
                self.events["step"] += 1
                self._event_iteration(tb)
                return True
        return False

    def _completed(self) -> bool:
        event = False
        for m in self.members:
            enter, terminate = m.completed_integrator_step()
            if terminate:
                raise MeError(f"FMU '{m.name}' asked to terminate the simulation at t = {self.time:.9g} s",
                              m.name, self.time)
            event = event or enter
        return event


class _Cvode:
    """fmpy's CVODE wrapper driven over the whole ME system's state vector."""

    def __init__(self, system: MeSystem, t0: float):
        from ctypes import POINTER, c_double, cast
        from fmpy.sundials import CVodeSolver
        self.system = system
        self._ptr = lambda p, n: np.ctypeslib.as_array(cast(p, POINTER(c_double)), (n,))
        nominals = np.ones(system.nx)
        for m, s in zip(system.members, system._xs):
            if m.nx:
                m.get_nominals(nominals[s])
        self._nominals = nominals
        self._t = t0

        class _NoInput:
            @staticmethod
            def apply(t):
                return None
        self.solver = CVodeSolver(nx=system.nx, nz=system.nz, get_x=self._get_x, set_x=self._set_x,
                                  get_dx=self._get_dx, get_z=self._get_z, get_nominals=self._get_nominals,
                                  set_time=self._set_time, input=_NoInput(), startTime=t0,
                                  maxStep=system.step, relativeTolerance=system.solver.tolerance,
                                  maxNumSteps=100000)

    def _set_time(self, t):
        self._t = t

    def _get_x(self, p, n):
        self._ptr(p, n)[:] = self.system.x

    def _set_x(self, p, n):
        self._x = np.array(self._ptr(p, n))

    def _get_nominals(self, p, n):
        self._ptr(p, n)[:] = self._nominals

    def _get_dx(self, p, n):
        self._ptr(p, n)[:] = self.system.derivatives(self._t, self._x)

    def _get_z(self, p, n):
        self.system._set(self._t, self._x if self.system.nx else self.system.x)
        self._ptr(p, n)[:] = self.system.indicators()

    def reset(self, t):
        self._t = t
        self.solver.reset(t)

    def integrate(self, t_end: float) -> bool:
        system = self.system
        state_event, _, t = self.solver.step(system.time, t_end)
        x = self._x.copy() if system.nx else system.x
        system._set(t, x)
        system.time, system.x = t, x
        system.z = system.indicators()
        step_event = system._completed()
        if state_event or step_event:
            system.events["state" if state_event else "step"] += 1
            if state_event:
                system.state_event_times.append(t)
            system._event_iteration(t)
            return True
        return False
