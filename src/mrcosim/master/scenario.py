"""Scenarios: TOML files that say what to simulate (not how the FMUs connect).

A scenario names the system structure, the variant and parameters of each
component, the experiment and one or more cases::

    [scenario]
    name = "passive-linear"
    description = "..."
    provenance = "..."            # optional: where the numbers come from
    system = "quarter-car"        # models/quarter-car.ssd, or a path relative to this file

    [experiment]
    stop_time = 10.0              # s
    step = 0.001                  # s, communication step
    output_interval = 0.001       # s, multiple of step (default: step)
    warmup = 1.0                  # s excluded from the KPIs (default 0)
    coupling = "jacobi"           # default (docs/convergence.md); or "gauss-seidel", "jacobi-transfer" (libcosim),
                                  # "sequential-transfer" (fmpy container)
    clock = "product"             # how the master counts time (master/clock.py): "product" t0 + k*h, each doStep
                                  # m*h (default, and fmpy's); "sum" t0 plus a running sum of h, each doStep
                                  # t_k+m - t_k, ending at stop_time (OMSimulator's); "sum-h" the running sum,
                                  # each doStep m*h (ecos's); "nanoseconds" integer ns (libcosim's, the default
                                  # of jacobi-transfer). Only the last bits of t differ, but an FMU's branch
                                  # can amplify them: to get a host's numbers bit for bit, take its clock
    seeds = [1, 2, 3]             # optional: every case once per Road.seed
    check_plausibility = true     # default: stop a run whose signals leave the bounds declared with the
                                  # ports as diverged (mrcosim.spec, master/plausibility.py)
    engine = "compiled"           # default: the master's plan executed in C (master/cengine.py); "master":
                                  # the Python master, the readable reference; "container": the same coupling
                                  # inside fmpy's container FMU (master/engines.py); all give the same numbers
    interface = "cs"              # default interface of every FMU: "cs" co-simulation, "me" Model Exchange
                                  # (the master integrates all ME FMUs with one solver: master/me.py; the
                                  # Python master runs them, whatever engine says; `mrcosim run --interface`)
    me_solver = "rk4"             # ME only: "rk4" (default), "euler" (fixed sub-steps) or "cvode" (variable)
    me_substeps = 1               # rk4/euler: sub-steps per communication step (default 1)
    me_tolerance = 1e-8           # cvode: relative tolerance (default 1e-8)
    [experiment.step_multiples]   # optional multi-rate: FMU -> integer multiple of step (ME FMUs: 1)
    Controller = 1
    [experiment.interfaces]       # optional per FMU, over experiment.interface
    Vehicle = "me"

    [components.Damper]           # applies to every case
    parameter_set = "damper-tanh-reading-a"      # models/*.toml
    parameters = { "lag.time_constant" = { value = 0.005, unit = "s" } }

    [[cases]]
    name = "passive"
    components.Controller.parameters = { variant = "passive" }

Parameter values are SI, in the unit the FMU declares; a value written as
``{ value = ..., unit = "..." }`` must name exactly that unit. Every error
names the file and the key.

Limits (checked here, before anything runs; ``mrcosim.physics.limits`` for
the FMI ones):

- integers that reach an FMU Integer (``seeds``) are 32-bit (FMI 2.0);
  a larger one would wrap silently (seed 2**32 + 1 is seed 1);
- a step multiple must divide the run's number of steps: otherwise the
  FMU's last step would end past ``stop_time`` (doStep beyond the stop time
  given to setupExperiment);
- one run takes at most ``MAX_STEPS_PER_RUN`` macro steps, and the recorded
  values of all runs (kept in memory until written) at most
  ``MAX_RECORDED_BYTES`` (estimate: ``RECORDED_BYTES_PER_VALUE`` per value).
"""
from __future__ import annotations

import copy
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ..physics.limits import INT32_MAX, INT32_MIN
from .clock import CLOCKS, default_clock
from ..physics.params import ParameterSetError, load_parameter_set, models_dir

