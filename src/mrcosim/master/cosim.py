"""Fixed-step co-simulation of FMI 2.0 and FMI 3.0 FMUs on fmpy: co-simulation and Model Exchange.

Every FMU is reached through one small interface (``Fmi2Instance``,
``Fmi3Instance``: instantiate, setup, enter/exit initialization, get/set by
value reference, doStep, get/set state, terminate, free, and the ctypes fast
path of the plan), chosen once per FMU from its fmiVersion; a system may mix
both versions. FMI 2.0's names (getReal, setReal, doStep) stand for both
below: for an FMI 3.0 FMU a "Real" is a Float64 and getReal is getFloat64.

Call order (one run):

1. ``CoSimulation(...)``: read every model description, resolve the
   connections to value references, check types and units, derive the
   stepping order (``order``) and report how algebraic loops were broken
   (``loop_breaks``). Nothing is instantiated yet.
2. ``initialize()``: for each FMU: instantiate, setupExperiment, set
   parameters and start values, enter and exit initialization mode.
3. For each macro step t_k -> t_k + h:
   a. ``propagate()``, for the FMUs due at t_k only (an FMU with a step
      multiple m communicates every m macro steps; see "Multi-rate" below
      for what the others see of it in between):
      (i) the sources of the loop breaks first take their inputs that come
      from outputs without direct feedthrough (states, already final at
      t_k); (ii) in ``order``, each FMU's inputs are set from the current
      outputs of its sources, direct-feedthrough outputs being re-read
      after their inputs change; the inputs at a loop break take the value
      their source gives after (i), i.e. with the newest states and its
      other inputs of the previous communication point; (iii) the inputs at
      the loop breaks are set once more, so that every input is consistent
      at t_k when the FMUs step and when the recorder reads.
      For the quarter car the loops (found between FMUs, whatever feeds
      through) are broken before the Controller, whose current does not
      feed through from its inputs (one sample of computation delay,
      ``mrcosim.reference``), and before the Vehicle: the Damper takes the
      current the Controller computed in its previous step, the Vehicle
      the force at the state of t_k with it, and after (iii) the
      Controller steps with the state and the body acceleration of t_k at
      that force: the reference's convention, with no variable-level
      algebraic loop for (i) to approximate.
   b. observers (the recorder) read values at t_k;
   c. ``step()``: Jacobi: every FMU due at t_k steps with the inputs of (a).
      Gauss-Seidel: FMUs step one after the other in ``order`` (FMUs with
      no inputs last); each first takes the newest outputs of the FMUs that
      stepped before it (values at t_k + h, which an FMU then uses as if
      they held at t_k), from the FMUs of step multiple 1 only; a multi-rate
      FMU keeps the inputs of (a).
   An FMU steps every ``step_multiple`` macro steps, from t_k with the step the clock gives.
   The clock (``clock=``, scenario key experiment.clock, ``mrcosim run --clock``; master/clock.py)
   says what t_k is and what each doStep gets, t_k and the recorder's time included, in the exact
   floating-point operations of the host it copies:
   - ``"product"``: t_k = t0 + k*h, doStep m*h (fmpy's; the default of jacobi, gauss-seidel and
     sequential-transfer);
   - ``"sum"``: t_k+1 = t_k + h, the last point cut to the stop time if the sum passes it, doStep
     t_k+m - t_k (OMSimulator's fixed-step master: jacobi on this clock gives its numbers bit for bit);
   - ``"sum-h"``: t_k+1 = t_k + h, doStep m*h (ecos's: jacobi-transfer on it gives its numbers);
   - ``"nanoseconds"``: t_k = (t0_ns + k*h_ns)/1e9, doStep t_k+m - t_k (libcosim's; the default of
     jacobi-transfer).
   Only the last bits differ, but an FMU's branch (a fuzzy membership edge) can amplify them.

4. ``terminate()``: terminate and free every instance (also after errors).

Multi-rate (jacobi, gauss-seidel). An FMU's outputs after its doStep to t_end
are its values at t_end (FMI 2.0 section 4.1, eq. 4.1: the step from tc_i
gives y at tc_i+1; FMI 3.0 the same), and communication with it takes place
at its communication points only. So between two communication points t_j and
t_j+m of a slow FMU the others see its outputs of t_j, held (zero-order hold
of the values at its communication points), never the new values its doStep
at t_j computed for t_j+m: those reach them at t_j+m. For the quarter car the
Controller's current computed over [t_j, t_j+m] from the inputs of t_j then
reaches the Damper at t_j+m, one controller period of delay, which is the
sampled-data system of ``mrcosim.reference`` with controller_period = m*h
(tests/test_master_multirate.py, sample by sample and on the KPIs). Before
issue 14's work on it the master handed the fast FMUs a slow FMU's post-step
outputs from t_j+1 on: one macro step of delay, not one period.
In the plan, for a destination due at t_k fed by a source whose last
communication point is t_j < t_k: if the destination was due at some step of
[t_j, t_k) its input already holds the source's value of t_j (FMI inputs keep
their value until set) and nothing is transferred; otherwise the source's
outputs are read at the end of propagate at t_j into a hold buffer (the value
array of that getReal, which nothing overwrites before the next period) and
the destination's input is set from it at t_k. This is also what libcosim's
fixed-step algorithm does with decimation factors (it transfers a simulator's
outputs when its step counter reaches its next communication point, which
``jacobi-transfer`` reproduces); OMSimulator's weakly coupled system steps
every FMU at the one system step (``SystemWC::doStep``), so it has no
per-FMU rate to compare. The recorder reads a slow FMU at its communication
points only (``observed_every``; between samples too where needed), so a
sample between two of them shows the values of the last one: what the other
FMUs see at that time, not the values its doStep computed for the next one.
Under the transfer couplings it reads an FMU as it is, as libcosim's
observers do.

Model Exchange FMUs (``interfaces={name: "me"}``; scenario key experiment.interface(s)). Each is a
``Fmi2MeInstance``/``Fmi3MeInstance``: the same interface as above, so the plan, the recorder and the
couplings treat it as any FMU, with three differences, all inside master/me.py's ``MeSystem`` (one per
run, over every ME FMU, one solver and one state vector; its docstring gives its call order):

- connections between two ME FMUs are not links of the master: the ME system sets them, in dependency
  order, at every derivative evaluation and event iteration (also in initialization mode, between 2.
  enter and exit);
- after exitInitializationMode the ME system runs the first event iteration and enters
  continuous-time mode; a setReal from the master (inputs from CS FMUs, at the communication points,
  held over the step) re-resolves those connections;
- the doStep of any ME FMU integrates them ALL from t_k over the step the clock gives (3.; the others'
  doSteps of that step are no-ops), so they follow the run's clock like any FMU, handling time events, state events and completedIntegratorStep on the way. The plan
  therefore treats the ME FMUs as one unit: a doStep or setReal of one invalidates every ME FMU's
  outputs read before (``_forget_me_outputs``, ``Call.blocks``).

ME FMUs step at multiple 1, with jacobi or gauss-seidel (the transfer couplings copy other tools' CS
transfers); the compiled and container engines run CS FMUs only (run.py takes the Python master for a
run with ME FMUs; the container refuses them by name).

Two couplings reproduce the transfer semantics of other masters exactly,
so that their results can be compared value for value (``mrcosim.exchange``):

- ``"jacobi-transfer"``: libcosim's fixed-step algorithm (Open Simulation
  Platform). ``initialize()`` puts every FMU in initialization mode, then N
  times (N = number of FMUs) reads every connected output and sets the
  connected inputs (in initialization mode the outputs are whatever the FMU
  reports there, for pythonfmu FMUs their start values), then exits
  initialization mode. Every macro step: one transfer pass of all
  connections, each input taking its source's output as read right after
  that source's last doStep (or after initialization at t0), BEFORE any
  input is set in this pass (no feedthrough ordering, no re-read); then every
  due FMU steps. ``propagate()`` does nothing, so the recorder at t_k reads
  the outputs as they were right after the step to t_k, like libcosim's
  observers (a direct-feedthrough output there was computed with the inputs
  of t_k-1). Multi-rate: a connection transfers when the step counter is a
  multiple of the least common multiple of both step multiples, as libcosim
  does with its decimation factors. Its default clock is libcosim's too
  (``"nanoseconds"``, 3.): t_k = (t0_ns + k*h_ns)/1e9 s, and each doStep gets
  t_k and t_k+m - t_k (libcosim's to_double_time_point/to_double_duration);
  with t_k = t0 + k*h instead, the time points differ in the last bit and
  the fuzzy controllers' branch points can amplify that.
- ``"sequential-transfer"``: fmpy's container FMU (``fmpy.container_fmu``).
  ``initialize()``: initialization mode for all, one pass over the SSD
  connections in file order (each: get the source output, set the
  destination input), exit initialization mode for all; no transfer after
  initialization. Every macro step: every FMU steps, then one pass over the
  connections in SSD order, each reading the source's output at that moment
  (a direct-feedthrough output reflects inputs set earlier in the same
  pass). The recorder reads after that pass. Single-rate only.

An FMU that returns discard/error/fatal stops the run with a
CoSimulationError naming the FMU, the call, the time and the FMU's last log
message; whatever was recorded so far stays with the caller.

The plan. The calls above are planned once per run (``CoSimulation.schedule``,
printed by ``CoSimulation.plan()`` and ``mrcosim run --print-plan``), per
phase: macro step index modulo the least common multiple of the step
multiples. Each phase is written first as the coupling defines it, one
getReal and one setReal per (source, destination) pair and per pass, then
reduced without changing a value:

- a read is dropped if its output was read before in the same macro step
  and since then its FMU has not stepped and no input it depends on
  (ModelStructure dependencies) was set; the inputs fed from it take the
  earlier value;
- a write is dropped if the input already holds that value (set from the
  same read with the same linear transformation);
- a getReal is merged into an earlier getReal of the same FMU, and a
  setReal into a later setReal of the same FMU, when no call in between
  depends on the order (a doStep of that FMU, a set of an input the read
  outputs depend on, a read of an output the written inputs feed).

Nothing is assumed across macro steps, and the observers' reads (between
propagate and step) are not part of the plan. FMUs only change through their
own calls, so these rules keep every value bit for bit
(tests/test_golden.py). The planned calls go through the addresses of fmpy's
ctypes function pointers (``FMU2Slave._functions``, ``FMU3Slave._functions``), called without fmpy's
argument conversion with ctypes arguments made once (``_untyped``): value
reference and value arrays per call, the instance, the counts; each returned
status is compared with fmi2Warning, no exception handling per call. FMI calls per macro step for the quarter car
(models/quarter-car.ssd, single rate; tests/test_master_plan.py counts them; since the Controller's
current has no direct feedthrough (issue 14) Jacobi needs 3 fewer calls and Gauss-Seidel 4: the
Controller's inputs are set once, after the loop; the last column was counted before that change):

| coupling            | getReal | setReal | doStep | total | one call pair per link (before) |
|---------------------|---------|---------|--------|-------|---------------------------------|
| jacobi              | 5       | 3       | 4      | 12    | 18                              |
| gauss-seidel        | 7       | 4       | 4      | 15    | 30                              |
| jacobi-transfer     | 4       | 3       | 4      | 11    | 14                              |
| sequential-transfer | 4       | 3       | 4      | 11    | 28                              |

plus, per recorded sample, one getReal per component with recorded
variables (4 with the default record list). The recorder is an observer
(libcosim's term) outside the plan: it reads into a preallocated ctypes
array and copies each sample into a preallocated float64 array, 8 bytes per
recorded value and sample (``Recorder``).
"""
from __future__ import annotations

