"""Sweep files: which scenario, which cases and road seeds, which axes.

::

    [sweep]
    scenario = "../paper-table4.toml"          # relative to this file
    cases = ["fuzzy", "improved_fuzzy"]        # optional subset of the scenario's cases (default: all)
    seeds = [2, 3, 4, 5, 6]                    # optional road seeds, the Monte Carlo axis
                                               # (default: the scenario's experiment.seeds)

    [sweep.set]                                # optional: fixed values for every point
    "experiment.stop_time" = 5.0

    [sweep.grid]                               # full factorial, key -> list of values
    "components.Vehicle.parameters.ms" = [350.0, 391.0, 450.0]

    [sweep.sample]                             # optional: quasi-random over ranges (scipy.stats.qmc)
    method = "sobol"                           # or "lhs"; sobol needs n a power of 2
    n = 64
    seed = 1
    ranges = { "components.Vehicle.parameters.ks" = [40000.0, 80000.0] }

Keys are the scenario keys ``mrcosim run --set`` takes, except that a
parameter name is one key even with dots in it
(``components.Controller.parameters.fuzzy.k_velocity`` is the variable
``fuzzy.k_velocity``; ``--set`` needs it quoted). A ``components.X...`` key
(axis or fixed) is applied to each case (``cases.NAME.components.X...``), so it
overrides a value the case sets itself (with ``--set``, a case's own value
would shadow it). Every point is case x seed x grid x sample, in that nesting
with the seed innermost. Every key and every value is checked against the
scenario and the FMUs (variable exists, type, unit) before anything runs;
errors name the sweep file and the key.

Sizes are bounded at load, before any point is made (each costs a few ms
and KB to set up): at most ``MAX_POINTS`` points in all (cases x seeds x
grid x sample), ``MAX_GRID_VALUES`` values per grid axis (each value is
checked through the FMUs) and a sample of at most ``MAX_POINTS``; the
refusal names the key and the bound (docs/sweeps.md, "Limits").
"""
from __future__ import annotations

import dataclasses
import itertools
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

from ..master.scenario import ScenarioError, apply_overrides, load_scenario, read_toml as read_toml_file

SWEEP_KEYS = {"scenario", "cases", "seeds", "set", "grid", "sample"}
SAMPLE_KEYS = {"method", "n", "seed", "ranges"}
SAMPLE_METHODS = ("sobol", "lhs")
# keys the sweep owns itself (the seed axis) or that would change what a point is
RESERVED_KEYS = ("experiment.seeds", "cases", "scenario.name")
# Far beyond a real study (the shipped ones have 30-160 points; 200,000 points of 10 s are 3-5 days on
# two cores) and small enough that setting the points up stays minutes and about a GB, not hours and 70 GB.
MAX_POINTS = 200_000
MAX_GRID_VALUES = 10_000


class SweepError(ValueError):
    """The sweep file is invalid; the message names the file and the key."""


@dataclass(frozen=True)
class SweepPoint:
    index: int
    case: str
    seed: int | None
    axes: dict          # axis key -> value (grid and sample axes, in the file's order)


@dataclass
class Sweep:
    path: Path | None
    scenario_path: Path
    cases: list[str]
    seeds: list[int | None]
    fixed: dict           # key -> value, applied to every point
    grid: dict            # key -> list of values
    sample: dict | None   # {"method", "n", "seed", "ranges": {key: (lo, hi)}}
    scenario: object      # the scenario with the fixed values applied

    @property
    def axes(self) -> list[str]:
        return list(self.grid) + list(self.sample["ranges"] if self.sample else [])

    def sample_values(self) -> list[dict]:
        if not self.sample:
            return [{}]
        from scipy.stats import qmc
        keys = list(self.sample["ranges"])
        d = len(keys)
        if self.sample["method"] == "sobol":
            engine = qmc.Sobol(d=d, scramble=True, seed=self.sample["seed"])
        else:
            engine = qmc.LatinHypercube(d=d, seed=self.sample["seed"])
        unit = engine.random(self.sample["n"])
        lo = [self.sample["ranges"][k][0] for k in keys]
        hi = [self.sample["ranges"][k][1] for k in keys]
        scaled = qmc.scale(unit, lo, hi)
        return [{k: float(v) for k, v in zip(keys, row)} for row in scaled]

    def points(self) -> list[SweepPoint]:
        grid = [dict(zip(self.grid, combo)) for combo in itertools.product(*self.grid.values())]
        samples = self.sample_values()
        out = []
        for case in self.cases:
            for g in grid:
                for s in samples:
                    for seed in self.seeds:
                        out.append(SweepPoint(len(out), case, seed, {**g, **s}))
        return out

    def resolved(self) -> dict:
        """The sweep as JSON: what sweep.json records."""
        return {"sweep_file": str(self.path) if self.path else None, "scenario": str(self.scenario_path),
                "scenario_name": self.scenario.name, "cases": self.cases, "seeds": self.seeds,
                "set": self.fixed, "grid": self.grid,
                "sample": None if not self.sample else {**self.sample, "values": self.sample_values()},
                "axes": self.axes, "points": len(self.points())}


