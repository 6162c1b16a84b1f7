"""``mrcosim tune``: controller (or any component) parameters tuned on the sweep engine.

Tune file::

    [tune]
    scenario = "../paper-table4.toml"   # relative to this file
    case = "fuzzy"                      # the case whose parameters are tuned
    baseline = "passive"                # the objective's reference, run on the same roads
    train_seeds = [1]                   # road seeds the search sees
    test_seeds = [2, 3, 4, 5, 6]        # held-out road seeds the result is reported on
    set = { }                           # optional fixed values (scenario keys), training and test
    train_set = { "experiment.stop_time" = 60.0 }   # optional, training only

    [tune.objective]                    # optional; default: docs/paper-reproduction.md section 3
    kpi = "rms_body_acceleration_wk"
    limits = ["rms_suspension_deflection", "rms_tyre_deflection"]
    penalty = 10.0

    [tune.parameters]                   # scenario keys; grid required, bounds make it continuous
    "components.Controller.parameters.fuzzy.k_velocity" = { grid = [-2.0, -8.0], bounds = [-128.0, -1.0], scale = "log" }
    "components.Controller.parameters.fuzzy.rule_pb_pb" = { grid = ["H", "S"] }
    # per parameter also: digits = 4 (decimals to round to; default [tune.nelder_mead] digits)

    [tune.nelder_mead]                  # optional
    maxfev = 60
    xatol = 1e-3
    fatol = 1e-5
    digits = 4                          # optional: round each value to this many decimals

Objective, per road seed s (``objective``):
J_s = kpi/kpi_baseline + penalty * sum over limits of max(0, limit/limit_baseline - 1),
and J = mean of J_s over the seeds; J < 1 beats the baseline.

Search (``grid_then_nelder_mead``, also used by tools/tune_controllers.py):
every grid candidate in one batch, the best one (the first on ties) starts a
bounded Nelder-Mead (scipy.optimize.minimize) over the parameters that have
bounds, on log|value| for ``scale = "log"``, the others held at the best grid
value. Scipy's default initial simplex (x0 and x0 with each coordinate
times 1.05, reflected into the bounds) is computed here and evaluated as one
batch; Nelder-Mead is sequential after that, so each later candidate is one
batch of its training seeds (several seeds run side by side). Every point is
persisted like a sweep point: a tune run again (or after Ctrl-C) re-runs
nothing it has finished.
"""
from __future__ import annotations

import itertools
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..master.results import check_output, study_output, write_atomic, writing
from .definition import (Sweep, SweepError, SweepPoint, _check_axis_key, _err, _scalar, only_table, parse_sweep,
                         point_scenario, read_toml, toml_literal)
from .engine import Engine
from .point import STATUS_OK
from .study import Store, bundle_for, record_of

TUNE_KEYS = {"scenario", "case", "baseline", "train_seeds", "test_seeds", "set", "train_set", "objective",
             "parameters", "nelder_mead"}
OBJECTIVE_KEYS = {"kpi", "limits", "penalty"}
PARAMETER_KEYS = {"grid", "bounds", "scale", "digits"}
NM_KEYS = {"maxfev", "xatol", "fatol", "digits"}
DEFAULT_OBJECTIVE = {"kpi": "rms_body_acceleration_wk",
                     "limits": ["rms_suspension_deflection", "rms_tyre_deflection"], "penalty": 10.0}
DEFAULT_NM = {"maxfev": 60, "xatol": 1e-3, "fatol": 1e-5}
NONZDELT, ZDELT = 0.05, 0.00025   # scipy's Nelder-Mead initial simplex steps


def objective(kpis: dict, baseline: dict, spec: dict = DEFAULT_OBJECTIVE) -> float:
    """J of one road: kpi relative to the baseline plus penalty x relative excess of each limit KPI."""
    j = kpis[spec["kpi"]] / baseline[spec["kpi"]]
    for key in spec["limits"]:
        j += spec["penalty"] * max(0.0, kpis[key] / baseline[key] - 1.0)
    return j