SCENARIO_KEYS = {"scenario", "experiment", "components", "cases", "record", "comparison"}
COMPARISON_KEYS = {"baseline", "source", "reference"}
HEAD_KEYS = {"name", "description", "provenance", "system"}
EXPERIMENT_KEYS = {"stop_time", "step", "output_interval", "warmup", "coupling", "clock", "seeds", "step_multiples",
                   "check_plausibility", "engine", "interface", "interfaces", "me_solver", "me_substeps",
                   "me_tolerance"}
INTERFACES = ("cs", "me")   # see master/cosim.py
ME_SOLVERS = ("rk4", "euler", "cvode")   # see master/me.py
COMPONENT_KEYS = {"parameter_set", "parameters"}
CASE_KEYS = {"name", "description", "components"}
COUPLINGS = ("gauss-seidel", "jacobi", "jacobi-transfer", "sequential-transfer")  # see master/cosim.py
ENGINES = ("compiled", "master", "container")  # see master/cengine.py, master/engines.py
SET_MARKER = "@parameter_set"
DEFAULT_RECORD = (
    "Road.road_height", "Vehicle.body_displacement", "Vehicle.body_velocity", "Vehicle.body_acceleration",
    "Vehicle.wheel_displacement", "Vehicle.wheel_velocity", "Vehicle.suspension_deflection",
    "Vehicle.suspension_velocity", "Vehicle.tyre_deflection", "Damper.damper_force", "Damper.applied_current",
    "Controller.current",
)

MAX_STEPS_PER_RUN = 20_000_000
"""Macro steps of one run: 5000 s at 0.25 ms. At the measured 50-100 us per macro step of the four
quarter-car FMUs (tools/bench.py) this is 17-35 min of one core; anything longer is a typo
(``stop_time = 1e9``) rather than a study, and would run for years before failing."""
RECORDED_BYTES_PER_VALUE = 40
"""Memory of one recorded value until the results are written: a Python float in the recorder's row
(24 B object + 8 B list slot) and its float64 copy in the result columns (8 B)."""
MAX_RECORDED_BYTES = 4 * 2**30
"""Recorded values of all runs of a scenario (the master keeps them all until it writes): 4 GiB, a
quarter of a 16 GB laptop. Record less (``record``), less often (``output_interval``) or run fewer cases."""


class ScenarioError(ValueError):
    """The scenario is invalid; the message names the file and the key."""


@dataclass(frozen=True)
class Value:
    value: object
    unit: str | None        # None: the FMU's declared unit is implied
    origin: str             # where it was set: "file: key" or "parameter set NAME"


@dataclass
class Case:
    name: str
    description: str
    parameters: dict[str, dict[str, Value]]   # component -> variable -> value


@dataclass
class Experiment:
    stop_time: float
    step: float
    output_interval: float
    warmup: float
    coupling: str
    seeds: tuple[int, ...] | None
    step_multiples: dict[str, int]
    check_plausibility: bool = True
    engine: str = "compiled"
    interface: str = "cs"
    interfaces: dict[str, str] = field(default_factory=dict)
    me_solver: str = "rk4"
    me_substeps: int = 1
    me_tolerance: float = 1e-8
    clock: str = "product"    # master/clock.py; load_scenario gives the coupling's default when none is named

    def interface_of(self, names) -> dict[str, str]:
        """Component -> "cs" or "me" for the components ``names``."""
        return {n: self.interfaces.get(n, self.interface) for n in names}

    @property
    def n_steps(self) -> int:
        return round(self.stop_time / self.step)

    @property
    def record_every(self) -> int:
        return round(self.output_interval / self.step)


@dataclass
class Comparison:
    """Published values to set beside ours, and the case relative reductions are taken against."""
    baseline: str | None
    source: str
    reference: dict[str, dict[str, float]]   # case -> KPI -> value (SI)


@dataclass
class Scenario:
    name: str
    description: str
    provenance: str
    system_path: Path
    experiment: Experiment
    cases: list[Case]
    record: tuple[str, ...]
    comparison: "Comparison | None" = None
    path: Path | None = None
    raw: dict = field(default_factory=dict, repr=False)