def _err(origin, key, message) -> SweepError:
    return SweepError(f"{origin}: key '{key}': {message}")


def toml_literal(value) -> str:
    """The TOML text of a scalar, exact for floats (``repr`` round-trips through tomllib)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        if isinstance(value, float) and not math.isfinite(value):
            return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
        return repr(value)
    return json.dumps(str(value))


def _scalar(value) -> bool:
    return isinstance(value, (int, float, str)) and not (isinstance(value, float) and not math.isfinite(value))


def _check_axis_key(origin, where, key) -> None:
    if not isinstance(key, str) or not key or key.startswith(".") or key.endswith(".") or ".." in key:
        raise _err(origin, where, "expected a dotted scenario key such as components.Vehicle.parameters.ms")
    if any(key == r or key.startswith(r + ".") for r in RESERVED_KEYS):
        raise _err(origin, where, f"'{key}' cannot be swept here (road seeds go in sweep.seeds)")
    if not key.split(".")[0] in ("components", "experiment", "cases", "record"):
        raise _err(origin, where, f"'{key}' is not a scenario key: expected components.…, experiment.… "
                                  f"or cases.NAME.…")


def only_table(data: dict, origin: str, name: str, allowed: set) -> dict:
    """The file's one ``[name]`` table, holding only ``allowed`` keys (sweep and tune files)."""
    extra = sorted(set(data) - {name})
    if extra:
        raise _err(origin, extra[0], f"unknown key; a {name} file has one [{name}] table")
    body = data.get(name)
    if not isinstance(body, dict):
        raise _err(origin, name, f"missing [{name}] table")
    extra = sorted(set(body) - allowed)
    if extra:
        raise _err(origin, f"{name}.{extra[0]}", f"unknown key; allowed here: {', '.join(sorted(allowed))}")
    return body


def read_toml(path: Path, what: str) -> dict:
    """A study file's TOML; a missing, unreadable or invalid file is one SweepError naming it."""
    return read_toml_file(path, what, SweepError)


def load_sweep(path: str | Path, fmu_dir=None) -> Sweep:
    """Read and validate a sweep file (its scenario and every axis value included)."""
    path = Path(path)
    origin = str(path)
    data = read_toml(path, "sweep")
    return parse_sweep(data, origin, path.parent, path, fmu_dir=fmu_dir)


