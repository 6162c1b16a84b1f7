"""From a scenario to results: resolve parameters, run every case, compute KPIs.

``run(scenario) -> Result`` is the Python API; ``mrcosim run`` wraps it.
Every input is validated for every case before the first FMU is stepped, so
bad input fails fast and writes nothing: the scenario, the system, the
output folder (``results.check_output``) and every FMU parameter value, the
last by instantiating and initializing each distinct (FMU, values) of every
run once (``check_parameter_ranges``: the FMU's own range checks, whatever
its flavour or vendor). A lone run (one case, one seed) whose FMUs initialize
apart goes on with the instances its check made, so each FMU is instantiated
once, as a run without the check would (``CoSimulation.initializes_apart``).

Ctrl-C (SIGINT) during ``run`` only asks to stop (``interruptible``): the
run in progress stops at its next communication point and is kept as
incomplete ("interrupted by the user at t = ... s"), the finished runs are
kept, the cases not started are not run; the results are written if ``out``
was given, then ``RunInterrupted`` (a KeyboardInterrupt carrying the Result)
is raised. A second Ctrl-C interrupts at once, wherever Python is.
"""
from __future__ import annotations

import contextlib
import math
import signal
import sys
import threading
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import metrics
from ..build import DEFAULT_OUT, all_specs, build_all
from ..spec import codes_text, selector_name
from .cosim import ConfigurationError, CoSimulation, CoSimulationError, Recorder, integer_range, run_loop, value_kind
from .engines import ContainerRun
from .me import MeSolver
from .bindings import beneath, parameter_bindings
from .plausibility import checked_recorder
from .scenario import SET_MARKER, Scenario, Value, load_scenario
from .ssp import SystemStructureError, read_ssd

KPI_SIGNALS = {"body_acceleration": "Vehicle.body_acceleration",
               "suspension_deflection": "Vehicle.suspension_deflection",
               "tyre_deflection": "Vehicle.tyre_deflection"}


@dataclass
class CaseResult:
    name: str
    seed: int | None
    parameters: dict
    columns: dict[str, np.ndarray]
    kpis: dict[str, float]
    complete: bool
    error: str | None = None
    wall_time: float = 0.0
    kpi_errors: dict[str, str] = field(default_factory=dict)   # KPI -> why it could not be computed

    @property
    def label(self) -> str:
        return self.name if self.seed is None else f"{self.name}-seed{self.seed}"


@dataclass
class Result:
    scenario: Scenario
    runs: list[CaseResult]
    order: list[str]
    loop_breaks: list[str]
    warnings: list[str] = field(default_factory=list)
    interrupted: bool = False      # Ctrl-C: the runs after the interrupted one were not started

    @property
    def complete(self) -> bool:
        return all(r.complete for r in self.runs)

    def case_names(self) -> list[str]:
        return [c.name for c in self.scenario.cases]

    def runs_of(self, case: str) -> list[CaseResult]:
        return [r for r in self.runs if r.name == case]

    def kpi_stats(self, case: str) -> dict[str, tuple[float, float, int]]:
        """KPI -> (mean, sample standard deviation, number of seeds) over the complete runs of a case."""
        runs = [r for r in self.runs_of(case) if r.complete]
        out = {}
        for key in (runs[0].kpis if runs else {}):
            values = np.array([r.kpis[key] for r in runs])
            out[key] = (float(values.mean()), float(values.std(ddof=1)) if len(values) > 1 else 0.0, len(values))
        return out


def fmu_paths(system, fmu_dir: Path | None) -> dict[str, Path]:
    """FMU file per component; builds the project's FMUs if the default folder lacks them."""
    folder = Path(fmu_dir) if fmu_dir else DEFAULT_OUT
    paths = {c.name: folder / c.fmu_name for c in system.components}
    missing = [p for p in paths.values() if not p.is_file()]
    if missing and fmu_dir is None:
        ours = set(all_specs())
        needed = sorted({p.stem for p in missing} & ours)
        if needed:
            build_all(folder, needed)
    return paths