# ------------------------------------------------------------------ the search (product and tools/)

def initial_simplex(x0, bounds) -> np.ndarray:
    """Scipy's default Nelder-Mead start (scipy.optimize._optimize, method='Nelder-Mead'), explicit.

    Passing it as ``initial_simplex`` gives the same iterates as the default while letting
    all N+1 vertices be evaluated as one batch before the sequential iterations."""
    x0 = np.asarray(x0, dtype=float)
    lo = np.array([b[0] for b in bounds], float) if bounds else None
    hi = np.array([b[1] for b in bounds], float) if bounds else None
    if bounds:
        x0 = np.clip(x0, lo, hi)
    n = len(x0)
    sim = np.empty((n + 1, n))
    sim[0] = x0
    for k in range(n):
        y = x0.copy()
        y[k] = (1 + NONZDELT) * y[k] if y[k] != 0 else ZDELT
        sim[k + 1] = y
    if bounds:
        sim = np.clip(np.where(sim > hi, 2 * hi - sim, sim), lo, hi)
    return sim


@dataclass
class SearchResult:
    best: dict
    value: float
    grid_best: dict
    grid_value: float
    grid_size: int
    nm_evaluations: int
    nm_message: str
    history: list = field(default_factory=list)   # (candidate, J) in evaluation order


def grid_then_nelder_mead(evaluate: Callable[[list[dict]], list[float]], candidates: list[dict],
                          encode: Callable[[dict], list[float]], decode: Callable[[np.ndarray, dict], dict],
                          bounds: list[tuple[float, float]], options: dict, log=None) -> SearchResult:
    """Best of ``candidates`` (one batch), then bounded Nelder-Mead from it over ``encode``'s coordinates.

    evaluate: a batch of candidates -> their objective values (same order).
    encode: candidate -> coordinates x; decode(x, grid_best) -> candidate (holds the rest at grid_best).
    """
    from scipy.optimize import minimize
    cache: dict[str, float] = {}
    history = []

    def batch(cands: list[dict]) -> list[float]:
        keys = [json.dumps(c, sort_keys=True) for c in cands]
        missing = list({k: c for k, c in zip(keys, cands) if k not in cache}.items())
        if missing:
            for (k, c), v in zip(missing, evaluate([c for _, c in missing])):
                cache[k] = v
                history.append((c, v))
        return [cache[k] for k in keys]

    values = batch(candidates)
    i = int(np.argmin(values))   # the first minimum on ties
    grid_best, grid_value = candidates[i], values[i]
    if log:
        log(f"grid ({len(candidates)} candidates): best J {grid_value:.5f} at {grid_best}")
    if not bounds:
        return SearchResult(grid_best, grid_value, grid_best, grid_value, len(candidates), 0, "no bounds", history)
    x0 = np.asarray(encode(grid_best), float)
    sim = initial_simplex(x0, bounds)
    batch([decode(x, grid_best) for x in sim])
    res = minimize(lambda x: batch([decode(x, grid_best)])[0], x0, method="Nelder-Mead", bounds=bounds,
                   options={**options, "initial_simplex": sim})
    best = decode(res.x, grid_best)
    value = batch([best])[0]
    if log:
        log(f"Nelder-Mead: {res.nfev} evaluations, J {value:.5f} (from {grid_value:.5f}) at {best}")
    return SearchResult(best, value, grid_best, grid_value, len(candidates), int(res.nfev), str(res.message),
                        history)


# ------------------------------------------------------------------ tune files

@dataclass
class Parameter:
    key: str
    grid: list
    bounds: tuple[float, float] | None
    log: bool
    digits: int | None = None   # decimals the search rounds this value to (None: the tune's default)

    def encode(self, value: float) -> float:
        return math.log(abs(value)) if self.log else float(value)

    def decode(self, x: float) -> float:
        if self.log:
            return math.copysign(math.exp(x), self.grid[0])
        return float(x)

    def x_bounds(self) -> tuple[float, float]:
        lo, hi = self.bounds
        if self.log:
            a, b = sorted((math.log(abs(lo)), math.log(abs(hi))))
            return a, b
        return lo, hi