# Scenario and case names become folder names (out/<scenario>/<case>[-seedN]): a plain file-name alphabet,
# no leading '.', bounded length, so that no name can point elsewhere ('/abs', '../x') or hide.
SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}")


def _safe_name(origin: str, key: str, name) -> str:
    if not isinstance(name, str) or not SAFE_NAME.fullmatch(name):
        shown = repr(name) if len(repr(name)) <= 120 else repr(name)[:117] + "..."
        raise _err(origin, key, f"expected a name of at most 100 letters, digits, '-', '_' or '.', starting "
                                f"with a letter or digit (it names the output folder), got {shown}")
    return name


def _err(origin: str, key: str, message: str) -> ScenarioError:
    return ScenarioError(f"{origin}: key '{key}': {message}")


def _number(origin, key, value, *, positive=False, nonnegative=False, unit="s") -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _err(origin, key, f"expected a finite number ({unit}), got {value!r}")
    if positive and value <= 0:
        raise _err(origin, key, f"expected a number > 0 ({unit}), got {value!r}")
    if nonnegative and value < 0:
        raise _err(origin, key, f"expected a number >= 0 ({unit}), got {value!r}")
    return float(value)


def _multiple(a: float, b: float) -> bool:
    ratio = a / b
    if not math.isfinite(ratio):   # b = 5e-324: no whole multiple a run could take
        return False
    n = round(ratio)
    return n >= 1 and abs(n * b - a) <= 1e-9 * max(a, b)


def _unknown(origin, prefix, table: dict, allowed: set):
    extra = sorted(set(table) - allowed)
    if extra:
        where = f"{prefix}.{extra[0]}" if prefix else extra[0]
        raise _err(origin, where, f"unknown key; allowed here: {', '.join(sorted(allowed))}")


def _parameters(origin: str, prefix: str, table) -> dict[str, dict[str, Value]]:
    """Parse a [components] table into component -> variable -> Value."""
    if not isinstance(table, dict):
        raise _err(origin, prefix, "expected a table of components")
    out: dict[str, dict[str, Value]] = {}
    for comp, body in table.items():
        key = f"{prefix}.{comp}"
        if not isinstance(body, dict):
            raise _err(origin, key, "expected a table with parameter_set and/or parameters")
        _unknown(origin, key, body, COMPONENT_KEYS)
        values: dict[str, Value] = {}
        if "parameter_set" in body:
            name = body["parameter_set"]
            if not isinstance(name, str):
                raise _err(origin, f"{key}.parameter_set", f"expected the name of a set in models/, got {name!r}")
            try:
                pset = load_parameter_set(name)
            except ParameterSetError as exc:
                raise _err(origin, f"{key}.parameter_set", str(exc)) from None
            for k, v in pset.values.items():
                values[k] = Value(v, pset.units[k] if not isinstance(v, str) else None,
                                  f"{origin}: {key}.parameter_set ({name}: {k})")
            # The set's own [set] component/variant, resolved against the FMU's spec when run.
            values[SET_MARKER] = Value((pset.component, pset.variant), None,
                                       f"{origin}: {key}.parameter_set ({name})")
        params = body.get("parameters", {})
        if not isinstance(params, dict):
            raise _err(origin, f"{key}.parameters", "expected a table of variable = value")
        for var, raw in params.items():
            vkey = f"{key}.parameters.{var}"
            if isinstance(raw, dict):
                if set(raw) != {"value", "unit"} or not isinstance(raw["unit"], str):
                    raise _err(origin, vkey, "expected a value or { value = ..., unit = \"...\" }")
                values[var] = Value(raw["value"], raw["unit"], f"{origin}: {vkey}")
            elif isinstance(raw, (int, float, str)) and not isinstance(raw, bool):
                values[var] = Value(raw, None, f"{origin}: {vkey}")
            else:
                raise _err(origin, vkey, f"expected a number or a string, got {raw!r}")
        out[comp] = values
    return out


def _merge(base: dict, override: dict) -> dict:
    merged = {c: dict(v) for c, v in base.items()}
    for comp, values in override.items():
        merged.setdefault(comp, {}).update(values)
    return merged