def resolve_parameters(cosim: CoSimulation, case_params: dict[str, dict[str, Value]], case: str) -> dict:
    """Check each value against the FMU (variable exists, unit matches) -> plain values per component."""
    specs = all_specs()
    out = {}
    for comp, values in case_params.items():
        if comp not in cosim.slaves:
            where = next(iter(values.values())).origin.rsplit(".parameter", 1)[0] if values else f"'{comp}'"
            raise ConfigurationError(f"case '{case}': {where}: no component '{comp}' in the system; "
                                     f"components: {sorted(cosim.slaves)}")
        slave = cosim.slaves[comp]
        resolved = {}
        marker = values.get(SET_MARKER)
        spec = specs.get(Path(slave.path).stem)
        if marker is not None:
            set_kind, set_variant = marker.value
            if spec is not None and set_kind != spec.kind:
                raise ConfigurationError(f"case '{case}': {marker.origin}: the set is for a {set_kind}, but "
                                         f"component '{comp}' is a {spec.kind}")
            if spec is not None and spec.variant_key and spec.variant_key not in values \
                    and set_variant in spec.variants:
                resolved[spec.variant_key] = set_variant
        for name, val in values.items():
            if name == SET_MARKER:
                continue
            var = slave.variable(name, f"case '{case}': {val.origin}")
            if var.causality not in ("parameter", "input"):
                raise ConfigurationError(f"case '{case}': {val.origin}: {comp}.{name} is an {var.causality}; "
                                         f"only parameters and inputs take values")
            if val.unit is not None and value_kind(var) == "Real" and val.unit != (var.unit or "1"):
                raise ConfigurationError(f"case '{case}': {val.origin}: unit '{val.unit}' given, but "
                                         f"{comp}.{name} is in '{var.unit}' (no conversion is applied)")
            if name in slave.choices:   # a selector: a name (scenarios) or its code (an SSD binding) -> the name
                try:
                    resolved[name] = selector_name(name, slave.choices[name], val.value)
                except ValueError:
                    raise ConfigurationError(f"case '{case}': {val.origin}: {comp}.{name} = {val.value!r} is not "
                                             f"one of its names or codes ({codes_text(slave.choices[name])})") from None
                continue
            _check_type(val, var, f"case '{case}': {val.origin}: {comp}.{name}")
            resolved[name] = val.value
        out[comp] = resolved
    return out


def _check_type(val: Value, var, what: str) -> None:
    """The value fits the FMU variable's type (checked before anything runs)."""
    value = val.value
    kind = value_kind(var)
    if kind == "Real":
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    elif kind in ("Integer", "Enumeration"):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and float(value).is_integer()
    elif kind == "Boolean":
        ok = isinstance(value, bool)
    elif kind != "String":
        raise ConfigurationError(f"{what} is a {var.type}: the master sets no value of that type")
    else:
        ok = isinstance(value, str)
    if not ok:
        raise ConfigurationError(f"{what} is {var.type}, got {value!r}")
    if kind in ("Integer", "Enumeration"):
        low, high = integer_range(var)
        if not low <= value <= high:
            width = "Integer (32-bit)" if var.type in ("Integer", "Enumeration") else var.type
            raise ConfigurationError(f"{what} is an FMI {width}: {value!r} is outside [{low}, {high}] and would wrap")


def _vehicle_constants(cosim: CoSimulation, params: dict) -> tuple[float, float]:
    """kt (N/m) and static tyre load (N) of the Vehicle, from the run's parameters or FMU defaults."""
    slave = cosim.slaves.get("Vehicle")
    if slave is None:
        raise ConfigurationError("KPIs need a component named 'Vehicle'")
    given = params.get("Vehicle", {})

    def value(name):
        return float(given.get(name, slave.variable(name, "KPIs").start))
    return value("kt"), (value("ms") + value("mu")) * 9.80665