@dataclass
class TuneSpec:
    path: Path | None
    case: str
    baseline: str
    train_seeds: list[int]
    test_seeds: list[int]
    parameters: list[Parameter]
    objective: dict
    nelder_mead: dict
    digits: int | None
    train: Sweep          # the tuned case on the training seeds (parameters as axes)
    test: Sweep           # the same on the held-out seeds
    train_baseline: Sweep
    test_baseline: Sweep


def _seeds(origin, key, value) -> list[int]:
    if not (isinstance(value, list) and value and all(isinstance(s, int) and not isinstance(s, bool)
                                                      for s in value)) or len(set(value)) != len(value):
        raise _err(origin, key, f"expected a non-empty list of distinct integers, got {value!r}")
    return list(value)


def load_tune(path: str | Path, fmu_dir=None) -> TuneSpec:
    path = Path(path)
    origin = str(path)
    data = read_toml(path, "tune")
    body = only_table(data, origin, "tune", TUNE_KEYS)
    for key in ("scenario", "case", "baseline"):
        if not isinstance(body.get(key), str) or not body[key]:
            raise _err(origin, f"tune.{key}", "expected a non-empty string")
    if body["case"] == body["baseline"]:
        raise _err(origin, "tune.baseline", "the baseline must be another case than the tuned one")
    train_seeds = _seeds(origin, "tune.train_seeds", body.get("train_seeds"))
    test_seeds = _seeds(origin, "tune.test_seeds", body.get("test_seeds"))
    shared = sorted(set(train_seeds) & set(test_seeds))
    if shared:
        raise _err(origin, "tune.test_seeds", f"seed(s) {shared} are also training seeds; held-out seeds must "
                                              f"be others")
    for key in ("set", "train_set"):
        if not isinstance(body.get(key, {}), dict):
            raise _err(origin, f"tune.{key}", "expected a table key = value")
    obj = dict(DEFAULT_OBJECTIVE)
    raw_obj = body.get("objective", {})
    if not isinstance(raw_obj, dict):
        raise _err(origin, "tune.objective", "expected a table with kpi, limits, penalty")
    extra = sorted(set(raw_obj) - OBJECTIVE_KEYS)
    if extra:
        raise _err(origin, f"tune.objective.{extra[0]}", f"unknown key; allowed: {', '.join(sorted(OBJECTIVE_KEYS))}")
    obj.update(raw_obj)
    from ..master.results import KPI_UNITS
    for k in [obj["kpi"], *obj["limits"]] if isinstance(obj["limits"], list) else [obj["kpi"], None]:
        if k not in KPI_UNITS:
            raise _err(origin, "tune.objective", f"unknown KPI {k!r}; KPIs: {', '.join(KPI_UNITS)}")
    if isinstance(obj["penalty"], bool) or not isinstance(obj["penalty"], (int, float)) or obj["penalty"] < 0:
        raise _err(origin, "tune.objective.penalty", f"expected a number >= 0, got {obj['penalty']!r}")
    nm = dict(DEFAULT_NM)
    raw_nm = body.get("nelder_mead", {})
    if not isinstance(raw_nm, dict) or set(raw_nm) - NM_KEYS:
        raise _err(origin, "tune.nelder_mead", f"expected a table with {', '.join(sorted(NM_KEYS))}")
    nm.update(raw_nm)
    digits = nm.pop("digits", None)
    if isinstance(nm["maxfev"], bool) or not isinstance(nm["maxfev"], int) or nm["maxfev"] < 0:
        raise _err(origin, "tune.nelder_mead.maxfev", f"expected an integer >= 0, got {nm['maxfev']!r}")

    params_raw = body.get("parameters")
    if not isinstance(params_raw, dict) or not params_raw:
        raise _err(origin, "tune.parameters", "expected a table of scenario key = { grid = [...], bounds = [lo, hi] }")
    params = []
    for key, spec in params_raw.items():
        where = f"tune.parameters.{key}"
        _check_axis_key(origin, where, key)
        if not isinstance(spec, dict) or set(spec) - PARAMETER_KEYS or "grid" not in spec:
            raise _err(origin, where, "expected { grid = [values], bounds = [low, high], scale = \"log\" | "
                                      "\"linear\" } (grid required)")
        grid = spec["grid"]
        if not (isinstance(grid, list) and grid and all(_scalar(v) for v in grid)):
            raise _err(origin, f"{where}.grid", f"expected a non-empty list of numbers or strings, got {grid!r}")
        scale = spec.get("scale", "linear")
        if scale not in ("linear", "log"):
            raise _err(origin, f"{where}.scale", f"expected \"linear\" or \"log\", got {scale!r}")
        bounds = spec.get("bounds")
        if bounds is not None:
            ok = isinstance(bounds, list) and len(bounds) == 2 and all(
                isinstance(b, (int, float)) and not isinstance(b, bool) and math.isfinite(b) for b in bounds)
            if not ok or not bounds[0] < bounds[1]:
                raise _err(origin, f"{where}.bounds", f"expected [low, high], finite, low < high, got {bounds!r}")
            if any(isinstance(v, str) for v in grid):
                raise _err(origin, f"{where}.bounds", "a parameter with string values takes a grid only")
            if not all(bounds[0] <= v <= bounds[1] for v in grid):
                raise _err(origin, f"{where}.grid", f"values {grid!r} outside the bounds {bounds!r}")
            bounds = (float(bounds[0]), float(bounds[1]))
        if scale == "log":
            values = list(grid) + list(bounds or [])
            if any(isinstance(v, str) for v in values) or not (all(v > 0 for v in values) or all(v < 0 for v in values)):
                raise _err(origin, f"{where}.scale", "log scale needs grid values and bounds of one sign, none zero")
        pd = spec.get("digits")
        if pd is not None and (isinstance(pd, bool) or not isinstance(pd, int) or pd < 0):
            raise _err(origin, f"{where}.digits", f"expected an integer >= 0 (decimals), got {pd!r}")
        params.append(Parameter(key, list(grid), bounds, scale == "log", pd))

    base_dir = path.parent

    def sweep_of(case, seeds, fixed, grid):
        doc = {"sweep": {"scenario": body["scenario"], "cases": [case], "seeds": seeds, "set": fixed, "grid": grid}}
        try:
            return parse_sweep(doc, origin, base_dir, path, fmu_dir=fmu_dir)
        except SweepError as exc:   # name the tune file's own keys
            msg = str(exc).replace("key 'sweep.grid.", "key 'tune.parameters.").replace("key 'sweep.set.", "key 'tune.set.")
            msg = msg.replace("key 'sweep.cases'", "key 'tune.case'").replace("key 'sweep.", "key 'tune.")
            raise SweepError(msg) from None

    fixed = dict(body.get("set", {}))
    train_fixed = {**fixed, **body.get("train_set", {})}
    probe = {p.key: list(p.grid) + ([p.bounds[0], p.bounds[1]] if p.bounds else []) for p in params}
    probe = {k: list(dict.fromkeys(v)) for k, v in probe.items()}
    train = sweep_of(body["case"], train_seeds, train_fixed, probe)
    test = sweep_of(body["case"], test_seeds, fixed, probe)
    train_base = sweep_of(body["baseline"], train_seeds, train_fixed, {})
    test_base = sweep_of(body["baseline"], test_seeds, fixed, {})
    for s in (train, test):   # the search supplies the values; the probes only validated them
        s.grid = {}
    return TuneSpec(path, body["case"], body["baseline"], train_seeds, test_seeds, params, obj, nm, digits,
                    train, test, train_base, test_base)