import difflib
import math
import shutil
from ctypes import CFUNCTYPE, byref, c_double, c_int, c_size_t, c_uint, c_void_p, cast
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model, FMU2Slave, fmi2CallbackFunctions, fmi2EventInfo, fmi2CallbackLoggerTYPE, \
    fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
from fmpy.fmi2 import calloc, free
from fmpy.fmi3 import FMU3Model, FMU3Slave, fmi3Boolean, fmi3Float64

from ..archive import ArchiveError
from . import unpacked
from .fmpyload import fast, model_description   # fmpy's function table once per class, descriptions once per content
from ..physics.limits import INT32_MAX, INT32_MIN
from ..spec import COMPONENTS, SELECTOR_TYPE, codes_text, selector_code
from .clock import Clock, default_clock
from .me import MeError, MeSolver, MeSystem, Transfer, transfer_order
from .ssp import SystemStructure

_isfinite = math.isfinite
STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]
COUPLINGS = ("gauss-seidel", "jacobi", "jacobi-transfer", "sequential-transfer")
INTERFACES = ("cs", "me")


class CoSimulationError(RuntimeError):
    """The run stopped: the message names the FMU, the call, the variable or the time."""

    def __init__(self, message: str, component: str | None = None, time: float | None = None):
        super().__init__(message)
        self.component = component
        self.time = time


class ConfigurationError(ValueError):
    """The system, the FMUs and the parameters do not fit together."""


@dataclass
class Link:
    """One destination FMU's inputs that come from one source FMU."""
    source: "Slave"
    source_vrs: list
    dest_vrs: list
    factors: list
    offsets: list
    inputs: list = field(default_factory=list)    # destination input names
    outputs: list = field(default_factory=list)   # source output names
    delayed: bool = False   # True where an algebraic loop was broken
    state: list = field(default_factory=list)     # per output: True if it has no direct feedthrough


