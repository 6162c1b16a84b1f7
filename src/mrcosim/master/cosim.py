"""Fixed-step co-simulation of FMI 2.0 co-simulation FMUs on fmpy.

Call order (one run):

1. ``CoSimulation(...)``: read every model description, resolve the
   connections to value references, check types and units, derive the
   stepping order (``order``) and report how algebraic loops were broken
   (``loop_breaks``). Nothing is instantiated yet.
2. ``initialize()``: for each FMU: instantiate, setupExperiment, set
   parameters and start values, enter and exit initialization mode.
3. For each macro step t_k -> t_k + h:
   a. ``propagate()``, for the FMUs due at t_k only (an FMU with a step
      multiple m communicates every m macro steps: between its
      communication points its inputs are not set, so its outputs hold):
      (i) the sources of the loop breaks first take their inputs that come
      from outputs without direct feedthrough (states, already final at
      t_k); (ii) in ``order``, each FMU's inputs are set from the current
      outputs of its sources, direct-feedthrough outputs being re-read
      after their inputs change; the inputs at a loop break take the value
      their source gives after (i), i.e. with the newest states and its
      other inputs of the previous communication point; (iii) the inputs at
      the loop breaks are set once more, so that every input is consistent
      at t_k when the FMUs step and when the recorder reads.
      For the quarter car (loop broken before the Vehicle) this is the
      sampled-controller convention of ``mrcosim.reference``: the
      controller at t_k sees the state at t_k and the body acceleration
      with the damper force at the state of t_k and the current held
      before t_k; the Vehicle then steps, and the recorder reads, with the
      force at the new current.
   b. observers (the recorder) read values at t_k;
   c. ``step()``: Jacobi: every FMU due at t_k steps with the inputs of (a).
      Gauss-Seidel: FMUs step one after the other in ``order`` (FMUs with
      no inputs last); each first takes the newest outputs of the FMUs that
      stepped before it (values at t_k + h, which an FMU then uses as if
      they held at t_k); a multi-rate FMU keeps the inputs of (a).
   An FMU steps every ``step_multiple`` macro steps, with step multiple*h.
4. ``terminate()``: terminate and free every instance (also after errors).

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
  does with its decimation factors. Time is libcosim's clock too (integer
  nanoseconds): t_k = (t0_ns + k*h_ns)/1e9 s, and each doStep gets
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
"""
from __future__ import annotations

import difflib
import math
import shutil
from ctypes import byref
from dataclasses import dataclass, field
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, \
    fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
from fmpy.fmi2 import calloc, free

from ..physics.limits import INT32_MAX, INT32_MIN
from .ssp import SystemStructure

STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]
COUPLINGS = ("gauss-seidel", "jacobi", "jacobi-transfer", "sequential-transfer")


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
    fmu: FMU2Slave | None = None
    unzipdir: str | None = None
    links: list = field(default_factory=list)
    messages: list = field(default_factory=list)
    logged: int = 0     # messages received so far (``messages`` keeps the last 50)

    def load(self):
        if not self.path.is_file():
            raise ConfigurationError(f"component '{self.name}': FMU file {self.path} not found "
                                     f"(build the FMUs with `mrcosim build`)")
        try:
            self.md = read_model_description(str(self.path))
        except Exception as exc:  # fmpy raises bare Exceptions for unreadable archives
            raise ConfigurationError(f"component '{self.name}': cannot read {self.path}: {exc}") from None
        if self.md.coSimulation is None:
            raise ConfigurationError(f"component '{self.name}': {self.path} has no co-simulation interface")
        self.var = {v.name: v for v in self.md.modelVariables}
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}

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

    def instantiate(self, start_time: float, stop_time: float):
        self.unzipdir = extract(str(self.path))
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipdir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=self.name)
        _LOG_ROUTES[self.name] = self
        self.call("instantiate", None, lambda: self.fmu.instantiate(callbacks=_callbacks(), loggingOn=True))
        self.call("setupExperiment", start_time,
                  lambda: self.fmu.setupExperiment(startTime=start_time, stopTime=stop_time))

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
            kind = var.type
            if kind == "Real":
                self.call(f"setReal({name})", time, lambda: self.fmu.setReal(vr, [_real(value, self.name, name)]))
            elif kind in ("Integer", "Enumeration"):
                self.call(f"setInteger({name})", time,
                          lambda: self.fmu.setInteger(vr, [_integer(value, self.name, name)]))
            elif kind == "Boolean":
                if not isinstance(value, bool):
                    raise ConfigurationError(f"component '{self.name}': '{name}' is Boolean, got {value!r}")
                self.call(f"setBoolean({name})", time, lambda: self.fmu.setBoolean(vr, [value]))
            else:
                if not isinstance(value, str):
                    raise ConfigurationError(f"component '{self.name}': '{name}' is a String, got {value!r}")
                self.call(f"setString({name})", time, lambda: self.fmu.setString(vr, [value]))

    def free(self):
        if _LOG_ROUTES.get(self.name) is self:
            _LOG_ROUTES.pop(self.name)
        if self.fmu is not None:
            for fn in (self.fmu.terminate, self.fmu.freeInstance):
                try:
                    fn()
                except Exception:  # already failed; freeing what can be freed is all that is left
                    pass
            self.fmu = None
        if self.unzipdir is not None:
            # fmpy's extract() makes one folder per instance (about 1.1 MB for ours) and never removes it;
            # the FMU's libraries stay mapped, so on Linux the folder can go while they are loaded.
            shutil.rmtree(self.unzipdir, ignore_errors=True)
            self.unzipdir = None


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
                 start_time: float = 0.0, stop_time: float | None = None):
        if coupling not in COUPLINGS:
            raise ConfigurationError(f"coupling must be one of {', '.join(COUPLINGS)}, got {coupling!r}")
        if not (isinstance(step, (int, float)) and step > 0 and math.isfinite(step)):
            raise ConfigurationError(f"communication step must be > 0 s, got {step!r}")
        self.system, self.step_size, self.coupling = system, float(step), coupling
        self.start_time, self.stop_time = float(start_time), stop_time
        self.parameters = parameters
        self.warnings: list[str] = []
        multiples = dict(step_multiples or {})
        self.slaves: dict[str, Slave] = {}
        for comp in system.components:
            if comp.name not in fmus:
                raise ConfigurationError(f"component '{comp.name}' (source {comp.source}) has no FMU file")
            m = multiples.pop(comp.name, 1)
            if isinstance(m, bool) or not isinstance(m, int) or m < 1:
                raise ConfigurationError(f"step multiple of '{comp.name}' must be an integer >= 1, got {m!r}")
            slave = Slave(comp.name, Path(fmus[comp.name]), m)
            slave.load()
            self.slaves[comp.name] = slave
        if multiples:
            raise ConfigurationError(f"step multiples given for unknown component(s) {sorted(multiples)}")
        unknown = sorted(set(parameters) - set(self.slaves))
        if unknown:
            raise ConfigurationError(f"parameters given for unknown component(s) {unknown}; "
                                     f"components: {sorted(self.slaves)}")
        self._resolve_connections()
        self.order, self.loop_breaks = self._derive_order()
        # Gauss-Seidel steps FMUs without inputs (time-driven sources such as the road) last: they gain
        # nothing from stepping first, and their consumers need their values at the START of the step
        # (stepping the road first would hand the vehicle zr(t+h) as zr(t): 1.5 % on the tyre deflection).
        self.gs_order = [n for n in self.order if self.slaves[n].links] + \
                        [n for n in self.order if not self.slaves[n].links]
        self.time = self.start_time
        self.steps_done = 0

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
            if out.type != inp.type:
                raise ConfigurationError(f"{what}: type {out.type} cannot feed type {inp.type}")
            if out.type != "Real":
                raise ConfigurationError(f"{what}: only Real connections are supported, got {out.type}")
            factor, offset = conn.factor, conn.offset
            if (out.unit or None) != (inp.unit or None) and factor is None:
                raise ConfigurationError(f"{what}: unit '{out.unit}' does not match '{inp.unit}' and no "
                                         f"conversion (ssc:LinearTransformation) is declared")
            key = (dst.name, inp.name)
            if key in connected_inputs:
                raise ConfigurationError(f"{what}: input {dst.name}.{inp.name} is already fed by "
                                         f"{connected_inputs[key]}")
            connected_inputs[key] = f"{src.name}.{out.name}"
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
        then exchange values in initialization mode as their tools do; exit initialization mode."""
        if self.coupling == "sequential-transfer" and any(s.step_multiple != 1 for s in self.slaves.values()):
            raise ConfigurationError("coupling 'sequential-transfer' is single-rate: step multiples must be 1")
        try:
            for name in self.order:
                slave = self.slaves[name]
                slave.instantiate(self.start_time, self.stop_time)
                slave.set_values(self.parameters.get(name, {}), self.start_time)
                slave.call("enterInitializationMode", self.start_time, slave.fmu.enterInitializationMode)
            if self.coupling == "jacobi-transfer":
                for _ in range(len(self.slaves)):
                    self._transfer_snapshot(initializing=True)
            elif self.coupling == "sequential-transfer":
                self._transfer_sequential()
            for name in self.order:
                slave = self.slaves[name]
                slave.call("exitInitializationMode", self.start_time, slave.fmu.exitInitializationMode)
        except Exception:
            self.terminate()
            raise

    def _set_inputs(self, slave: Slave, only: str | None = None):
        """Set slave's inputs from its sources; only="state": those fed by outputs without
        direct feedthrough, only="delayed": those at a loop break."""
        for link in slave.links:
            src = link.source
            if only == "delayed" and not link.delayed:
                continue
            pick = range(len(link.outputs)) if only != "state" else [j for j, s in enumerate(link.state) if s]
            if not pick:
                continue
            source_vrs = [link.source_vrs[j] for j in pick] if only == "state" else link.source_vrs
            dest_vrs = [link.dest_vrs[j] for j in pick] if only == "state" else link.dest_vrs
            values = src.call("getReal", self.time, lambda: src.fmu.getReal(source_vrs))
            values = [v * link.factors[j] + link.offsets[j] for v, j in zip(values, pick)]
            for vr, value in zip(dest_vrs, values):
                if not math.isfinite(value):
                    name = next(n for n, r in slave.vr.items() if r == vr)
                    raise CoSimulationError(f"non-finite value {value!r} for input {slave.name}.{name} from "
                                            f"{src.name} at t = {self.time:.9g} s", slave.name, self.time)
            slave.call("setReal", self.time, lambda: slave.fmu.setReal(dest_vrs, values))

    def propagate(self):
        """Make the inputs of the FMUs due at t_k consistent at t_k (module docstring, 3a)."""
        if self.coupling in ("jacobi-transfer", "sequential-transfer"):
            return   # these couplings transfer inside step() (module docstring)
        due = [self.slaves[n] for n in self.order if self._due(self.slaves[n])]
        breaks = {link.source.name for s in due for link in s.links if link.delayed}
        for slave in due:
            if slave.name in breaks:
                self._set_inputs(slave, "state")
        for slave in due:
            self._set_inputs(slave)
        for slave in due:
            if any(link.delayed for link in slave.links):
                self._set_inputs(slave, "delayed")

    def _due(self, slave: Slave) -> bool:
        return self.steps_done % slave.step_multiple == 0

    def step(self):
        t, h = self.time, self.step_size
        if self.coupling == "jacobi-transfer":
            self._transfer_snapshot()
        for name in (self.gs_order if self.coupling == "gauss-seidel" else self.order):
            slave = self.slaves[name]
            if not self._due(slave):
                continue
            if self.coupling == "gauss-seidel" and slave.step_multiple == 1:
                # A multi-rate FMU takes its inputs once per communication point, in propagate(),
                # so that its outputs hold between its communication points.
                self._set_inputs(slave)
            dt = h * slave.step_multiple if self.coupling != "jacobi-transfer" else \
                self._clock(self.steps_done + slave.step_multiple) - t
            slave.call("doStep", t, lambda: slave.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=dt))
        self.steps_done += 1
        self.time = self._clock(self.steps_done)
        if self.coupling == "sequential-transfer":
            self._transfer_sequential()

    # ---------------------------------------------------------- transfer couplings (module docstring)
    def _clock(self, k: int) -> float:
        """Time of macro step k, s. jacobi-transfer: libcosim's clock, integer nanoseconds."""
        if self.coupling != "jacobi-transfer":
            return self.start_time + k * self.step_size
        return (round(self.start_time * 1e9) + k * round(self.step_size * 1e9)) / 1e9

    def _checked(self, slave: Slave, vr: int, value: float, src: Slave) -> float:
        if not math.isfinite(value):
            name = next(n for n, r in slave.vr.items() if r == vr)
            raise CoSimulationError(f"non-finite value {value!r} for input {slave.name}.{name} from "
                                    f"{src.name} at t = {self.time:.9g} s", slave.name, self.time)
        return value

    def _transfer_snapshot(self, initializing: bool = False):
        """libcosim: read every transferred output first, then set every input."""
        pending = []
        for slave in self.slaves.values():
            for link in slave.links:
                src = link.source
                period = math.lcm(src.step_multiple, slave.step_multiple)
                if not initializing and self.steps_done % period:
                    continue
                values = src.call("getReal", self.time, lambda: src.fmu.getReal(link.source_vrs))
                pending.append((slave, link, [v * f + o for v, f, o in zip(values, link.factors, link.offsets)]))
        for slave, link, values in pending:
            values = [self._checked(slave, vr, v, link.source) for vr, v in zip(link.dest_vrs, values)]
            slave.call("setReal", self.time, lambda: slave.fmu.setReal(link.dest_vrs, values))

    def _transfer_sequential(self):
        """fmpy container: connection by connection in SSD order, get then set."""
        for conn in self.system.connections:
            src, dst = self.slaves[conn.start_element], self.slaves[conn.end_element]
            svr, dvr = [src.vr[conn.start_connector]], [dst.vr[conn.end_connector]]
            value = src.call("getReal", self.time, lambda: src.fmu.getReal(svr))[0]
            if conn.factor is not None:
                value = value * conn.factor + (conn.offset or 0.0)
            value = self._checked(dst, dvr[0], value, src)
            dst.call("setReal", self.time, lambda: dst.fmu.setReal(dvr, [value]))

    def get(self, component: str, names: list[str]) -> list[float]:
        slave = self.slaves[component]
        vrs = [slave.variable(n, "recorder").valueReference for n in names]
        return slave.call("getReal", self.time, lambda: slave.fmu.getReal(vrs))

    def terminate(self):
        for slave in self.slaves.values():
            slave.free()