# ------------------------------------------------------------------ running a tune

class Evaluator:
    """KPIs of (sweep, candidate, seed) points on one engine, persisted in a Store (resumable)."""

    def __init__(self, engine: Engine, store: Store, bundle, system_file: str, progress: bool = True):
        self.engine, self.store, self.bundle, self.system_file = engine, store, bundle, system_file
        self.progress = progress
        self.points_run = 0

    def run(self, jobs: list[tuple[Sweep, dict]]) -> list[list[dict]]:
        """For each (sweep, candidate): the records of its seeds (sweep.seeds order)."""
        from .point import PointTask, point_key
        flat = []
        for sweep, cand in jobs:
            for seed in sweep.seeds:
                point = SweepPoint(len(flat), sweep.cases[0], seed, dict(cand))
                scenario = point_scenario(sweep, point)
                flat.append((point, PointTask(point_key(scenario, self.bundle, self.system_file), scenario,
                                              self.system_file)))
        records: dict[str, dict] = {}
        todo = []
        for point, task in flat:
            rec = self.store.load(task.key)
            if rec is not None and rec.get("status") in (STATUS_OK, "failed"):
                records[task.key] = rec
            else:
                todo.append((point, task))
        point_of = {t.key: p for p, t in todo}

        def on_result(task, result):
            rec = record_of(point_of[task.key], task, result)
            records[task.key] = rec
            if rec["status"] != "lost":
                self.store.save(rec)
        bar = None
        if self.progress and todo:
            from tqdm import tqdm
            bar = tqdm(total=len(todo), unit="point", disable=None, leave=False, delay=1.0)
        try:
            self.engine.map([t for _, t in todo], self.bundle, on_result, bar)
        finally:
            if bar is not None:
                bar.close()
        self.points_run += len(todo)
        out, i = [], 0
        for sweep, _ in jobs:
            n = len(sweep.seeds)
            out.append([records[t.key] for _, t in flat[i:i + n]])
            i += n
        return out