def parse_sweep(data: dict, origin: str, base_dir: Path, path: Path | None = None, *,
                check_fmus: bool = True, fmu_dir=None) -> Sweep:
    body = only_table(data, origin, "sweep", SWEEP_KEYS)
    scen = body.get("scenario")
    if not isinstance(scen, str) or not scen.strip():
        raise _err(origin, "sweep.scenario", "expected the path of a scenario file, relative to the sweep file")
    scenario_path = (base_dir / scen)
    if not scenario_path.is_file():
        raise _err(origin, "sweep.scenario", f"scenario file {scenario_path} not found")

    fixed = body.get("set", {})
    if not isinstance(fixed, dict):
        raise _err(origin, "sweep.set", "expected a table key = value")
    for key, value in fixed.items():
        _check_axis_key(origin, f"sweep.set.{key}", key)
        if not _scalar(value) and not (isinstance(value, list) and all(_scalar(v) for v in value)):
            raise _err(origin, f"sweep.set.{key}", f"expected a number, a string or a list of them, got {value!r}")
    try:
        names = [c.name for c in load_scenario(scenario_path).cases]
        overrides = []
        for k, v in fixed.items():   # components.* for every case, as an axis would be
            targets = [f"cases.{n}.{k}" for n in names] if k.startswith("components.") else [k]
            overrides += [f"{set_path(t)}={_literal_or_list(v)}" for t in targets]
        scenario = load_scenario(scenario_path, overrides)
    except ScenarioError as exc:
        raise SweepError(f"{origin}: key 'sweep.scenario' ({scenario_path}): {exc}") from None

    names = [c.name for c in scenario.cases]
    cases = body.get("cases", names)
    if not (isinstance(cases, list) and cases and all(isinstance(c, str) for c in cases)):
        raise _err(origin, "sweep.cases", f"expected a non-empty list of case names, got {cases!r}")
    for c in cases:
        if c not in names:
            raise _err(origin, "sweep.cases", f"no case named {c!r} in {scenario_path}; cases: {names}")
    if len(set(cases)) != len(cases):
        raise _err(origin, "sweep.cases", f"repeated case in {cases!r}")

    seeds = body.get("seeds")
    if seeds is None:
        seeds = list(scenario.experiment.seeds) if scenario.experiment.seeds else [None]
    elif not (isinstance(seeds, list) and seeds and all(isinstance(s, int) and not isinstance(s, bool)
                                                       for s in seeds)):
        raise _err(origin, "sweep.seeds", f"expected a non-empty list of integers, got {seeds!r}")
    elif len(set(seeds)) != len(seeds):
        raise _err(origin, "sweep.seeds", f"repeated seed in {seeds!r}")

    grid = body.get("grid", {})
    if not isinstance(grid, dict):
        raise _err(origin, "sweep.grid", "expected a table key = [values]")
    for key, values in grid.items():
        where = f"sweep.grid.{key}"
        _check_axis_key(origin, where, key)
        if key in fixed:
            raise _err(origin, where, "also given in sweep.set; a key is either fixed or swept")
        if not (isinstance(values, list) and values and all(_scalar(v) for v in values)):
            raise _err(origin, where, f"expected a non-empty list of numbers or strings, got {values!r}")
        if len(values) > MAX_GRID_VALUES:
            raise _err(origin, where, f"{len(values)} values; a grid axis has at most {MAX_GRID_VALUES:,}")
        if len(set(map(toml_literal, values))) != len(values):
            raise _err(origin, where, f"repeated value in {values!r}")

    sample = body.get("sample")
    if sample is not None:
        sample = _sample(origin, sample, set(grid) | set(fixed))
    factors = {"sweep.cases": len(cases), "sweep.seeds": len(seeds),
               **{f"sweep.grid.{k}": len(v) for k, v in grid.items()}, "sweep.sample.n": sample["n"] if sample else 1}
    count = math.prod(factors.values())
    if count > MAX_POINTS:   # named by its largest factor: the key to shrink
        raise _err(origin, max(factors, key=factors.get),
                   f"the sweep has {count:,} points (cases x seeds x grid x sample); at most {MAX_POINTS:,}")
    sweep = Sweep(path, scenario_path, list(cases), list(seeds), dict(fixed), dict(grid), sample, scenario)
    if check_fmus:
        validate(sweep, origin, fmu_dir)
    return sweep


def _literal_or_list(value) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    return toml_literal(value)


def _sample(origin, sample, taken: set) -> dict:
    if not isinstance(sample, dict):
        raise _err(origin, "sweep.sample", "expected a table with method, n, seed and ranges")
    extra = sorted(set(sample) - SAMPLE_KEYS)
    if extra:
        raise _err(origin, f"sweep.sample.{extra[0]}", f"unknown key; allowed here: {', '.join(sorted(SAMPLE_KEYS))}")
    method = sample.get("method", "sobol")
    if method not in SAMPLE_METHODS:
        raise _err(origin, "sweep.sample.method", f"expected one of {', '.join(SAMPLE_METHODS)}, got {method!r}")
    n = sample.get("n")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise _err(origin, "sweep.sample.n", f"expected an integer >= 1, got {n!r}")
    if n > MAX_POINTS:
        raise _err(origin, "sweep.sample.n", f"{n:,} exceeds the bound of {MAX_POINTS:,} sample points")
    if method == "sobol" and n & (n - 1):
        raise _err(origin, "sweep.sample.n", f"sobol needs a power of 2 (its balance properties), got {n}")
    seed = sample.get("seed")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _err(origin, "sweep.sample.seed", f"expected an integer >= 0 (the sample is seeded), got {seed!r}")
    ranges = sample.get("ranges")
    if not isinstance(ranges, dict) or not ranges:
        raise _err(origin, "sweep.sample.ranges", "expected a table key = [low, high]")
    out = {}
    for key, r in ranges.items():
        where = f"sweep.sample.ranges.{key}"
        _check_axis_key(origin, where, key)
        if key in taken:
            raise _err(origin, where, "also given in sweep.grid or sweep.set; a key is swept once")
        ok = (isinstance(r, list) and len(r) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                          and math.isfinite(v) for v in r))
        if not ok or not r[0] < r[1]:
            raise _err(origin, where, f"expected [low, high] with finite numbers, low < high, got {r!r}")
        out[key] = (float(r[0]), float(r[1]))
    return {"method": method, "n": n, "seed": seed, "ranges": out}