@dataclass
class Slave:
    name: str
    path: Path
    step_multiple: int = 1
    md: object = None
    vr: dict = field(default_factory=dict)
    var: dict = field(default_factory=dict)
    fmu: "Fmi2Instance | Fmi3Instance | None" = None
    unzipdir: str | None = None
    links: list = field(default_factory=list)
    messages: list = field(default_factory=list)
    depends: dict = field(default_factory=dict)   # output vr -> vrs of the inputs it depends on directly
    logged: int = 0     # messages received so far (``messages`` keeps the last 50)
    choices: dict = field(default_factory=dict)   # selector -> names of codes 1, 2, ... (spec.SELECTOR_TYPE)
    interface: str = "cs"   # "cs": co-simulation; "me": Model Exchange, integrated by the master (master/me.py)
    release: object = None   # ends the lease of ``unzipdir`` (master/unpacked.py)
    ready: bool = False      # instantiated and initialized by the range check for the run to go on with

    def load(self):
        """Read the model description of ``path``: an FMU file, or an FMU's unpacked folder."""
        if not self.path.exists():
            raise ConfigurationError(f"component '{self.name}': FMU file {self.path} not found "
                                     f"(build the FMUs with `mrcosim build`)")
        try:
            self.md = model_description(str(self.path))
        except Exception as exc:  # fmpy raises bare Exceptions for unreadable archives
            raise ConfigurationError(f"component '{self.name}': cannot read {self.path}: {exc}") from None
        if self.interface == "me" and self.md.modelExchange is None:
            raise ConfigurationError(f"component '{self.name}': {self.path} has no Model Exchange interface "
                                     f"(experiment.interfaces.{self.name} = \"me\"); it offers co-simulation only")
        if self.interface == "cs" and self.md.coSimulation is None:
            raise ConfigurationError(f"component '{self.name}': {self.path} has no co-simulation interface"
                                     + (" (it offers Model Exchange: experiment.interfaces."
                                        f"{self.name} = \"me\")" if self.md.modelExchange is not None else ""))
        if self.md.fmiVersion not in _INSTANCES:
            raise ConfigurationError(f"component '{self.name}': {self.path} is FMI {self.md.fmiVersion}; the master "
                                     f"runs FMI {' and '.join(_INSTANCES)} co-simulation FMUs")
        self.var = {v.name: v for v in self.md.modelVariables}
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.choices = selector_choices(self.md)

    def variable(self, name: str, what: str):
        if name not in self.var:
            close = difflib.get_close_matches(name, self.var, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise ConfigurationError(f"{what}: component '{self.name}' has no variable '{name}'{hint}")
        return self.var[name]

    def record_message(self, status: int, message: str):
        self.messages.append((status, message))
        self.logged += 1
        del self.messages[:-50]

    def instantiate(self, start_time: float, stop_time: float, logging_on: bool = True):
        if self.path.is_dir():
            self.unzipdir = str(self.path)
        else:
            try:   # checked and bounded, removed again if it fails (mrcosim.archive); reused in a scope
                once = getattr(getattr(self.md, "coSimulation", None), "canBeInstantiatedOnlyOncePerProcess", True)
                self.unzipdir, self.release = unpacked.lease(self.path, shareable=not once)
            except ArchiveError as exc:
                raise CoSimulationError(f"FMU '{self.name}': {exc}", self.name) from None
        self.fmu = fmu_instance(self, self.unzipdir)
        self.call("instantiate", None, lambda: self.fmu.instantiate(logging_on))
        self.call("setupExperiment", start_time, lambda: self.fmu.setupExperiment(start_time, stop_time))

    def messages_since(self, mark: int) -> str:
        """The warnings and errors the FMU logged since ``mark`` (a value of ``logged``), oldest first."""
        new = self.messages[-(self.logged - mark):] if self.logged > mark else []
        text = " | ".join(m.strip() for status, m in new if status >= 1)
        return text or "(no log message)"

    def call(self, what: str, time: float | None, fn):
        mark = self.logged
        try:
            return fn()
        except FMICallException as exc:
            status = STATUS[exc.status] if 0 <= exc.status < len(STATUS) else str(exc.status)
            at = f" at t = {time:.9g} s" if time is not None else ""
            raise CoSimulationError(f"FMU '{self.name}' {what}{at} returned {status}: {self.messages_since(mark)}",
                                    self.name, time) from None
        except Exception as exc:  # fmpy raises a plain Exception when instantiate returns NULL
            at = f" at t = {time:.9g} s" if time is not None else ""
            raise CoSimulationError(f"FMU '{self.name}' {what}{at} failed: {exc}: {self.messages_since(mark)}",
                                    self.name, time) from None

    def set_values(self, values: dict, time: float):
        for name, value in values.items():
            var = self.variable(name, "parameter/start value")
            if var.causality not in ("parameter", "input") and var.variability != "tunable":
                raise ConfigurationError(f"component '{self.name}': '{name}' is an {var.causality}, "
                                         f"not a parameter or input")
            vr = [var.valueReference]
            kind = value_kind(var)
            if name in self.choices and isinstance(value, str):
                try:
                    value = selector_code(name, self.choices[name], value)
                except ValueError:
                    raise ConfigurationError(f"component '{self.name}': '{name}' = {value!r} is not one of its "
                                             f"names or codes ({codes_text(self.choices[name])})") from None
            if kind == "Real":
                self.call(f"setReal({name})", time, lambda: self.fmu.setReal(vr, [_real(value, self.name, name)]))
            elif kind in ("Integer", "Enumeration"):
                self.call(f"setInteger({name})", time,
                          lambda: self.fmu.setInteger(vr, [_integer(value, self.name, name)], var.type))
            elif kind == "Boolean":
                if not isinstance(value, bool):
                    raise ConfigurationError(f"component '{self.name}': '{name}' is Boolean, got {value!r}")
                self.call(f"setBoolean({name})", time, lambda: self.fmu.setBoolean(vr, [value]))
            elif kind != "String":
                raise ConfigurationError(f"component '{self.name}': '{name}' is a {var.type}; the master sets "
                                         f"Real/Float64, Integer, Enumeration, Boolean and String values")
            else:
                if not isinstance(value, str):
                    raise ConfigurationError(f"component '{self.name}': '{name}' is a String, got {value!r}")
                self.call(f"setString({name})", time, lambda: self.fmu.setString(vr, [value]))

    def free(self):
        self.ready = False
        if _LOG_ROUTES.get(self.name) is self:
            _LOG_ROUTES.pop(self.name)
        if self.fmu is not None:
            self.fmu.close()
            self.fmu = None
        if self.release is not None:   # a lease (master/unpacked.py): removed or kept for the next instance
            self.release()
            self.release = None
            self.unzipdir = None
        if self.unzipdir is not None and self.unzipdir != str(self.path):
            # one extracted folder per instance (about 1.1 MB for ours), nobody else removes it;
            # the FMU's libraries stay mapped, so on Linux the folder can go while they are loaded.
            shutil.rmtree(self.unzipdir, ignore_errors=True)
            self.unzipdir = None


def value_kind(var) -> str:
    """The FMI 2.0 type name of a variable of either version ("Real" for Float64 and Float32, "Integer" for
    the FMI 3.0 integer types); any other FMI 3.0 type (Binary, Clock) is returned as it is."""
    return _KINDS.get(var.type, var.type)


def integer_range(var) -> tuple[int, int]:
    """The values an integer or enumeration variable holds without wrapping: 32 bits for an FMI 2.0 Integer
    and every Enumeration (FMI 3.0 sets those as Int64: 32 bits is the range both versions hold), the
    type's width for the FMI 3.0 integer types."""
    return _RANGES.get(var.type, (INT32_MIN, INT32_MAX))


_RANGES = {f"{s}Int{n}": ((0, 2 ** n - 1) if s else (-2 ** (n - 1), 2 ** (n - 1) - 1)) for s in ("", "U")
           for n in (8, 16, 32, 64)}
_KINDS = {"Float64": "Real", "Float32": "Real", **{f"{s}Int{n}": "Integer" for s in ("", "U") for n in (8, 16, 32, 64)}}


class Fmi2Instance:
    """One FMI 2.0 co-simulation instance (fmpy's FMU2Slave): the master's whole view of an FMU.

    The calls raise fmpy's FMICallException on a status above warning (``Slave.call`` names it); the
    ``raw_*`` methods give the plan's fast path: a ctypes function without argument conversion and its
    arguments made once (``_untyped``), whose call returns the status."""

    def __init__(self, slave: Slave, unzipdir: str, guid: str | None = None):
        md = slave.md
        self.handle = fast(FMU2Slave)(guid=md.guid if guid is None else guid, unzipDirectory=unzipdir,
                                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=slave.name)
        self.slave = slave
        self.component = None   # the instance pointer (c_void_p), once instantiated

    def instantiate(self, logging_on: bool):
        _LOG_ROUTES[self.slave.name] = self.slave
        self.handle.instantiate(callbacks=_callbacks(), loggingOn=logging_on)
        self.component = c_void_p(self.handle.component)

    def setupExperiment(self, start: float, stop: float | None):
        self.handle.setupExperiment(startTime=start, stopTime=stop)

    def enterInitializationMode(self):
        self.handle.enterInitializationMode()

    def exitInitializationMode(self):
        self.handle.exitInitializationMode()

    def getReal(self, vrs) -> list[float]:
        return self.handle.getReal(vrs)

    def setReal(self, vrs, values):
        self.handle.setReal(vrs, values)

    def setInteger(self, vrs, values, type_: str = "Integer"):
        self.handle.setInteger(vrs, values)

    def setBoolean(self, vrs, values):
        self.handle.setBoolean(vrs, values)

    def setString(self, vrs, values):
        self.handle.setString(vrs, values)

    def doStep(self, t: float, h: float):
        self.handle.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def getFMUstate(self):
        return self.handle.getFMUstate()

    def setFMUstate(self, state):
        self.handle.setFMUstate(state)

    def freeFMUstate(self, state):
        self.handle.freeFMUstate(state)

    def reset(self):
        self.handle.reset()

    def terminate(self):
        self.handle.terminate()

    def freeInstance(self):
        self.handle.freeInstance()

    def close(self):
        """terminate and freeInstance, whatever state the instance is in."""
        for fn in (self.terminate, self.freeInstance):
            try:
                fn()
            except Exception:  # already failed; freeing what can be freed is all that is left
                pass

    # the fast path (module docstring, "The plan")
    def raw_get(self, vrs, values) -> tuple:
        """(function, arguments) of a getReal of the c_uint array ``vrs`` into the c_double array ``values``."""
        return _untyped(self.handle, "fmi2GetReal"), (self.component, vrs, c_size_t(len(vrs)), values)

    def raw_set(self, vrs, values) -> tuple:
        return _untyped(self.handle, "fmi2SetReal"), (self.component, vrs, c_size_t(len(vrs)), values)

    def raw_step(self) -> tuple:
        """(function, instance, arguments after t and h, flags to check after the call or None)."""
        return _untyped(self.handle, "fmi2DoStep"), self.component, (_TRUE,), None


class Fmi3Instance(Fmi2Instance):
    """One FMI 3.0 co-simulation instance (fmpy's FMU3Slave), the same interface as ``Fmi2Instance``.

    No event mode, no early return (both are the FMU's options, declined at instantiation);
    setupExperiment keeps the times for enterInitializationMode, where FMI 3.0 takes them. The log goes
    to each instance's own callback (FMI 3.0 messages come formatted, with no instance name)."""

    def __init__(self, slave: Slave, unzipdir: str, guid: str | None = None):
        md = slave.md
        self.handle = fast(FMU3Slave)(guid=md.guid if guid is None else guid, unzipDirectory=unzipdir,
                                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=slave.name)
        self.slave = slave
        self.component = None
        self._times = (0.0, None)
        self._flags = (fmi3Boolean(), fmi3Boolean(), fmi3Boolean(), fmi3Float64())

    def instantiate(self, logging_on: bool):
        slave = self.slave

        def log(env, status, category, message):
            slave.record_message(status, message.decode("utf-8", "replace") if message else "")
        self.handle.instantiate(loggingOn=logging_on, logMessage=log)
        self.component = c_void_p(self.handle.component)

    def setupExperiment(self, start: float, stop: float | None):
        self._times = (start, stop)

    def enterInitializationMode(self):
        start, stop = self._times
        self.handle.enterInitializationMode(startTime=start, stopTime=stop)

    def getReal(self, vrs) -> list[float]:
        return self.handle.getFloat64(vrs)

    def setReal(self, vrs, values):
        self.handle.setFloat64(vrs, values)

    def setInteger(self, vrs, values, type_: str = "Int32"):
        # FMI 3.0 sets an Enumeration as Int64, every other integer through its own type's function
        getattr(self.handle, "setInt64" if type_ == "Enumeration" else f"set{type_}")(vrs, values)

    def doStep(self, t: float, h: float):
        if self.handle.doStep(t, h)[1]:
            raise FmuTerminated(function="fmi3DoStep", status=_TERMINATED)

    def getFMUstate(self):
        return self.handle.getFMUState()

    def setFMUstate(self, state):
        self.handle.setFMUState(state)

    def freeFMUstate(self, state):
        self.handle.freeFMUState(state)

    def raw_get(self, vrs, values) -> tuple:
        n = c_size_t(len(vrs))
        return _untyped(self.handle, "fmi3GetFloat64"), (self.component, vrs, n, values, n)

    def raw_set(self, vrs, values) -> tuple:
        n = c_size_t(len(vrs))
        return _untyped(self.handle, "fmi3SetFloat64"), (self.component, vrs, n, values, n)

    def raw_step(self) -> tuple:
        event, terminate, early, last = self._flags
        return (_untyped(self.handle, "fmi3DoStep"), self.component,
                (_TRUE3, byref(event), byref(terminate), byref(early), byref(last)), terminate)


class _ModelExchange:
    """The Model Exchange side of an instance (``Fmi2MeInstance``, ``Fmi3MeInstance``): the member
    protocol of ``me.MeSystem`` over fmpy's ctypes function pointers, called with ctypes arguments
    (``_untyped``), each status checked, the FMU's log in the error. Its doStep is the ME system's
    ``advance`` (all ME FMUs of the run step together, once per communication step)."""
    system: MeSystem | None = None
    _names: dict = {}

    def _me_setup(self, slave: Slave):
        md = slave.md
        self.name = slave.name
        self.nx = int(md.numberOfContinuousStates)
        self.nz = int(md.numberOfEventIndicators)
        self._fns = None
        # ctypes buffers made once, numpy views over them: no argument conversion per call
        self._buffers = {key: (c_double * max(1, n))() for key, n in
                         (("x", self.nx), ("dx", self.nx), ("nominal", self.nx), ("z", self.nz))}
        self._views = {k: np.frombuffer(b, dtype=np.float64)[:(self.nz if k == "z" else self.nx)]
                       for k, b in self._buffers.items()}
        self._sizes = {"x": c_size_t(self.nx), "z": c_size_t(self.nz)}

    def _fn(self, key: str):
        if self._fns is None:
            self._fns = {k: _untyped(self.handle, name) for k, name in self._names.items()}
        return self._fns[key]

    def _check(self, status: int, what: str, mark: int):
        if status > 1:
            time = self.system.time if self.system is not None else None
            at = f" at t = {time:.9g} s" if time is not None and math.isfinite(time) else ""
            name = STATUS[status] if 0 <= status < len(STATUS) else str(status)
            raise MeError(f"FMU '{self.name}' {what}{at} returned {name}: {self.slave.messages_since(mark)}",
                          self.name, time)

    def _array_call(self, key: str, what: str, buffer: str):
        mark = self.slave.logged
        size = self._sizes["z" if buffer == "z" else "x"]
        self._check(self._fn(key)(self.component, self._buffers[buffer], size), what, mark)

    def set_time(self, t: float):
        mark = self.slave.logged
        self._check(self._fn("set_time")(self.component, c_double(t)), "setTime", mark)

    def set_states(self, x):
        self._views["x"][:] = x
        self._array_call("set_states", "setContinuousStates", "x")

    def get_states(self, x):
        self._array_call("get_states", "getContinuousStates", "x")
        x[:] = self._views["x"]

    def get_nominals(self, x):
        self._array_call("get_nominals", "getNominalsOfContinuousStates", "nominal")
        x[:] = self._views["nominal"]

    def get_derivatives(self, dx):
        self._array_call("get_derivatives", "getDerivatives", "dx")
        dx[:] = self._views["dx"]

    def get_event_indicators(self, z):
        self._array_call("get_event_indicators", "getEventIndicators", "z")
        z[:] = self._views["z"]

    def enter_event_mode(self):
        mark = self.slave.logged
        self._check(self._fn("enter_event_mode")(self.component), "enterEventMode", mark)

    def enter_continuous_time_mode(self):
        mark = self.slave.logged
        self._check(self._fn("enter_continuous_time_mode")(self.component), "enterContinuousTimeMode", mark)

    def transfer_reader(self, vrs: list[int]):
        """(values, read): read() gets the outputs ``vrs`` into the ctypes array ``values``."""
        return self._transfer("get_real", "getReal", vrs)

    def transfer_writer(self, vrs: list[int]):
        """(values, write): write() sets the inputs ``vrs`` from the ctypes array ``values``."""
        return self._transfer("set_real", "setReal", vrs)

    def _transfer(self, key: str, what: str, vrs: list[int]):
        n = len(vrs)
        refs, values, count = (c_uint * n)(*vrs), (c_double * n)(), c_size_t(n)
        args = (refs, count, values, count) if self._counts else (refs, count, values)

        def call():
            mark = self.slave.logged
            self._check(self._fn(key)(self.component, *args), what, mark)
        return values, call

    # the master's view: a doStep advances the whole ME system; an input set re-resolves its connections
    def doStep(self, t: float, h: float):
        self._advance(None, c_double(t), c_double(h))

    def setReal(self, vrs, values):
        super().setReal(vrs, values)
        if self.system is not None:
            self.system.inputs_changed()

    def _advance(self, component, t, h) -> int:
        try:
            self.system.advance(t.value, h.value)
        except MeError as exc:
            raise CoSimulationError(str(exc), exc.component or self.name, exc.time) from None
        return 0

    def raw_set(self, vrs, values) -> tuple:
        fn, args = super().raw_set(vrs, values)

        def set_and_resolve(*args):
            status = fn(*args)
            if status <= 1 and self.system is not None:
                try:
                    self.system.inputs_changed()
                except MeError as exc:
                    raise CoSimulationError(str(exc), exc.component or self.name, exc.time) from None
            return status
        return set_and_resolve, args

    def raw_step(self) -> tuple:
        return self._advance, self.component, (), None

    def getFMUstate(self):
        raise FMICallException(function="getFMUstate (Model Exchange in the master's ME system)", status=3)


class Fmi2MeInstance(_ModelExchange, Fmi2Instance):
    """One FMI 2.0 Model Exchange instance (fmpy's FMU2Model), the interface of ``Fmi2Instance`` plus the
    member protocol of ``me.MeSystem``."""
    _names = {"set_time": "fmi2SetTime", "set_states": "fmi2SetContinuousStates",
              "get_states": "fmi2GetContinuousStates", "get_nominals": "fmi2GetNominalsOfContinuousStates",
              "get_derivatives": "fmi2GetDerivatives", "get_event_indicators": "fmi2GetEventIndicators",
              "enter_event_mode": "fmi2EnterEventMode", "enter_continuous_time_mode": "fmi2EnterContinuousTimeMode",
              "new_discrete_states": "fmi2NewDiscreteStates", "completed": "fmi2CompletedIntegratorStep",
              "get_real": "fmi2GetReal", "set_real": "fmi2SetReal"}
    _counts = False   # FMI 3.0's get/set take the number of values after the values

    def __init__(self, slave: Slave, unzipdir: str, guid: str | None = None):
        md = slave.md
        self.handle = FMU2Model(guid=md.guid if guid is None else guid, unzipDirectory=unzipdir,
                                modelIdentifier=md.modelExchange.modelIdentifier, instanceName=slave.name)
        self.slave = slave
        self.component = None
        self._me_setup(slave)
        self._info = fmi2EventInfo()
        self._enter, self._terminate = c_int(), c_int()

    def update_discrete_states(self):
        mark = self.slave.logged
        info = self._info
        self._check(self._fn("new_discrete_states")(self.component, byref(info)), "newDiscreteStates", mark)
        return (bool(info.newDiscreteStatesNeeded), bool(info.terminateSimulation),
                bool(info.valuesOfContinuousStatesChanged),
                info.nextEventTime if info.nextEventTimeDefined else None)

    def completed_integrator_step(self):
        mark = self.slave.logged
        self._check(self._fn("completed")(self.component, _TRUE, byref(self._enter), byref(self._terminate)),
                    "completedIntegratorStep", mark)
        return bool(self._enter.value), bool(self._terminate.value)


class Fmi3MeInstance(_ModelExchange, Fmi3Instance):
    """One FMI 3.0 Model Exchange instance (fmpy's FMU3Model), as ``Fmi2MeInstance``."""
    _names = {"set_time": "fmi3SetTime", "set_states": "fmi3SetContinuousStates",
              "get_states": "fmi3GetContinuousStates", "get_nominals": "fmi3GetNominalsOfContinuousStates",
              "get_derivatives": "fmi3GetContinuousStateDerivatives", "get_event_indicators": "fmi3GetEventIndicators",
              "enter_event_mode": "fmi3EnterEventMode", "enter_continuous_time_mode": "fmi3EnterContinuousTimeMode",
              "update": "fmi3UpdateDiscreteStates", "completed": "fmi3CompletedIntegratorStep",
              "get_real": "fmi3GetFloat64", "set_real": "fmi3SetFloat64"}

    def __init__(self, slave: Slave, unzipdir: str, guid: str | None = None):
        md = slave.md
        self.handle = FMU3Model(guid=md.guid if guid is None else guid, unzipDirectory=unzipdir,
                                modelIdentifier=md.modelExchange.modelIdentifier, instanceName=slave.name)
        self.slave = slave
        self.component = None
        self._times = (0.0, None)
        self._me_setup(slave)
        self._counts = True
        self._flags = tuple(fmi3Boolean() for _ in range(5)) + (fmi3Float64(),)
        self._enter, self._terminate = fmi3Boolean(), fmi3Boolean()

    def instantiate(self, logging_on: bool):
        slave = self.slave

        def log(env, status, category, message):
            slave.record_message(status, message.decode("utf-8", "replace") if message else "")
        self.handle.instantiate(loggingOn=logging_on, logMessage=log)
        self.component = c_void_p(self.handle.component)

    def update_discrete_states(self):
        mark = self.slave.logged
        needs, terminate, nominals, values, defined, next_time = self._flags
        self._check(self._fn("update")(self.component, *(byref(f) for f in self._flags)), "updateDiscreteStates",
                    mark)
        return bool(needs.value), bool(terminate.value), bool(values.value), \
            (next_time.value if defined.value else None)

    def completed_integrator_step(self):
        mark = self.slave.logged
        self._check(self._fn("completed")(self.component, _TRUE3, byref(self._enter), byref(self._terminate)),
                    "completedIntegratorStep", mark)
        return bool(self._enter.value), bool(self._terminate.value)


_INSTANCES = {"2.0": Fmi2Instance, "3.0": Fmi3Instance}
_ME_INSTANCES = {"2.0": Fmi2MeInstance, "3.0": Fmi3MeInstance}


class FmuTerminated(FMICallException):
    """An FMI 3.0 doStep that set terminateSimulation: the FMU ends the run (to the master, an error)."""


def fmu_instance(slave: Slave, unzipdir: str, guid: str | None = None) -> Fmi2Instance:
    """The interface to one instance of ``slave``'s FMU (version from its model description), not yet
    instantiated; ``guid``: instantiate with this GUID/instantiation token instead of the FMU's."""
    table = _ME_INSTANCES if slave.interface == "me" else _INSTANCES
    return table[slave.md.fmiVersion](slave, unzipdir, guid)
_TERMINATED = 3   # a doStep whose FMU asks to terminate the simulation stops the run as an error would


# fmpy's logger proxy formats messages in C and keeps ONE logger per process, so
# every FMU gets the same callbacks; messages are routed to a Slave by instance
# name (instance names are the component names, unique in a run, and runs in
# one process do not overlap).
_LOG_ROUTES: dict[str, "Slave"] = {}
_CALLBACKS: list = []


def _route_log(env, instance, status, category, message):
    name = instance.decode("utf-8", "replace") if instance else ""
    slave = _LOG_ROUTES.get(name)
    if slave is not None:
        slave.record_message(status, message.decode("utf-8", "replace") if message else "")


def _callbacks() -> fmi2CallbackFunctions:
    if not _CALLBACKS:
        callbacks = fmi2CallbackFunctions()
        logger = fmi2CallbackLoggerTYPE(_route_log)
        callbacks.logger = logger
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(callbacks))
        except Exception:  # without the proxy, messages arrive unformatted: still usable
            pass
        _CALLBACKS.append(callbacks)   # kept for the life of the process: FMUs call back into it
        _CALLBACKS.append(logger)      # the Python logger itself (callbacks.logger is now the proxy)
    else:
        # Anyone else's addLoggerProxy since (fmpy.simulate_fmu, a test's logger) re-pointed the
        # proxy's one static logger: point it back at ours (a fresh struct, so the proxy is not
        # registered as its own target).
        try:
            from fmpy.logging import addLoggerProxy
            again = fmi2CallbackFunctions()
            again.logger = _CALLBACKS[1]
            addLoggerProxy(byref(again))
        except Exception:  # pragma: no cover - as above
            pass
    return _CALLBACKS[0]