def apply_overrides(data: dict, overrides: list[str], origin: str) -> dict:
    """``--set dotted.key=value``; cases are addressed by name: ``cases.NAME.…``."""
    data = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise ScenarioError(f"--set {item!r}: expected dotted.key=value")
        path, text = item.split("=", 1)
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text
        keys = [k.strip('"') for k in re.findall(r'"[^"]*"|[^.]+', path.strip())]
        node = data
        for i, k in enumerate(keys[:-1]):
            if isinstance(node, list):
                found = [c for c in node if isinstance(c, dict) and c.get("name") == k]
                if not found:
                    names = [c.get("name") for c in node if isinstance(c, dict)]
                    raise ScenarioError(f"--set {path}: no case named '{k}' (cases: {names})")
                node = found[0]
                continue
            if not isinstance(node, dict):
                raise ScenarioError(f"--set {path}: '{'.'.join(keys[:i])}' is not a table")
            node = node.setdefault(k, {})
        if not isinstance(node, dict):
            raise ScenarioError(f"--set {path}: cannot set a key inside a {type(node).__name__}")
        node[keys[-1]] = value
    return data


def read_toml(path: Path, what: str, error: type[Exception]) -> dict:
    """The TOML of a ``what`` file (scenario, sweep, tune); a missing, unreadable or invalid file is one
    ``error`` naming it."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(f"{what} file {path} not found") from None
    except OSError as exc:
        raise error(f"cannot read {what} file {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None


def load_scenario(source: str | Path | dict, overrides: list[str] | None = None,
                  origin: str | None = None) -> Scenario:
    """Read and validate a scenario file (or an already-parsed dict)."""
    path = None
    if isinstance(source, dict):
        data, origin = source, origin or "<scenario>"
        base_dir = Path.cwd()
    else:
        path = Path(source)
        origin = str(path)
        data = read_toml(path, "scenario", ScenarioError)
        base_dir = path.parent
    if overrides:
        data = apply_overrides(data, overrides, origin)
    _unknown(origin, "", data, SCENARIO_KEYS)
    head = data.get("scenario")
    if not isinstance(head, dict):
        raise _err(origin, "scenario", "missing [scenario] table")
    _unknown(origin, "scenario", head, HEAD_KEYS)
    for key in ("name", "description", "system"):
        if not isinstance(head.get(key), str) or not head[key].strip():
            raise _err(origin, f"scenario.{key}", "expected a non-empty string")
    _safe_name(origin, "scenario.name", head["name"])
    system = head["system"]
    system_path = (base_dir / system) if system.endswith(".ssd") else models_dir() / f"{system}.ssd"
    if not system_path.is_file():
        raise _err(origin, "scenario.system", f"system structure {system_path} not found")

    exp = data.get("experiment")
    if not isinstance(exp, dict):
        raise _err(origin, "experiment", "missing [experiment] table")
    _unknown(origin, "experiment", exp, EXPERIMENT_KEYS)
    for key in ("stop_time", "step"):
        if key not in exp:
            raise _err(origin, f"experiment.{key}", "missing (s)")
    stop = _number(origin, "experiment.stop_time", exp["stop_time"], positive=True)
    step = _number(origin, "experiment.step", exp["step"], positive=True)
    if not stop / step <= MAX_STEPS_PER_RUN + 0.5:   # before the multiple check: 1e9 s, or a step of 5e-324 s
        raise _err(origin, "experiment.stop_time",
                   f"{stop!r} s at a step of {step!r} s is {stop / step:.6g} macro steps, more than the bound of "
                   f"{MAX_STEPS_PER_RUN} per run (mrcosim.master.scenario.MAX_STEPS_PER_RUN)")
    if not _multiple(stop, step):
        raise _err(origin, "experiment.stop_time", f"{stop!r} s is not a whole multiple of the step {step!r} s")
    interval = _number(origin, "experiment.output_interval", exp.get("output_interval", step), positive=True)
    if not _multiple(interval, step):
        raise _err(origin, "experiment.output_interval",
                   f"{interval!r} s is not a whole multiple of the step {step!r} s")
    warmup = _number(origin, "experiment.warmup", exp.get("warmup", 0.0), nonnegative=True)
    if warmup >= stop:
        raise _err(origin, "experiment.warmup", f"{warmup!r} s must be shorter than stop_time {stop!r} s")
    coupling = exp.get("coupling", "jacobi")   # measured default: docs/convergence.md
    if coupling not in COUPLINGS:
        raise _err(origin, "experiment.coupling", f"expected one of {', '.join(COUPLINGS)}, got {coupling!r}")
    clock = exp.get("clock", default_clock(coupling))
    if clock not in CLOCKS:
        raise _err(origin, "experiment.clock", f"expected one of {', '.join(CLOCKS)}, got {clock!r}")
    seeds = exp.get("seeds")
    if seeds is not None:
        if not (isinstance(seeds, list) and seeds and all(isinstance(s, int) and not isinstance(s, bool)
                                                            for s in seeds)):
            raise _err(origin, "experiment.seeds", f"expected a non-empty list of integers, got {seeds!r}")
        if len(set(seeds)) != len(seeds):
            raise _err(origin, "experiment.seeds", f"repeated seed in {seeds!r}")
        for i, s in enumerate(seeds):
            if not INT32_MIN <= s <= INT32_MAX:
                raise _err(origin, f"experiment.seeds[{i}]", f"{s} is outside the FMI Integer range "
                                                             f"[{INT32_MIN}, {INT32_MAX}] (32-bit)")
        seeds = tuple(seeds)
    multiples = exp.get("step_multiples", {})
    if not isinstance(multiples, dict):
        raise _err(origin, "experiment.step_multiples", "expected a table FMU = integer")
    for comp, m in multiples.items():
        if isinstance(m, bool) or not isinstance(m, int) or m < 1:
            raise _err(origin, f"experiment.step_multiples.{comp}", f"expected an integer >= 1, got {m!r}")
    plausibility = exp.get("check_plausibility", True)
    if not isinstance(plausibility, bool):
        raise _err(origin, "experiment.check_plausibility", f"expected true or false, got {plausibility!r}")
    engine = exp.get("engine", "compiled")
    if engine not in ENGINES:
        raise _err(origin, "experiment.engine", f"expected one of {', '.join(ENGINES)}, got {engine!r}")
    interface = exp.get("interface", "cs")
    if interface not in INTERFACES:
        raise _err(origin, "experiment.interface", f"expected one of {', '.join(INTERFACES)}, got {interface!r}")
    interfaces = exp.get("interfaces", {})
    if not isinstance(interfaces, dict):
        raise _err(origin, "experiment.interfaces", "expected a table FMU = \"cs\" or \"me\"")
    for comp, value in interfaces.items():
        if value not in INTERFACES:
            raise _err(origin, f"experiment.interfaces.{comp}", f"expected one of {', '.join(INTERFACES)}, "
                                                               f"got {value!r}")
    me_solver = exp.get("me_solver", "rk4")
    if me_solver not in ME_SOLVERS:
        raise _err(origin, "experiment.me_solver", f"expected one of {', '.join(ME_SOLVERS)}, got {me_solver!r}")
    substeps = exp.get("me_substeps", 1)
    if isinstance(substeps, bool) or not isinstance(substeps, int) or not 1 <= substeps <= 100_000:
        raise _err(origin, "experiment.me_substeps", f"expected an integer from 1 to 100000, got {substeps!r}")
    tolerance = _number(origin, "experiment.me_tolerance", exp.get("me_tolerance", 1e-8), positive=True, unit="1")
    if tolerance >= 1:
        raise _err(origin, "experiment.me_tolerance", f"expected a relative tolerance below 1, got {tolerance!r}")
    experiment = Experiment(stop, step, interval, warmup, coupling, seeds, dict(multiples), plausibility, engine,
                            interface, dict(interfaces), me_solver, substeps, tolerance, clock)
    _check_run_size(origin, experiment)

    common = _parameters(origin, "components", data.get("components", {}))
    raw_cases = data.get("cases")
    if raw_cases is None:
        raw_cases = [{"name": head["name"]}]
    if not isinstance(raw_cases, list) or not raw_cases:
        raise _err(origin, "cases", "expected one or more [[cases]]")
    cases, names = [], set()
    for i, raw in enumerate(raw_cases):
        key = f"cases[{i}]"
        if not isinstance(raw, dict):
            raise _err(origin, key, "expected a table")
        _unknown(origin, key, raw, CASE_KEYS)
        name = _safe_name(origin, f"{key}.name", raw.get("name"))
        if name in names:
            raise _err(origin, f"{key}.name", f"case '{name}' is defined twice")
        names.add(name)
        own = _parameters(origin, f"{key}.components", raw.get("components", {}))
        cases.append(Case(name, str(raw.get("description", "")), _merge(common, own)))

    comparison = _comparison(origin, data.get("comparison"), names)
    record = data.get("record", list(DEFAULT_RECORD))
    if not (isinstance(record, list) and all(isinstance(r, str) and r.count(".") >= 1 for r in record)):
        raise _err(origin, "record", "expected a list of \"Component.variable\" strings")
    _check_recorded_size(origin, experiment, len(cases) * len(seeds or (None,)), len(record))
    return Scenario(head["name"], head["description"], str(head.get("provenance", "")), system_path,
                    experiment, cases, tuple(record), comparison, path, data)


def _check_run_size(origin: str, exp: Experiment) -> None:
    """Every step multiple ends exactly at the stop time."""
    n = exp.n_steps   # at most MAX_STEPS_PER_RUN (checked with the step)
    for comp, m in exp.step_multiples.items():
        if n % m:
            raise _err(origin, f"experiment.step_multiples.{comp}",
                       f"{comp} steps every {m} macro steps ({m * exp.step:g} s), which does not divide the run's "
                       f"{n} steps (stop_time {exp.stop_time!r} s): its last step would end past the stop time")


def _check_recorded_size(origin: str, exp: Experiment, runs: int, signals: int) -> None:
    rows = exp.n_steps // exp.record_every + 1
    size = rows * (signals + 1) * runs * RECORDED_BYTES_PER_VALUE
    if size > MAX_RECORDED_BYTES:
        raise _err(origin, "experiment.output_interval",
                   f"{runs} run(s) x {rows} rows x {signals + 1} columns would hold about {size / 2**30:.1f} GiB "
                   f"in memory, more than the bound of {MAX_RECORDED_BYTES / 2**30:g} GiB "
                   f"(mrcosim.master.scenario.MAX_RECORDED_BYTES): raise experiment.output_interval, record "
                   f"fewer signals or shorten stop_time")


def _comparison(origin: str, table, case_names: set) -> Comparison | None:
    if table is None:
        return None
    if not isinstance(table, dict):
        raise _err(origin, "comparison", "expected a table")
    _unknown(origin, "comparison", table, COMPARISON_KEYS)
    baseline = table.get("baseline")
    if baseline is not None and baseline not in case_names:
        raise _err(origin, "comparison.baseline", f"no case named {baseline!r}; cases: {sorted(case_names)}")
    source = table.get("source", "")
    if not isinstance(source, str):
        raise _err(origin, "comparison.source", "expected a string")
    reference = table.get("reference", {})
    if not isinstance(reference, dict):
        raise _err(origin, "comparison.reference", "expected a table case -> KPI -> value")
    for case, kpis in reference.items():
        key = f"comparison.reference.{case}"
        if case not in case_names:
            raise _err(origin, key, f"no case named {case!r}; cases: {sorted(case_names)}")
        if not isinstance(kpis, dict):
            raise _err(origin, key, "expected a table KPI = value")
        for kpi, value in kpis.items():
            _number(origin, f"{key}.{kpi}", value, unit="SI unit of the KPI")
    return Comparison(baseline, source, {c: {k: float(v) for k, v in t.items()} for c, t in reference.items()})