def _j(recs: list[dict], base: list[dict], spec: dict) -> float:
    """Mean J over seeds; inf when a point failed (the search then avoids it)."""
    js = []
    for r, b in zip(recs, base):
        if r["status"] != STATUS_OK or b["status"] != STATUS_OK:
            return math.inf
        js.append(objective(r["kpis"], b["kpis"], spec))
    return float(np.mean(js))


def _stats(values) -> tuple[float, float]:
    a = np.asarray(values, float)
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def tune(spec: TuneSpec, out: Path, *, workers: int | None = None, scheduler: str | None = None, client=None,
         fmu_dir=None, progress: bool = True, log=print, engine_options: dict | None = None) -> dict:
    """Search on the training seeds, then report baseline, untuned and tuned on train and test seeds; the
    folder ``out`` is protected as a sweep's is (results.study_output). ``engine_options``: more keywords
    of ``Engine`` (security, dashboard)."""
    start = time.perf_counter()
    out = Path(out)
    check_output(out, "tune")
    with study_output(out, "tune", spec.train.scenario.name):
        return _tune(spec, out, start, workers, scheduler, client, fmu_dir, progress, log, engine_options)


def _tune(spec, out, start, workers, scheduler, client, fmu_dir, progress, log, engine_options) -> dict:
    bundle, system_file = bundle_for(spec.train.scenario, fmu_dir)
    store = Store(out, "tune")
    digits = spec.digits

    def rounded(v, p):
        d = p.digits if p.digits is not None else digits
        return round(v, d) if d is not None else v

    names = [p.key for p in spec.parameters]
    cont = [p for p in spec.parameters if p.bounds is not None]

    def encode(cand):
        return [p.encode(cand[p.key]) for p in cont]

    def decode(x, base):
        c = dict(base)
        for p, xi in zip(cont, x):
            c[p.key] = rounded(p.decode(float(xi)), p)
        return c

    with Engine(workers, scheduler, client=client, **(engine_options or {})) as engine:
        log(f"tuning case '{spec.case}' on seeds {spec.train_seeds} against '{spec.baseline}', on "
            f"{engine.describe()}")
        ev = Evaluator(engine, store, bundle, system_file, progress)
        base_train = ev.run([(spec.train_baseline, {})])[0]
        if any(b["status"] != STATUS_OK for b in base_train):
            bad = next(b for b in base_train if b["status"] != STATUS_OK)
            raise SweepError(f"{spec.path}: key 'tune.baseline': the baseline run failed: {bad['error']}")

        def evaluate(cands):
            return [_j(recs, base_train, spec.objective) for recs in ev.run([(spec.train, c) for c in cands])]

        grid = [dict(zip(names, combo)) for combo in itertools.product(*[p.grid for p in spec.parameters])]
        result = grid_then_nelder_mead(evaluate, grid, encode, decode, [p.x_bounds() for p in cont],
                                       dict(spec.nelder_mead), log)
        search_s = time.perf_counter() - start
        log(f"search: {len(result.history)} candidates, {ev.points_run} points in {search_s:.0f} s")
        # report: baseline, the case as the scenario has it, the tuned candidate, on both seed sets
        report = {}
        for label, sweep, base in (("train", spec.train, spec.train_baseline), ("test", spec.test, spec.test_baseline)):
            b, untuned, tuned = ev.run([(base, {}), (sweep, {}), (sweep, result.best)])
            row = {}
            for name, recs in (("baseline", b), ("untuned", untuned), ("tuned", tuned)):
                ok = [r for r in recs if r["status"] == STATUS_OK]
                js = [objective(r["kpis"], x["kpis"], spec.objective) for r, x in zip(recs, b)
                      if r["status"] == STATUS_OK and x["status"] == STATUS_OK]
                row[name] = {"J": _stats(js) if js else None, "complete": f"{len(ok)}/{len(recs)}",
                             "kpis": {k: _stats([r["kpis"][k] for r in ok]) for k in
                                      ([spec.objective["kpi"], *spec.objective["limits"]] if ok else [])}}
            report[label] = {"seeds": sweep.seeds, **row}
    total = time.perf_counter() - start
    doc = {"tune_file": str(spec.path), "case": spec.case, "baseline": spec.baseline, "objective": spec.objective,
           "nelder_mead": spec.nelder_mead, "train_seeds": spec.train_seeds, "test_seeds": spec.test_seeds,
           "tuned": result.best, "J_train": result.value, "grid_best": result.grid_best,
           "J_grid_best": result.grid_value, "grid_size": result.grid_size, "nm_evaluations": result.nm_evaluations,
           "nm_message": result.nm_message, "candidates": len(result.history), "points_run": ev.points_run,
           "search_wall_time": search_s, "wall_time": total, "report": report,
           "history": [{"candidate": c, "J": v} for c, v in result.history]}
    with writing(out, "tune"):
        write_atomic(out / "tune.json", (json.dumps(doc, indent=1, allow_nan=True) + "\n").encode())
    return doc


def format_report(doc: dict) -> str:
    lines = [f"tuned '{doc['case']}' (J = {doc['objective']['kpi']} / {doc['baseline']} + "
             f"{doc['objective']['penalty']:g} x excess of {', '.join(doc['objective']['limits'])}):"]
    for key, value in doc["tuned"].items():
        lines.append(f"  {key} = {toml_literal(value)}")
    lines.append(f"grid best J {doc['J_grid_best']:.5f} -> Nelder-Mead J {doc['J_train']:.5f} "
                 f"({doc['candidates']} candidates, {doc['points_run']} points run, {doc['wall_time']:.0f} s)")
    for label in ("train", "test"):
        rep = doc["report"][label]
        lines.append(f"{label} seeds {rep['seeds']}:")
        for name in ("baseline", "untuned", "tuned"):
            r = rep[name]
            j = "failed" if r["J"] is None else f"{r['J'][0]:.4f} ± {r['J'][1]:.4f}"
            k = "  ".join(f"{n} {m:.5g}" for n, (m, s) in r["kpis"].items())
            lines.append(f"  {name:9s} J {j}  ({r['complete']} complete)  {k}")
    return "\n".join(lines)
