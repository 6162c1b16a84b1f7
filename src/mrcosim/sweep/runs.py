"""``mrcosim run --jobs N``: a scenario's cases x seeds on the sweep engine.

The result is the one ``master.run.run`` gives (same runs in the same order,
same columns and KPIs to the bit), so the files ``write_results`` writes from
it are byte-identical to a sequential run; only the wall times differ.
"""
from __future__ import annotations

import contextlib
import dataclasses
from pathlib import Path

import numpy as np

from ..master.run import CaseResult, Result, check_parameter_ranges, prepare
from .engine import Engine
from .point import PointTask, point_key
from .study import bundle_for


def run_tasks(scenario, fmu_dir=None) -> list[PointTask]:
    """One task per (case, seed) of the scenario, in the order ``run`` runs them."""
    bundle, system_file = bundle_for(scenario, fmu_dir)
    tasks = []
    exp = scenario.experiment
    for case in scenario.cases:
        for seed in (exp.seeds or (None,)):
            one = dataclasses.replace(scenario, cases=[case], comparison=None, raw={},
                                      experiment=dataclasses.replace(exp, seeds=None if seed is None else (seed,)))
            tasks.append(PointTask(point_key(one, bundle, system_file), one, system_file, series=True))
    return bundle, tasks


def run_parallel(scenario, *, jobs: int | None = None, scheduler: str | None = None, client=None,
                 fmu_dir=None, progress: bool = False, out=None, engine_options: dict | None = None,
                 plots: bool = False) -> Result:
    """Like ``master.run.run(scenario, out=out, plots=plots)``, each (case, seed) a task on the engine.

    The same guarantees as the in-process run: every input and FMU parameter range checked before
    anything runs (nothing created on bad input), ``out`` checked first and locked while the runs
    run, written atomically (``results.write_results``). Ctrl-C cancels what has not finished and
    raises ``RunInterrupted`` with the finished runs (written to ``out``) and the unfinished ones
    marked incomplete, empty; a disk error is ``OutputError`` carrying the Result."""
    from ..master.results import OutputError, check_output, output_lock, write_results
    from ..master.run import RunInterrupted, interruptible
    if out is not None:
        check_output(Path(out))
    _, plans = prepare(scenario, fmu_dir)           # every input checked before anything runs
    check_parameter_ranges(plans)                   # every FMU's parameter ranges too (master.run)
    bundle, tasks = run_tasks(scenario, fmu_dir)
    results: dict[int, dict] = {}
    index = {id(t): i for i, t in enumerate(tasks)}
    interrupted = False
    with output_lock(Path(out)) if out is not None else contextlib.nullcontext():
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=len(tasks), unit="run", desc=scenario.name, disable=None, delay=2.0, leave=False)
        try:
            with Engine(min(jobs or len(tasks), len(tasks)) if not (scheduler or client) else jobs,
                        scheduler, client=client, **(engine_options or {})) as engine:
                engine.map(tasks, bundle, lambda t, r: results.__setitem__(index[id(t)], r), bar)
        except KeyboardInterrupt:   # the engine cancelled the rest; what finished is kept
            interrupted = True
        finally:
            if bar is not None:
                bar.close()
        result = _result(scenario, plans, results, interrupted)
        if out is not None and results:   # interrupted before any run ended: nothing replaces the old
            # a Ctrl-C while writing is only a request, as in master.run.run (whose writing is inside its
            # ``interruptible``): what was computed is written (before, it landed in write_results and the
            # CLI wrote nothing); a second Ctrl-C still stops at once
            with interruptible():
                try:
                    write_results(result, Path(out), plots)
                except OutputError as exc:
                    exc.result = result   # a full disk loses the files, not what was computed
                    raise
    if interrupted:
        raise RunInterrupted(result)
    return result


def _result(scenario, plans, results: dict[int, dict], interrupted: bool) -> Result:
    """The runs in plan order; after Ctrl-C, a run that did not finish is incomplete and empty."""
    runs = []
    for i, (case, seed, cosim, recorder) in enumerate(plans):
        r = results.get(i)
        if r is None and interrupted:
            empty = {"time": np.empty(0), **{f"{c}.{v}": np.empty(0) for c, v in recorder.variables}}
            runs.append(CaseResult(case.name, seed, cosim.parameters, empty, {}, False,
                                   "interrupted by the user before it finished", 0.0))
            continue
        if "columns" not in r:   # the engine lost it, or the worker could not even start the run
            raise RuntimeError(f"run '{case.name}' seed {seed}: {r.get('error')}")
        columns = {k: np.asarray(v, dtype=float) for k, v in r["columns"].items()}
        runs.append(CaseResult(case.name, seed, cosim.parameters, columns, r["kpis"], r["complete"],
                               r["run_error"], r["wall_time"], r.get("kpi_errors", {})))
    first = next((r["run"] for r in results.values() if "run" in r), None)
    if first is None:   # interrupted before any run finished: the plan's own order and notes
        cosim = plans[0][2]
        return Result(scenario, runs, cosim.order, cosim.loop_breaks, list(cosim.warnings), interrupted)
    return Result(scenario, runs, first["order"], first["loop_breaks"], list(first["warnings"]), interrupted)