class Recorder:
    """Observes chosen variables every ``every`` macro steps; never changes the run."""

    def __init__(self, variables: list[tuple[str, str]], every: int):
        self.variables = list(variables)
        self.every = every
        self.time: list[float] = []
        self.rows: list[list[float]] = []
        self._groups: list[tuple[str, list[str]]] = []

    def bind(self, cosim: CoSimulation):
        groups: dict[str, list[str]] = {}
        for comp, var in self.variables:
            if comp not in cosim.slaves:
                raise ConfigurationError(f"recorder: unknown component '{comp}'")
            cosim.slaves[comp].variable(var, "recorder")
            groups.setdefault(comp, []).append(var)
        self._groups = list(groups.items())
        self.variables = [(c, v) for c, vs in self._groups for v in vs]

    def observe(self, cosim: CoSimulation):
        if cosim.steps_done % self.every:
            return
        row = []
        for comp, names in self._groups:
            row += cosim.get(comp, names)
        self.time.append(cosim.time)
        self.rows.append(row)

    def columns(self) -> dict[str, list[float]]:
        out = {"time": list(self.time)}
        for j, (comp, var) in enumerate(self.variables):
            out[f"{comp}.{var}"] = [row[j] for row in self.rows]
        return out


def run_loop(cosim: CoSimulation, recorder: Recorder, n_steps: int, progress=None) -> None:
    """Initialize, step n_steps macro steps while recording, terminate (always)."""
    recorder.bind(cosim)
    cosim.initialize()
    try:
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