def _real(value, comp, name) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigurationError(f"component '{comp}': '{name}' is Real, got {value!r}")
    return float(value)


def selector_choices(md) -> dict[str, tuple[str, ...]]:
    """Selector -> names in code order of an FMU: ours (its spec, when the FMU declares the same codes,
    Integer min 1 to max n) or any FMU's Enumeration parameters (their declared items)."""
    spec = next((s for s in COMPONENTS if s.name == md.modelName), None)
    ours = {v.name: v.choices for v in spec.variables if v.choices} if spec is not None else {}
    out = {}
    for v in md.modelVariables:
        if v.causality != "parameter":
            continue
        if v.name in ours and v.type in (SELECTOR_TYPE, "Int32") and str(v.min) == "1" \
                and str(v.max) == str(len(ours[v.name])):   # Int32: FMI 3.0's name of the same type
            out[v.name] = ours[v.name]
        elif v.type == "Enumeration" and v.declaredType is not None:
            items = sorted(v.declaredType.items, key=lambda i: int(i.value))
            if [int(i.value) for i in items] == list(range(1, len(items) + 1)):
                out[v.name] = tuple(i.name for i in items)
    return out


def _integer(value, comp, name) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or int(value) != value:
        raise ConfigurationError(f"component '{comp}': '{name}' is Integer, got {value!r}")
    if not INT32_MIN <= value <= INT32_MAX:   # fmpy's ctypes conversion would wrap it silently
        raise ConfigurationError(f"component '{comp}': '{name}' is a 32-bit FMI Integer, {value!r} is outside "
                                 f"[{INT32_MIN}, {INT32_MAX}]")
    return int(value)