_PARAMETER_KEY = re.compile(r'^((?:cases\.[^."]+\.)?components\.[^."]+\.parameters)\.([^"].*)$')


def set_path(key: str) -> str:
    """The --set path of a key: a parameter's name is one key even with dots in it.

    ``components.Controller.parameters.fuzzy.k_velocity`` names the variable ``fuzzy.k_velocity``
    (a parameters table is flat), so it becomes ``...parameters."fuzzy.k_velocity"``; an
    already quoted name is left as it is."""
    m = _PARAMETER_KEY.match(key)
    return f'{m.group(1)}."{m.group(2)}"' if m and "." in m.group(2) else key


def point_overrides(sweep: Sweep, point: SweepPoint) -> list[str]:
    """The --set strings that make the point (components.* keys addressed to the point's case)."""
    out = []
    for key, value in point.axes.items():
        target = f"cases.{point.case}.{key}" if key.startswith("components.") else key
        out.append(f"{set_path(target)}={toml_literal(value)}")
    return out


def point_scenario(sweep: Sweep, point: SweepPoint, origin: str = "sweep"):
    """The resolved scenario of one point: one case, one seed, the point's values applied."""
    sc = sweep.scenario
    data = apply_overrides(sc.raw, point_overrides(sweep, point), str(sc.path))
    if data["scenario"]["system"].endswith(".ssd"):
        data["scenario"]["system"] = str(sc.system_path.resolve())
    scenario = load_scenario(data, origin=str(sc.path))
    # load_scenario on a dict resolves a relative .ssd against the current folder; keep the file's
    scenario = dataclasses.replace(scenario, system_path=sc.system_path, path=sc.path)
    case = next(c for c in scenario.cases if c.name == point.case)
    exp = dataclasses.replace(scenario.experiment, seeds=None if point.seed is None else (point.seed,))
    return dataclasses.replace(scenario, cases=[case], experiment=exp, comparison=None, raw={})


def validate(sweep: Sweep, origin: str, fmu_dir=None) -> None:
    """Every axis value, for every case, through the scenario checks and the FMUs' variables.

    The other axes sit at their first value while one is checked: each value is checked once
    per case, not once per point."""
    from ..master.cosim import ConfigurationError
    from ..master.run import prepare
    from ..master.ssp import SystemStructureError
    first = {k: v[0] for k, v in sweep.grid.items()}
    if sweep.sample:
        first.update({k: r[0] for k, r in sweep.sample["ranges"].items()})
    probes: list[tuple[str, dict]] = [("", dict(first))]
    for key, values in sweep.grid.items():
        probes += [(f"sweep.grid.{key}", {**first, key: v}) for v in values[1:]]
    if sweep.sample:
        probes += [(f"sweep.sample.ranges.{k}", {**first, k: r[1]}) for k, r in sweep.sample["ranges"].items()]
    for case in sweep.cases:
        for where, axes in probes:
            point = SweepPoint(0, case, sweep.seeds[0], axes)
            try:
                scenario = point_scenario(sweep, point)
                prepare(scenario, fmu_dir)
            except (ScenarioError, ConfigurationError, SystemStructureError) as exc:
                if not where:   # the first values of every axis: find the axis that fails on its own
                    where = next((f"sweep.{'grid' if k in sweep.grid else 'sample.ranges'}.{k}" for k in axes
                                  if _fails(sweep, SweepPoint(0, case, sweep.seeds[0], {k: axes[k]}), fmu_dir)),
                                 "sweep")
                raise SweepError(f"{origin}: key '{where}': {exc}") from None


def _fails(sweep: Sweep, point: SweepPoint, fmu_dir) -> bool:
    from ..master.cosim import ConfigurationError
    from ..master.run import prepare
    from ..master.ssp import SystemStructureError
    try:
        prepare(point_scenario(sweep, point), fmu_dir)
    except (ScenarioError, ConfigurationError, SystemStructureError):
        return True
    return False