def _kpis(columns, scenario: Scenario, kt, static_load) -> tuple[dict[str, float], dict[str, str]]:
    """(KPIs, {KPI: why it could not be computed}) of a finished run (metrics.kpi_values)."""
    signals = {k: np.asarray(columns[v]) for k, v in KPI_SIGNALS.items() if v in columns}
    if len(signals) < len(KPI_SIGNALS):
        return {}, {}
    t = np.asarray(columns["time"])
    if t.size < 2 or t[-1] <= scenario.experiment.warmup:
        return {}, {}
    return metrics.kpi_values(t, signals, warmup=scenario.experiment.warmup, kt=kt, static_load=static_load)


def kpi_error(failures: dict[str, str]) -> str:
    """One line naming each KPI that could not be computed and why (KPIs with the same reason together)."""
    by_reason: dict[str, list[str]] = {}
    for name, reason in failures.items():
        by_reason.setdefault(" ".join(reason.split()), []).append(name)
    return "; ".join(f"KPI {', '.join(names)} not computed: {reason}" for reason, names in by_reason.items())


def _ssd_bindings(scenario: Scenario, paths: dict) -> tuple[dict, dict]:
    """The SSD's bindings and each bound component's variant key (bindings.beneath)."""
    try:
        bound = parameter_bindings(scenario.system_path)
    except SystemStructureError as exc:
        raise ConfigurationError(str(exc)) from None
    specs = all_specs()
    keys = {comp: specs[Path(paths[comp]).stem].variant_key for comp in bound
            if comp in paths and Path(paths[comp]).stem in specs}
    return bound, keys


def _check_archives(paths: dict[str, Path]) -> None:
    """No FMU is extracted before its entry names are checked (mrcosim.archive)."""
    from ..archive import ArchiveError, check_archive
    for comp, path in paths.items():
        if Path(path).is_file():
            try:
                check_archive(path)
            except ArchiveError as exc:
                raise ConfigurationError(f"component '{comp}': {exc}") from None


def prepare(scenario: Scenario, fmu_dir=None):
    """Everything that can fail on bad input, for every run, before anything runs."""
    try:
        system = read_ssd(scenario.system_path)
    except SystemStructureError as exc:
        raise ConfigurationError(str(exc)) from None
    paths = fmu_paths(system, fmu_dir)
    _check_archives(paths)
    bound, variant_keys = _ssd_bindings(scenario, paths)   # the SSD's ParameterBindings, beneath the scenario (bindings.py)
    record = [tuple(r.split(".", 1)) for r in scenario.record]
    for comp, var in record:
        if not any(c.name == comp for c in system.components):
            raise ConfigurationError(f"{scenario.path}: record: unknown component '{comp}' in '{comp}.{var}'")
    plans = []
    exp = scenario.experiment
    names = [c.name for c in system.components]
    unknown = sorted(set(exp.interfaces) - set(names))
    if unknown:
        raise ConfigurationError(f"{scenario.path}: experiment.interfaces: unknown component(s) {unknown}; "
                                 f"components: {names}")
    interfaces = exp.interface_of(names)
    solver = MeSolver(exp.me_solver, exp.me_substeps, exp.me_tolerance)
    for case in scenario.cases:
        for seed in (exp.seeds or (None,)):
            params = beneath(bound, case.parameters, variant_keys)
            if seed is not None:
                params.setdefault("Road", {})["seed"] = Value(seed, None, "experiment.seeds")
            cosim = CoSimulation(system, paths, {}, exp.step, coupling=exp.coupling,
                                 step_multiples=exp.step_multiples, stop_time=exp.stop_time,
                                 interfaces=interfaces, me_solver=solver, clock=exp.clock)
            cosim.parameters = resolve_parameters(cosim, params, case.name)
            if cosim.me_names and exp.engine == "container":
                raise ConfigurationError(f"{scenario.path}: experiment.engine: the container engine runs "
                                         f"co-simulation FMUs only; {', '.join(cosim.me_names)} are Model Exchange "
                                         f"(experiment.interface): use engine \"master\"")
            if exp.engine == "compiled" and not cosim.me_names:   # run_loop executes the plan in C (cengine.py);
                # an ME system is integrated in Python (master/me.py): those runs take the Python master
                from .cengine import run_compiled
                cosim.compiled = run_compiled
            if exp.engine == "container":   # the same run inside fmpy's container FMU (master/engines.py)
                try:
                    cosim = ContainerRun(cosim, record)
                except ConfigurationError as exc:
                    where = scenario.path if scenario.path is not None else f"scenario '{scenario.name}'"   # an .ssp
                    raise ConfigurationError(f"{where}: experiment.engine: {exc}") from None
            recorder = Recorder(record, exp.record_every)
            if exp.check_plausibility:
                recorder = checked_recorder(recorder)   # divergence detection: master/plausibility.py
            recorder.bind(cosim)
            plans.append((case, seed, cosim, recorder))
    return system, plans


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped ``run``; ``result`` holds the finished runs and the interrupted one (incomplete)."""

    def __init__(self, result: Result):
        super().__init__("interrupted by the user")
        self.result = result


class StopRequest:
    """Set by the SIGINT handler of ``interruptible``; checked by the run loop at every communication point."""

    def __init__(self):
        self.requested = False


class _Interrupted(Exception):
    """Raised from the per-step callback inside run_loop (which then terminates the FMUs)."""


@contextlib.contextmanager
def interruptible():
    """While inside: the first SIGINT sets ``StopRequest.requested`` (no exception anywhere, so none can land
    inside an FMU's Python and come back as an FMU error); a second one raises KeyboardInterrupt as usual.
    Outside the main thread signals cannot be handled: then Ctrl-C behaves as Python's default."""
    stop = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def handler(signum, frame):
        stop.requested = True
        signal.signal(signal.SIGINT, signal.default_int_handler)
    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)