def _feedthrough(slave: Slave) -> dict[str, set[str]]:
    """Output name -> names of the inputs it depends on directly (declared in ModelStructure)."""
    inputs = {v.name for v in slave.md.modelVariables if v.causality == "input"}
    deps = {}
    for unknown in slave.md.outputs:
        if unknown.dependencies is None:    # not declared: FMI says it may depend on every input
            deps[unknown.variable.name] = set(inputs)
        else:
            deps[unknown.variable.name] = {d.name for d in unknown.dependencies if d.name in inputs}
    return deps


def _sccs(nodes: list[str], edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components (Tarjan), in a deterministic order."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ()), key=nodes.index):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            out.append(sorted(comp, key=nodes.index))

    for v in nodes:
        if v not in index:
            visit(v)
    return out


class CoSimulation:
    """A system of FMUs stepped at a fixed communication step (see the module doc)."""

    def __init__(self, system: SystemStructure, fmus: dict[str, Path], parameters: dict[str, dict],
                 step: float, *, coupling: str = "gauss-seidel", step_multiples: dict[str, int] | None = None,
                 start_time: float = 0.0, stop_time: float | None = None,
                 interfaces: dict[str, str] | None = None, me_solver: MeSolver | None = None,
                 clock: str | None = None):
        if coupling not in COUPLINGS:
            raise ConfigurationError(f"coupling must be one of {', '.join(COUPLINGS)}, got {coupling!r}")
        if not (isinstance(step, (int, float)) and step > 0 and math.isfinite(step)):
            raise ConfigurationError(f"communication step must be > 0 s, got {step!r}")
        self.system, self.step_size, self.coupling = system, float(step), coupling
        self.start_time, self.stop_time = float(start_time), stop_time
        try:   # Clock checks the name (one list of clocks, one message)
            self.clock = Clock(default_clock(coupling) if clock is None else clock, self.start_time,
                               self.step_size, stop_time)
        except ValueError as exc:
            raise ConfigurationError(str(exc)) from None
        self.parameters = parameters
        self.warnings: list[str] = []
        multiples = dict(step_multiples or {})
        interfaces = dict(interfaces or {})
        self.me_solver = me_solver or MeSolver()
        self.slaves: dict[str, Slave] = {}
        for comp in system.components:
            if comp.name not in fmus:
                raise ConfigurationError(f"component '{comp.name}' (source {comp.source}) has no FMU file")
            m = multiples.pop(comp.name, 1)
            if isinstance(m, bool) or not isinstance(m, int) or m < 1:
                raise ConfigurationError(f"step multiple of '{comp.name}' must be an integer >= 1, got {m!r}")
            interface = interfaces.pop(comp.name, "cs")
            if interface not in INTERFACES:
                raise ConfigurationError(f"interface of '{comp.name}' must be one of {', '.join(INTERFACES)}, "
                                         f"got {interface!r}")
            if interface == "me" and m != 1:
                raise ConfigurationError(f"component '{comp.name}' is Model Exchange: the master integrates it at "
                                         f"the communication step, step multiple 1, got {m}")
            slave = Slave(comp.name, Path(fmus[comp.name]), m, interface=interface)
            slave.load()
            self.slaves[comp.name] = slave
        if multiples:
            raise ConfigurationError(f"step multiples given for unknown component(s) {sorted(multiples)}")
        if interfaces:
            raise ConfigurationError(f"interfaces given for unknown component(s) {sorted(interfaces)}")
        self.me_names = [n for n, s in self.slaves.items() if s.interface == "me"]
        if self.me_names and coupling not in ("jacobi", "gauss-seidel"):
            raise ConfigurationError(f"coupling '{coupling}' reproduces another tool's co-simulation transfers; "
                                     f"Model Exchange FMUs ({', '.join(self.me_names)}) run with 'jacobi' or "
                                     f"'gauss-seidel'")
        self.me_transfers: list[Transfer] = []
        self.me_system: MeSystem | None = None
        unknown = sorted(set(parameters) - set(self.slaves))
        if unknown:
            raise ConfigurationError(f"parameters given for unknown component(s) {unknown}; "
                                     f"components: {sorted(self.slaves)}")
        self._resolve_connections()
        for slave in self.slaves.values():
            feed = _feedthrough(slave)
            inputs = {v.valueReference for v in slave.md.modelVariables if v.causality == "input"}
            slave.depends = {v.valueReference: ({slave.vr[i] for i in feed[v.name]} if v.name in feed else inputs)
                             for v in slave.md.modelVariables if v.causality == "output"}
        if self.me_transfers:
            try:
                self.me_transfers = transfer_order(self.me_transfers,
                                                   {n: self.slaves[n].depends for n in self.me_names})
            except ValueError as exc:
                raise ConfigurationError(str(exc)) from None
        self.order, self.loop_breaks = self._derive_order()
        # Gauss-Seidel steps FMUs without inputs (time-driven sources such as the road) last: they gain
        # nothing from stepping first, and their consumers need their values at the START of the step
        # (stepping the road first would hand the vehicle zr(t+h) as zr(t): 1.5 % on the tyre deflection).
        self.gs_order = [n for n in self.order if self.slaves[n].links] + \
                        [n for n in self.order if not self.slaves[n].links]
        self.time = self.start_time
        self.steps_done = 0
        self._schedule: Schedule | None = None
        self._bound = None
        self._propagated_at = -1
        self.reuse_checked = False   # set by run(): the range check's instances become this run's (run.py)

    # ---------------------------------------------------------- structure
    def _resolve_connections(self):
        grouped: dict[tuple[str, str], Link] = {}
        connected_inputs: dict[tuple[str, str], str] = {}
        for conn in self.system.connections:
            src, dst = self.slaves[conn.start_element], self.slaves[conn.end_element]
            what = f"connection {conn}"
            out = src.variable(conn.start_connector, what)
            inp = dst.variable(conn.end_connector, what)
            if out.causality != "output":
                raise ConfigurationError(f"{what}: {src.name}.{out.name} is an {out.causality}, not an output")
            if inp.causality != "input":
                raise ConfigurationError(f"{what}: {dst.name}.{inp.name} is an {inp.causality}, not an input")
            if value_kind(out) != value_kind(inp):
                raise ConfigurationError(f"{what}: type {out.type} cannot feed type {inp.type}")
            if out.type not in ("Real", "Float64") or inp.type not in ("Real", "Float64"):
                raise ConfigurationError(f"{what}: only Real (FMI 3.0: Float64) connections are supported, "
                                         f"got {out.type} -> {inp.type}")
            if getattr(out, "dimensions", None) or getattr(inp, "dimensions", None):
                raise ConfigurationError(f"{what}: {src.name}.{out.name} or {dst.name}.{inp.name} is an array; "
                                         f"the master connects scalars only")
            factor, offset = conn.factor, conn.offset
            if (out.unit or None) != (inp.unit or None) and factor is None:
                raise ConfigurationError(f"{what}: unit '{out.unit}' does not match '{inp.unit}' and no "
                                         f"conversion (ssc:LinearTransformation) is declared")
            key = (dst.name, inp.name)
            if key in connected_inputs:
                raise ConfigurationError(f"{what}: input {dst.name}.{inp.name} is already fed by "
                                         f"{connected_inputs[key]}")
            connected_inputs[key] = f"{src.name}.{out.name}"
            if src.interface == "me" and dst.interface == "me":   # inside the ME system, at every evaluation
                self.me_transfers.append(Transfer(src.name, out.valueReference, out.name, dst.name,
                                                  inp.valueReference, inp.name, 1.0 if factor is None else float(factor),
                                                  0.0 if offset is None else float(offset)))
                continue
            link = grouped.setdefault((dst.name, src.name), Link(src, [], [], [], []))
            link.source_vrs.append(out.valueReference)
            link.dest_vrs.append(inp.valueReference)
            link.factors.append(1.0 if factor is None else float(factor))
            link.offsets.append(0.0 if offset is None else float(offset))
            link.inputs.append(inp.name)
            link.outputs.append(out.name)
        for (dst_name, _), link in grouped.items():
            feed = _feedthrough(link.source)
            link.state = [not feed.get(o) for o in link.outputs]
            self.slaves[dst_name].links.append(link)
        for slave in self.slaves.values():
            for v in slave.md.modelVariables:
                if v.causality == "input" and (slave.name, v.name) not in connected_inputs:
                    self.warnings.append(f"input {slave.name}.{v.name} is not connected; it keeps its start "
                                         f"value {v.start} {v.unit or ''}".rstrip())

    def _derive_order(self):
        """Topological order of the FMUs; algebraic loops broken where least feeds through."""
        names = [c.name for c in self.system.components]
        feed = {n: _feedthrough(s) for n, s in self.slaves.items()}
        edges = {n: set() for n in names}
        for n, slave in self.slaves.items():
            for link in slave.links:
                edges[link.source.name].add(n)
        reports = []
        while True:
            loops = [c for c in _sccs(names, edges) if len(c) > 1]
            if not loops:
                break
            loop = loops[0]
            # Break before the FMU whose outputs into the loop least depend on its inputs:
            # its state outputs are valid without them, so it can take last step's values.
            def score(n):
                outs = {o for m in loop if m != n for link in self.slaves[m].links
                        if link.source.name == n for o in link.outputs}
                ft = [o for o in outs if feed[n].get(o)]
                return (len(ft) / max(1, len(outs)), names.index(n)), sorted(outs), ft
            breaker = min(loop, key=lambda n: score(n)[0])
            _, outs, ft = score(breaker)
            delayed = []
            for link in self.slaves[breaker].links:
                if link.source.name in loop:
                    link.delayed = True
                    edges[link.source.name].discard(breaker)
                    delayed += [f"{breaker}.{i} <- {link.source.name}.{o}" for i, o in zip(link.inputs, link.outputs)]
            note = (f"algebraic loop {' -> '.join(loop)} broken before {breaker}: its inputs "
                    f"{', '.join(delayed)} first take the values their source gives with the newest "
                    f"states and its other inputs of the previous communication point, and are set "
                    f"again once the loop has been evaluated")
            if ft:
                note += f"; {breaker}'s outputs {', '.join(ft)} feed through and lag one evaluation"
            reports.append(note)
        indeg = {n: 0 for n in names}
        for n in names:
            for m in edges[n]:
                indeg[m] += 1
        order, ready = [], [n for n in names if indeg[n] == 0]
        while ready:
            n = ready.pop(0)
            order.append(n)
            for m in sorted(edges[n], key=names.index):
                indeg[m] -= 1
                if indeg[m] == 0:
                    ready.append(m)
        return order, reports

    # ---------------------------------------------------------- run
    def initialize(self):
        """Instantiate, set values and enter initialization mode for every FMU; the transfer couplings
        then exchange values in initialization mode as their tools do; exit initialization mode; bind
        the plan to the instances."""
        if self.coupling == "sequential-transfer" and any(s.step_multiple != 1 for s in self.slaves.values()):
            raise ConfigurationError("coupling 'sequential-transfer' is single-rate: step multiples must be 1")
        try:
            apart = self.initializes_apart()
            for slave in self.slaves.values():
                if slave.ready and not apart:   # never handed over here (run.check_parameter_ranges): made anew
                    slave.free()
            for name in self.order:
                slave = self.slaves[name]
                if slave.ready:   # what follows, done by the range check with the same values
                    continue
                slave.instantiate(self.start_time, self.stop_time)
                slave.set_values(self.parameters.get(name, {}), self.start_time)
                slave.call("enterInitializationMode", self.start_time, slave.fmu.enterInitializationMode)
            if self.me_names:   # the ME system's connections hold in initialization mode too
                members = [self.slaves[n].fmu for n in self.order if n in self.me_names]
                self.me_system = MeSystem(members, self.me_transfers, self.me_solver, self.step_size)
                self._me(self.me_system.resolve)
            if self.coupling == "jacobi-transfer":
                for _ in range(len(self.slaves)):
                    self._transfer_snapshot(initializing=True)
            elif self.coupling == "sequential-transfer":
                self._transfer_sequential()
            for name in self.order:
                slave = self.slaves[name]
                if not slave.ready:
                    slave.call("exitInitializationMode", self.start_time, slave.fmu.exitInitializationMode)
                slave.ready = False
            if self.me_system is not None:
                self._me(lambda: self.me_system.start(self.start_time))
                for member in self.me_system.members:
                    member.system = self.me_system
            where: dict[int, tuple] = {}
            self._bound = [_bind(phase, self, where) for phase in self.schedule().phases]
            self._propagated_at = -1
        except Exception:
            self.terminate()
            raise

    def initializes_apart(self) -> bool:
        """True if each FMU's initialization involves no other FMU: instantiate, set its values, enter and exit
        initialization mode, nothing exchanged in between (Jacobi, Gauss-Seidel, co-simulation only). Then an
        instance the range check initialized with the run's values is in the state this run would bring a new
        one to, and the run goes on with it (run.check_parameter_ranges)."""
        return self.coupling in ("jacobi", "gauss-seidel") and not self.me_names

    def _me(self, fn):
        try:
            return fn()
        except MeError as exc:
            raise CoSimulationError(str(exc), exc.component, exc.time) from None

    def schedule(self) -> "Schedule":
        """The FMI calls of every macro step, planned once (module docstring, "The plan")."""
        if self._schedule is None:
            self._schedule = _plan(self)
        return self._schedule

    def plan(self) -> str:
        """The plan as text: every call of a macro step in order, with its value references."""
        return self.schedule().describe(self)

    def propagate(self):
        """Make the inputs of the FMUs due at t_k consistent at t_k (module docstring, 3a)."""
        if self._propagated_at == self.steps_done:
            return
        self._propagated_at = self.steps_done
        self._execute(self._bound[self.steps_done % len(self._bound)][0])

    def step(self):
        """Step every FMU due at t_k to t_k + h (module docstring, 3c); propagates first if nobody did."""
        if self._propagated_at != self.steps_done:
            self.propagate()
        phase = self._bound[self.steps_done % len(self._bound)]
        self._execute(phase[1])
        self.steps_done += 1
        self.time = self._clock(self.steps_done)
        if phase[2]:
            self._execute(phase[2])

    def _execute(self, calls):
        """Run planned calls; a status above warning (discard, error, fatal, pending) stops the run."""
        t = self.time
        for code, fn, component, args, n, values, fills, slave, call in calls:
            mark = slave.logged
            if code == _GET:
                status = fn(*args)
            elif code == _SET:
                for j, source, i, factor, offset in fills:
                    value = source[i] if factor is None else source[i] * factor + offset
                    if not _isfinite(value):
                        raise self._non_finite(call, j, value)
                    values[j] = value
                status = fn(*args)
            else:
                dt = values if values is not None else self.clock.step(self.steps_done, n)
                status = fn(component, c_double(t), c_double(dt), *args)
                if fills is not None and fills.value:   # FMI 3.0 terminateSimulation
                    status = max(status, _TERMINATED)
            if status > 1:
                raise _failure(slave, call.kind, status, self.time, mark)

    def _non_finite(self, call: "Call", j: int, value: float) -> CoSimulationError:
        _, name, slot, _ = call.inputs[j]
        return CoSimulationError(f"non-finite value {value!r} for input {call.slave.name}.{name} from "
                                 f"{slot.slave.name} at t = {self.time:.9g} s", call.slave.name, self.time)

    def _due(self, slave: Slave) -> bool:
        return self.steps_done % slave.step_multiple == 0

    # ---------------------------------------------------------- transfer couplings (module docstring)
    def _clock(self, k: int) -> float:
        """Time of macro step k, s, on the run's clock (master/clock.py)."""
        return self.clock.at(k)

    def _checked(self, slave: Slave, vr: int, value: float, src: Slave) -> float:
        if not math.isfinite(value):
            name = next(n for n, r in slave.vr.items() if r == vr)
            raise CoSimulationError(f"non-finite value {value!r} for input {slave.name}.{name} from "
                                    f"{src.name} at t = {self.time:.9g} s", slave.name, self.time)
        return value

    def _transfer_snapshot(self, initializing: bool = False):
        """libcosim in initialization mode: read every transferred output first, then set every input."""
        pending = []
        for slave in self.slaves.values():
            for link in slave.links:
                src = link.source
                values = src.call("getReal", self.time, lambda: src.fmu.getReal(link.source_vrs))
                pending.append((slave, link, [v * f + o for v, f, o in zip(values, link.factors, link.offsets)]))
        for slave, link, values in pending:
            values = [self._checked(slave, vr, v, link.source) for vr, v in zip(link.dest_vrs, values)]
            slave.call("setReal", self.time, lambda: slave.fmu.setReal(link.dest_vrs, values))

    def _transfer_sequential(self):
        """fmpy container in initialization mode: connection by connection in SSD order, get then set."""
        for conn in self.system.connections:
            src, dst = self.slaves[conn.start_element], self.slaves[conn.end_element]
            svr, dvr = [src.vr[conn.start_connector]], [dst.vr[conn.end_connector]]
            value = src.call("getReal", self.time, lambda: src.fmu.getReal(svr))[0]
            if conn.factor is not None:
                value = value * conn.factor + (conn.offset or 0.0)
            value = self._checked(dst, dvr[0], value, src)
            dst.call("setReal", self.time, lambda: dst.fmu.setReal(dvr, [value]))

    def reader(self, component: str, names: list[str], values) -> tuple:
        """One getReal of ``names`` of ``component`` into ``values`` for an observer: (function, instance,
        value references, count, values, the Slave whose log explains a failure)."""
        slave = self.slaves[component]
        n = len(names)
        return (*slave.fmu.raw_get((c_uint * n)(*(slave.vr[name] for name in names)), values), slave)

    def observed_every(self, component: str) -> int:
        """Every how many macro steps an observer reads ``component``: at its communication points under
        jacobi and gauss-seidel, whose other FMUs see its values held from there (module docstring,
        Multi-rate), so that a recorded sample between two of them shows what the others see; every
        step under the transfer couplings, whose observers read an FMU as it is, as libcosim's do."""
        if self.coupling in ("jacobi", "gauss-seidel"):
            return self.slaves[component].step_multiple
        return 1

    def get(self, component: str, names: list[str]) -> list[float]:
        slave = self.slaves[component]
        vrs = [slave.variable(n, "recorder").valueReference for n in names]
        return slave.call("getReal", self.time, lambda: slave.fmu.getReal(vrs))

    def terminate(self):
        self._bound = None
        self.me_system = None
        for slave in self.slaves.values():
            slave.free()


def _failure(slave: Slave, what: str, status: int, time: float, mark: int) -> CoSimulationError:
    name = STATUS[status] if 0 <= status < len(STATUS) else str(status)
    return CoSimulationError(f"FMU '{slave.name}' {what} at t = {time:.9g} s returned {name}: "
                             f"{slave.messages_since(mark)}", slave.name, time)


# ---------------------------------------------------------------- the plan (module docstring, "The plan")

_GET, _SET, _STEP = 0, 1, 2


@dataclass(eq=False)
class Slot:
    """One output value read by a getReal: the value every input fed from it is set to."""
    slave: Slave
    vr: int
    name: str


@dataclass(eq=False)
class Call:
    """One planned FMI call of a macro step."""
    kind: str                                      # "getReal" | "setReal" | "doStep"
    slave: Slave
    slots: list = field(default_factory=list)      # getReal: the outputs read, in call order
    inputs: list = field(default_factory=list)     # setReal: (vr, input name, Slot, (factor, offset) | None)
    multiple: int = 1                              # doStep: the FMU's step multiple

    def blocks(self, other: "Call") -> bool:
        """Whether the order of self and other (a getReal and a setReal/doStep) matters."""
        if self.slave is not other.slave:
            # members of the one ME system: a doStep steps them all, a setReal re-resolves their connections
            return self.slave.interface == other.slave.interface == "me" and \
                (self.kind != other.kind or self.kind == "doStep")
        if "doStep" in (self.kind, other.kind):
            return True
        if self.kind == other.kind:
            return self.kind == "setReal" and bool({i[0] for i in self.inputs} & {i[0] for i in other.inputs})
        get, put = (self, other) if self.kind == "getReal" else (other, self)
        written = {i[0] for i in put.inputs}
        return any(get.slave.depends[s.vr] & written for s in get.slots)


@dataclass
class Schedule:
    """Per phase (macro step index modulo the least common multiple of the step multiples) three lists
    of calls: propagate (3a), step (3c), after the step (sequential-transfer's transfer pass)."""
    phases: list

    def counts(self) -> list[dict[str, int]]:
        out = []
        for phase in self.phases:
            c = {"getReal": 0, "setReal": 0, "doStep": 0}
            for seg in phase:
                for call in seg:
                    c[call.kind] += 1
            out.append(c)
        return out

    def describe(self, cosim: "CoSimulation") -> str:
        lines = [f"coupling {cosim.coupling}, macro step {cosim.step_size:g} s, order {' -> '.join(cosim.order)}"
                 + (f", Gauss-Seidel order {' -> '.join(cosim.gs_order)}" if cosim.coupling == "gauss-seidel" else "")]
        for k, (phase, counts) in enumerate(zip(self.phases, self.counts())):
            head = "every macro step" if len(self.phases) == 1 else \
                f"macro steps k with k mod {len(self.phases)} = {k}"
            lines.append(f"{head}: " + ", ".join(f"{n} {kind}" for kind, n in counts.items()))
            n = 0
            here = {id(slot) for seg in phase for call in seg for slot in call.slots}
            for title, seg in zip(("propagate (t_k)", "step (t_k -> t_k+1)", "transfer (t_k+1)"), phase):
                if not seg and title.startswith("transfer"):
                    continue
                lines.append(f"  {title}:")
                if title.startswith("step"):
                    lines.append("    (observers read here, before the step)")
                for call in seg:
                    n += 1
                    lines.append(f"    {n:2d}. {_describe(call, cosim, here)}")
        return "\n".join(lines)


def _describe(call: Call, cosim: "CoSimulation", here: set = frozenset()) -> str:
    """One call as text; ``here``: the slots read in this phase (any other is a hold buffer)."""
    name = call.slave.name
    if call.kind == "getReal":
        return f"getReal {name} [" + ", ".join(f"{s.vr} {s.name}" for s in call.slots) + "]"
    if call.kind == "setReal":
        def source(slot, tr):
            text = f"{slot.slave.name}.{slot.name}" + ("" if tr is None else f"*{tr[0]:g}+{tr[1]:g}")
            return text if id(slot) in here else f"{text} (held from its last communication point)"
        return f"setReal {name} [" + ", ".join(f"{vr} {n} <- {source(s, tr)}" for vr, n, s, tr in call.inputs) + "]"
    return f"doStep {name} (step {cosim.clock.describe(call.multiple)})"


def _link_calls(slave: Slave, only: str | None = None, links: list | None = None) -> list[Call]:
    """The calls of the former per-link transfer (getReal of the source, setReal of the destination);
    ``links``: these of the slave's links only (default all)."""
    calls = []
    for link in slave.links if links is None else links:
        if only == "delayed" and not link.delayed:
            continue
        pick = range(len(link.outputs)) if only != "state" else [j for j, s in enumerate(link.state) if s]
        if not pick:
            continue
        get = Call("getReal", link.source,
                   [Slot(link.source, link.source_vrs[j], link.outputs[j]) for j in pick])
        put = Call("setReal", slave, inputs=[(link.dest_vrs[j], link.inputs[j], slot,
                                              (link.factors[j], link.offsets[j])) for j, slot in zip(pick, get.slots)])
        calls += [get, put]
    return calls


def _held(k: int, slave: Slave, link: Link) -> str:
    """How ``slave`` (due at macro step k) takes ``link`` at k (module docstring, "Multi-rate"): "fresh"
    when the source communicates at k too; "holds" when the input already holds the source's value of
    its last communication point j (slave was due at some step of [j, k)); else "buffer": the value read
    at j into a hold buffer (``_naive``'s ``holds``)."""
    m = link.source.step_multiple
    j = k - k % m
    if j == k:
        return "fresh"
    if any(i % slave.step_multiple == 0 for i in range(j, k)):
        return "holds"
    return "buffer"


def _naive(cosim: "CoSimulation", k: int, holds: dict | None = None) -> tuple[list, list, list]:
    """The calls of macro step k as the coupling defines them (module docstring 3a-3c), one per link.

    ``holds`` (jacobi, gauss-seidel; shared by the phases of one plan, filled in phase order): the
    slots that hold a slow source's outputs read at its communication point for a destination that
    is due only later, before the source's next communication point; keyed (destination, source)."""
    due = lambda s: k % s.step_multiple == 0
    slaves = cosim.slaves
    holds = {} if holds is None else holds
    propagate, step, after = [], [], []
    if cosim.coupling in ("gauss-seidel", "jacobi"):
        ordered = [slaves[n] for n in cosim.order if due(slaves[n])]
        fresh = {id(s): [link for link in s.links if _held(k, s, link) == "fresh"] for s in ordered}
        breaks = {link.source.name for s in ordered for link in fresh[id(s)] if link.delayed}
        for slave in ordered:
            if slave.name in breaks:
                propagate += _link_calls(slave, "state", fresh[id(slave)])
        for slave in ordered:
            propagate += _link_calls(slave, links=fresh[id(slave)])
            for link in slave.links:
                if _held(k, slave, link) == "buffer":
                    slots = holds[(slave.name, link.source.name)]
                    propagate.append(Call("setReal", slave, inputs=[
                        (vr, name, slot, (f, o)) for vr, name, slot, f, o in
                        zip(link.dest_vrs, link.inputs, slots, link.factors, link.offsets)]))
        for slave in ordered:
            if any(link.delayed for link in fresh[id(slave)]):
                propagate += _link_calls(slave, "delayed", fresh[id(slave)])
        for slave in slaves.values():   # a slow source's values of t_k for a destination due later
            for link in slave.links:
                m = link.source.step_multiple
                if due(link.source) and any(_held(i, slave, link) == "buffer"
                                            for i in range(k + 1, k + m) if i % slave.step_multiple == 0):
                    get = Call("getReal", link.source, [Slot(link.source, vr, o)
                                                        for vr, o in zip(link.source_vrs, link.outputs)])
                    holds[(slave.name, link.source.name)] = get.slots
                    propagate.append(get)
    if cosim.coupling == "jacobi-transfer":
        gets, puts = [], []
        for slave in slaves.values():
            for link in slave.links:
                if k % math.lcm(link.source.step_multiple, slave.step_multiple) == 0:
                    get, put = _link_calls_all(slave, link)
                    gets.append(get)
                    puts.append(put)
        step += gets + puts
    for name in (cosim.gs_order if cosim.coupling == "gauss-seidel" else cosim.order):
        slave = slaves[name]
        if not due(slave):
            continue
        if cosim.coupling == "gauss-seidel" and slave.step_multiple == 1:
            # only the outputs of sources that step to t_k + h: a slower source's new outputs are its
            # values at its next communication point, which nobody may see before that point
            step += _link_calls(slave, links=[link for link in slave.links if link.source.step_multiple == 1])
        step.append(Call("doStep", slave, multiple=slave.step_multiple))
    if cosim.coupling == "sequential-transfer":
        for conn in cosim.system.connections:
            src, dst = slaves[conn.start_element], slaves[conn.end_element]
            slot = Slot(src, src.vr[conn.start_connector], conn.start_connector)
            tr = None if conn.factor is None else (conn.factor, conn.offset or 0.0)
            after += [Call("getReal", src, [slot]),
                      Call("setReal", dst, inputs=[(dst.vr[conn.end_connector], conn.end_connector, slot, tr)])]
    return propagate, step, after


def _link_calls_all(slave: Slave, link: Link) -> tuple[Call, Call]:
    get = Call("getReal", link.source, [Slot(link.source, vr, o) for vr, o in zip(link.source_vrs, link.outputs)])
    put = Call("setReal", slave, inputs=[(vr, i, s, (f, o)) for vr, i, s, f, o in
                                         zip(link.dest_vrs, link.inputs, get.slots, link.factors, link.offsets)])
    return get, put


def _drop_redundant(segments: tuple[list, list, list], alias: dict | None = None) -> None:
    """Remove reads of values already read and writes of values an input already holds, in place.

    An output's value is known from its last getReal until its FMU steps or an input it depends on
    (ModelStructure) is set; an input holds the value it was last set to. Only the calls of one macro
    step are considered (nothing is assumed at the start of a step). ``alias`` (shared by the phases of
    a plan): dropped slot -> the slot holding its value, for the hold buffers a later phase reads."""
    known: dict[tuple[int, int], Slot] = {}
    holds: dict[tuple[int, int], tuple] = {}
    alias = {} if alias is None else alias
    for seg in segments:
        for call in list(seg):
            sid = id(call.slave)
            if call.kind == "getReal":
                keep = []
                for slot in call.slots:
                    seen = known.get((sid, slot.vr))
                    if seen is not None:
                        alias[slot] = seen   # keyed by the Slot (identity), which the dict keeps alive
                    else:
                        known[(sid, slot.vr)] = slot
                        keep.append(slot)
                call.slots = keep
            elif call.kind == "setReal":
                keep = []
                for vr, name, slot, tr in call.inputs:
                    slot = alias.get(slot, slot)
                    if holds.get((sid, vr)) == (id(slot), tr):
                        continue
                    holds[(sid, vr)] = (id(slot), tr)
                    keep.append((vr, name, slot, tr))
                    for out, deps in call.slave.depends.items():
                        if vr in deps:
                            known.pop((sid, out), None)
                call.inputs = keep
                if keep and call.slave.interface == "me":
                    _forget_me_outputs(known, segments)
            else:
                for out in call.slave.depends:
                    known.pop((sid, out), None)
                if call.slave.interface == "me":
                    _forget_me_outputs(known, segments)
            if not (call.slots or call.inputs or call.kind == "doStep"):
                seg.remove(call)


def _forget_me_outputs(known: dict, segments) -> None:
    """A doStep or input of one ME FMU changes the outputs of every FMU of the ME system."""
    members = {id(c.slave): c.slave for seg in segments for c in seg if c.slave.interface == "me"}
    for sid, slave in members.items():
        for out in slave.depends:
            known.pop((sid, out), None)


def _merge(seg: list) -> bool:
    """Merge a getReal into an earlier one of the same FMU, or a setReal into a later one, where no call
    in between depends on the order (``Call.blocks``). True if anything was merged."""
    for i, call in enumerate(seg):
        if call.kind == "getReal":
            for j in range(i - 1, -1, -1):
                other = seg[j]
                if other.kind == "getReal" and other.slave is call.slave:
                    other.slots += call.slots
                    del seg[i]
                    return True
                if other.blocks(call) or call.blocks(other):
                    break
        elif call.kind == "setReal":
            for j in range(i + 1, len(seg)):
                other = seg[j]
                if other.kind == "setReal" and other.slave is call.slave:
                    later = {vr for vr, *_ in other.inputs}
                    other.inputs[:0] = [x for x in call.inputs if x[0] not in later]
                    del seg[i]
                    return True
                if other.blocks(call) or call.blocks(other):
                    break
    return False


def _drop_unused(phases: list) -> bool:
    """Remove reads whose values no write of any phase uses (a write merged into a later one loses its
    values to the later write's; a hold buffer is read in one phase and written from in a later one).
    True if anything was removed."""
    used = {id(slot) for segments in phases for seg in segments for call in seg for _, _, slot, _ in call.inputs}
    changed = False
    for seg in (seg for segments in phases for seg in segments):
        for call in list(seg):
            if call.kind == "getReal":
                keep = [slot for slot in call.slots if id(slot) in used]
                if len(keep) != len(call.slots):
                    changed = True
                    call.slots = keep
                    if not keep:
                        seg.remove(call)
    return changed


def _plan(cosim: "CoSimulation") -> Schedule:
    period = math.lcm(*(s.step_multiple for s in cosim.slaves.values()))
    phases, holds, alias = [], {}, {}
    for k in range(period):
        segments = _naive(cosim, k, holds)
        _drop_redundant(segments, alias)
        phases.append(segments)
    while any([_merge(seg) for segments in phases for seg in segments]) or _drop_unused(phases):
        pass
    return Schedule(phases)


_UNTYPED = CFUNCTYPE(c_int)   # an FMI function without argtypes: called with ready-made ctypes arguments
_TRUE = c_int(1)              # noSetFMUStatePriorToCurrentPoint
_TRUE3 = fmi3Boolean(True)    # the same, FMI 3.0 (a C bool)


def _untyped(fmu, name: str):
    """fmpy's function pointer ``name`` of ``fmu``, without fmpy's argtypes.

    Every argument is then passed as the ctypes object it already is (value-reference and value
    arrays, the instance as c_void_p, the count as c_size_t, times as c_double), so no argument is
    converted per call: half the cost of a call on a native FMU (measured 2 us of 4 us for a
    getReal of three values). The arguments' C types are exactly the FMI prototypes' (``Fmi2Instance``,
    ``Fmi3Instance``)."""
    return _UNTYPED(cast(fmu._functions[name], c_void_p).value)


def _bind(phase, cosim: "CoSimulation", where: dict) -> tuple:
    """Planned calls of one phase -> tuples for ``CoSimulation._execute``: fmpy's ctypes function
    pointers, value-reference and value arrays allocated once (a setReal reads the value arrays of the
    getReal calls it takes its values from; ``where``, shared by the phases in order: a hold buffer is
    the value array of a getReal of an earlier phase)."""
    bound = []
    for seg in phase:
        out = []
        for call in seg:
            fmu = call.slave.fmu
            if call.kind == "getReal":
                n = len(call.slots)
                values = (c_double * n)()
                for i, slot in enumerate(call.slots):
                    where[id(slot)] = (values, i)
                fn, args = fmu.raw_get((c_uint * n)(*(s.vr for s in call.slots)), values)
                out.append((_GET, fn, None, args, n, values, None, call.slave, call))
            elif call.kind == "setReal":
                n = len(call.inputs)
                fills = tuple((j, *where[id(slot)], *((None, None) if tr is None else tr))
                              for j, (vr, name, slot, tr) in enumerate(call.inputs))
                values = (c_double * n)()
                fn, args = fmu.raw_set((c_uint * n)(*(vr for vr, *_ in call.inputs)), values)
                out.append((_SET, fn, None, args, n, values, fills, call.slave, call))
            else:
                dt = cosim.step_size * call.multiple if cosim.clock.fixed_step else None   # else per step
                fn, component, tail, terminated = fmu.raw_step()
                out.append((_STEP, fn, component, tail, call.multiple, dt, terminated, call.slave, call))
        bound.append(tuple(out))
    return tuple(bound)


# ---------------------------------------------------------------- observers

class Recorder:
    """Observes chosen variables every ``every`` macro steps; never changes the run.

    An observer of the run (libcosim's term), not part of the coupling: it reads with one getReal per
    component into preallocated ctypes arrays and copies each sample into a preallocated float64 array,
    ``n_samples x n_variables`` (plus the time column): 8 bytes per recorded value and sample.
    """

    def __init__(self, variables: list[tuple[str, str]], every: int):
        self.variables = list(variables)
        self.every = every
        self._groups: list[tuple[str, list[str]]] = []
        self._time = np.empty(0)
        self._data = np.empty((0, len(self.variables)))
        self.count = 0
        self._calls: tuple = ()
        self._slow: tuple = ()
        self._bound_to: CoSimulation | None = None

    def bind(self, cosim: CoSimulation):
        groups: dict[str, list[str]] = {}
        for comp, var in self.variables:
            if comp not in cosim.slaves:
                raise ConfigurationError(f"recorder: unknown component '{comp}'")
            cosim.slaves[comp].variable(var, "recorder")
            groups.setdefault(comp, []).append(var)
        self._groups = list(groups.items())
        self.variables = [(c, v) for c, vs in self._groups for v in vs]

    def start(self, cosim: CoSimulation, n_steps: int):
        """After ``cosim.initialize()``: allocate room for the samples of n_steps macro steps and bind
        the reads to the instances."""
        capacity = n_steps // self.every + 1
        self._time = np.empty(capacity)
        self._data = np.empty((capacity, len(self.variables)))
        self.count = 0
        sample = (c_double * max(1, len(self.variables)))()
        self._sample = np.frombuffer(sample, dtype=np.float64)[:len(self.variables)]
        calls, offset = [], 0
        for comp, names in self._groups:
            n = len(names)
            values = (c_double * n).from_buffer(sample, 8 * offset)
            calls.append((*cosim.reader(comp, names, values), cosim.observed_every(comp)))
            offset += n
        self._calls = tuple(calls)
        # FMUs read between samples too: a slow FMU at its communication points, so that a sample between
        # two of them holds its values of the last one, as the other FMUs see them
        self._slow = tuple(c for c in calls if c[3] > 1)
        self._bound_to = cosim

    def observe(self, cosim: CoSimulation):
        k = cosim.steps_done
        if k % self.every:
            if self._bound_to is cosim:
                for fn, args, slave, every in self._slow:
                    if k % every == 0:
                        self._read(fn, args, slave, cosim)
            return
        if self._bound_to is not cosim:   # not started for this run: start with room to grow
            self.start(cosim, 0)
        for fn, args, slave, every in self._calls:
            if k % every == 0:   # else its values of its last communication point stay in the sample
                self._read(fn, args, slave, cosim)
        i = self.count
        if i == len(self._time):   # more samples than start() planned for: grow by doubling
            self._time = np.resize(self._time, 2 * i + 1)
            self._data = np.resize(self._data, (2 * i + 1, len(self.variables)))
        self._time[i] = cosim.time
        self._data[i] = self._sample
        self.count = i + 1

    @staticmethod
    def _read(fn, args, slave, cosim: CoSimulation):
        mark = slave.logged
        status = fn(*args)
        if status > 1:
            raise _failure(slave, "getReal", status, cosim.time, mark)

    @property
    def time(self) -> np.ndarray:
        return self._time[:self.count]

    @property
    def rows(self) -> np.ndarray:
        """The samples so far, one row per sample (columns as ``variables``)."""
        return self._data[:self.count]

    @property
    def bytes_per_sample(self) -> int:
        return self._data.itemsize * (self._data.shape[1] + 1)

    def columns(self) -> dict[str, np.ndarray]:
        """``time`` and ``Component.variable`` -> the samples so far (views, no copies)."""
        out = {"time": self.time}
        rows = self.rows
        for j, (comp, var) in enumerate(self.variables):
            out[f"{comp}.{var}"] = rows[:, j]
        return out


def run_loop(cosim: CoSimulation, recorder: Recorder, n_steps: int, progress=None) -> None:
    """Initialize, step n_steps macro steps while recording, terminate (always)."""
    compiled = getattr(cosim, "compiled", None)   # the same plan in C, handed in from above (master/cengine.py)
    if compiled is not None and compiled(cosim, recorder, n_steps, progress):
        return
    recorder.bind(cosim)
    cosim.initialize()
    try:
        recorder.start(cosim, n_steps)
        for _ in range(n_steps):
            cosim.propagate()
            recorder.observe(cosim)
            cosim.step()
            if progress is not None:
                progress(1)
        cosim.propagate()
        recorder.observe(cosim)
    finally:
        cosim.terminate()
