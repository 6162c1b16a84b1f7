"""``mrcosim run --jobs N``: a scenario's cases x seeds on the sweep engine.

The result is the one ``master.run.run`` gives (same runs in the same order,
same columns and KPIs to the bit), so the files ``write_results`` writes from
it are byte-identical to a sequential run; only the wall times differ.
"""
from __future__ import annotations

import dataclasses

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
                 fmu_dir=None, progress: bool = False) -> Result:
    """Like ``master.run.run(scenario)``, each (case, seed) a task on the engine."""
    _, plans = prepare(scenario, fmu_dir)           # every input checked before anything runs
    check_parameter_ranges(plans)                   # every FMU's parameter ranges too (master.run)
    bundle, tasks = run_tasks(scenario, fmu_dir)
    results: dict[int, dict] = {}
    index = {id(t): i for i, t in enumerate(tasks)}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(tasks), unit="run", desc=scenario.name, disable=None, delay=2.0, leave=False)
    try:
        with Engine(min(jobs or len(tasks), len(tasks)) if not (scheduler or client) else jobs,
                    scheduler, client=client) as engine:
            engine.map(tasks, bundle, lambda t, r: results.__setitem__(index[id(t)], r), bar)
    finally:
        if bar is not None:
            bar.close()
    runs = []
    for i, ((case, seed, cosim, _), task) in enumerate(zip(plans, tasks)):
        r = results[i]
        if "columns" not in r:   # the engine lost it, or the worker could not even start the run
            raise RuntimeError(f"run '{case.name}' seed {seed}: {r.get('error')}")
        columns = {k: np.asarray(v, dtype=float) for k, v in r["columns"].items()}
        runs.append(CaseResult(case.name, seed, cosim.parameters, columns, r["kpis"], r["complete"],
                               r["run_error"], r["wall_time"]))
    first = results[0]["run"]
    return Result(scenario, runs, first["order"], first["loop_breaks"], list(first["warnings"]))