def check_parameter_ranges(plans, checked: set | None = None) -> None:
    """Instantiate and initialize each distinct (component, FMU, values) of every run once, then free it, so
    that a value only the FMU checks (a range, say ``ms = -1``) fails before the first run steps.
    ConfigurationError naming the run, the FMU and its message. ``checked``: the keys that passed in earlier
    calls on the same FMU files (a sweep worker's, sweep/point.py), skipped and added to.

    A plan whose ``cosim.reuse_checked`` is set (``run()`` sets it on a lone plan) and whose FMUs initialize
    apart (``CoSimulation.initializes_apart``) keeps its checked instances, initialized (``Slave.ready``):
    its run goes on from them instead of making each FMU again (issue 17: a second instantiation of every
    FMU was a fifth of a 10 s run's CPU). ``release_checked`` frees what no run took."""
    seen = set() if checked is None else checked
    try:
        for case, seed, cosim, _ in plans:
            keep = getattr(cosim, "reuse_checked", False) and cosim.initializes_apart()
            for name, slave in cosim.slaves.items():
                values = cosim.parameters.get(name, {})
                key = (name, str(slave.path), repr(sorted(values.items())), cosim.start_time, cosim.stop_time)
                if key in seen:
                    continue
                label = case.name if seed is None else f"{case.name}-seed{seed}"
                try:
                    slave.instantiate(cosim.start_time, cosim.stop_time)
                    slave.set_values(values, cosim.start_time)
                    slave.call("enterInitializationMode", cosim.start_time, slave.fmu.enterInitializationMode)
                    slave.call("exitInitializationMode", cosim.start_time, slave.fmu.exitInitializationMode)
                except CoSimulationError as exc:
                    raise ConfigurationError(f"case '{label}': {exc} (checked before any run started)") from None
                else:
                    seen.add(key)
                    slave.ready = keep
                finally:
                    if not slave.ready:
                        slave.free()
    except BaseException:
        release_checked(plans)
        raise


def release_checked(plans) -> None:
    """Free the instances ``check_parameter_ranges`` kept for a run that did not take them (an error, Ctrl-C
    before the run, the output folder's lock held by another run)."""
    for _, _, cosim, _ in plans:
        for slave in getattr(cosim, "slaves", {}).values():
            if slave.ready:
                slave.free()


def run(source, *, overrides: list[str] | None = None, fmu_dir=None, out=None,
        progress: bool = False, checked: set | None = None, plots: bool = False) -> Result:
    """Run a scenario (path, dict or Scenario) and return its Result; write files if ``out`` is given.

    Ctrl-C: RunInterrupted (module docstring); ``out`` unusable or a disk error: results.OutputError (after
    the runs, with the Result as its ``result``). ``checked``: see ``check_parameter_ranges``. ``plots``: the
    PNG plots too (results.write_results)."""
    from .results import OutputError, check_output, output_lock, write_results
    scenario = source if isinstance(source, Scenario) else load_scenario(source, overrides)
    if out is not None:
        check_output(Path(out))
    from . import unpacked
    # unpacked.scope: each FMU extracted once for the range checks and every run (master/unpacked.py)
    with interruptible() as stop, unpacked.scope():
        system, plans = prepare(scenario, fmu_dir)
        if len(plans) == 1 and isinstance(plans[0][2], CoSimulation):   # its run follows the check at once
            plans[0][2].reuse_checked = True
        try:
            check_parameter_ranges(plans, checked)
            with output_lock(Path(out)) if out is not None else contextlib.nullcontext():
                result = _run_plans(scenario, plans, stop, progress)
                if out is not None and result.runs:   # interrupted before the first step: nothing replaces the old
                    try:
                        write_results(result, Path(out), plots)
                    except OutputError as exc:
                        exc.result = result   # a full disk loses the files, not what was computed
                        raise
        finally:
            release_checked(plans)
    if result.interrupted:
        raise RunInterrupted(result)
    return result


def _run_plans(scenario: Scenario, plans, stop: StopRequest, progress: bool) -> Result:
    exp = scenario.experiment
    bar = None
    if progress and sys.stderr is not None and sys.stderr.isatty():   # tqdm(disable=None) shows nothing elsewhere
        from tqdm import tqdm
        # delay: no bar for runs shorter than 2 s; disable=None: none when stderr is not a terminal
        bar = tqdm(total=exp.n_steps * len(plans), unit="step", delay=2.0, leave=False,
                   desc=scenario.name, disable=None, mininterval=0.5)

    def each_step(n):   # run_loop calls it once per macro step: the communication point to stop at
        if stop.requested:
            raise _Interrupted
        if bar is not None:
            bar.update(n)
    runs = []
    first = plans[0][2]
    interrupted = stop.requested
    try:
        for case, seed, cosim, recorder in plans:
            if interrupted:
                break
            start = _time.perf_counter()
            error = None
            try:
                run_loop(cosim, recorder, exp.n_steps, progress=each_step)
            except (_Interrupted, KeyboardInterrupt):
                interrupted = True
            except CoSimulationError as exc:
                # a second Ctrl-C inside an FMU's Python comes back as an FMU error: it is the user's
                interrupted = stop.requested
                error = None if interrupted else str(exc)
            if interrupted:
                error = f"interrupted by the user at t = {cosim.time:.9g} s"
            columns = {k: np.asarray(v, dtype=float) for k, v in recorder.columns().items()}
            kpis, failures = {}, {}
            if error is None and "Vehicle" in cosim.slaves:   # KPIs are the quarter car's; a rig has none
                kt, static = _vehicle_constants(cosim, cosim.parameters)
                kpis, failures = _kpis(columns, scenario, kt, static)
                if failures:   # the run finished: kept with the KPIs that could be computed, but not complete
                    error = kpi_error(failures)
            runs.append(CaseResult(case.name, seed, cosim.parameters, columns, kpis, error is None, error,
                                   _time.perf_counter() - start, failures))
    finally:
        if bar is not None:
            bar.close()
    return Result(scenario, runs, first.order, first.loop_breaks, list(first.warnings), interrupted)
