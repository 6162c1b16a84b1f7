#!/usr/bin/env python3
"""Parallel efficiency and overhead of the sweep engine (docs/sweeps.md).

    .venv/bin/python tools/bench_sweep.py [--points 8] [--stop-time 2.0] [--engine master|container] [--tune]

The same K points (paper-table4 'fuzzy', one road seed, K body masses) run
three ways, in this process:

* serial: ``point.run_point`` called K times in this process;
* the engine's local worker processes (``local.LocalPool``), 1 worker then 2, and
  with ``--cluster`` also the Dask LocalCluster of 1 then 2 (``Engine(cluster=True)``, the
  engine before issue 17's local pool), through ``Engine.map``.
  Each engine is started and warmed first (one point per worker, so the
  bundle is on disk and the FMU code imported there): start-up is reported
  on its own, not mixed into the per-point figures.

Parallel efficiency = serial time / (N x parallel time), goal >= 0.9 per
core for points of >= 0.5 s. Engine overhead per point, two ways: (1-worker
time - serial time) / K, which on a loaded machine also holds the load's
drift between the runs; and (N x parallel time - the time the points spent
inside ``run_point`` on the workers) / K: the time a worker was not running
a point (scheduling, transfer, the result's trip back), independent of how
fast the machine ran the points themselves. CPU time per point (in the
point function) is printed too: it shows whether a point costs more CPU in
a worker than in this process. Points per hour = 3600 x K / (2-worker time). The machine's load
average is printed beside: on a shared machine other processes take cores
too, and the efficiency is then bounded by what the machine gave us.

``--tune``: the same skyhook-gain search (grid of 4, bounded Nelder-Mead, 12
evaluations, 10 s of road seed 1) with ``mrcosim tune``'s engine on 2
workers and with the hand-written pure-Python loop (tools/pure_loop.py, which
tools/tune_controllers.py evaluated with before it went through the product) in
this process.
``--yardstick`` (issue 17 item 3): only ``bench_yardstick``, the sweep on 2
workers against a ``multiprocessing.Pool(2)`` mapping ``mrcosim.master.run.run``
over the same points, back to back, with the ratio of points per hour, the CPU
of both process trees and whether the KPIs are bit-identical; ``--cluster`` adds
the same sweep on the Dask LocalCluster (the engine before the local pool) as a
third, the baseline measured beside the other two:

    .venv/bin/python tools/bench_sweep.py --yardstick --points 16 --stop-time 10 --repeats 3 --cluster

Nothing is asserted; figures are printed (and written with --json).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "tools"))

SCENARIO = ROOT / "scenarios" / "paper-table4.toml"


def make_sweep(tmp: Path, k: int, stop_time: float, engine: str = "master", warm: int = 4):
    from mrcosim.sweep.definition import load_sweep
    masses = [350.0 + 10.0 * i for i in range(k + warm)]   # ``warm`` more for the warm-up points
    path = tmp / "bench.toml"
    path.write_text(f"""[sweep]
scenario = "{SCENARIO}"
cases = ["fuzzy"]
seeds = [2]
[sweep.set]
"experiment.stop_time" = {stop_time!r}
"experiment.warmup" = {min(1.0, stop_time / 4)!r}
"experiment.engine" = "{engine}"
[sweep.grid]
"components.Vehicle.parameters.ms" = {masses!r}
""")
    return load_sweep(path)


def timed_map(engine, tasks, bundle) -> tuple[float, list[dict]]:
    results = []
    t = time.perf_counter()
    engine.map(tasks, bundle, lambda task, r: results.append(r))
    return time.perf_counter() - t, results


def _rss(pids) -> list[float]:
    import psutil
    return sorted(psutil.Process(pid).memory_info().rss / 2**20 for pid in pids)


def bench_engine(k: int, stop_time: float, engine: str = "master", cluster: bool = False) -> dict:
    import tempfile
    from mrcosim.sweep.engine import Engine
    from mrcosim.sweep.point import run_point
    from mrcosim.sweep.study import bundle_for, make_tasks
    tmp = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    sweep = make_sweep(tmp, k, stop_time, engine)
    bundle, system_file = bundle_for(sweep.scenario)
    tasks = [t for _, t in make_tasks(sweep, bundle, system_file, False)]
    warm, work = tasks[:4], tasks[4:]
    run_point(warm[0], bundle)                     # this process warm too
    t = time.perf_counter()
    serial = [run_point(task, bundle) for task in work]
    serial_s = time.perf_counter() - t
    kpis = [r["kpis"] for r in serial]
    out = {"points": k, "stop_time": stop_time, "engine": engine, "serial_s": serial_s, "point_s": serial_s / k,
           "point_cpu_s": sum(r["cpu_time"] for r in serial) / k, "load_before": os.getloadavg()[0]}
    for kind in ("pool", "cluster") if cluster else ("pool",):
        for n in (1, 2):
            t = time.perf_counter()
            # a worker process even for n = 1 (Engine(workers=1) alone would run in this process)
            with Engine(workers=n, cluster="dask" if kind == "cluster" else "pool") as e:
                start_s = time.perf_counter() - t
                timed_map(e, warm[:1] if n == 1 else warm[1:1 + n], bundle)
                par_s, results = timed_map(e, work, bundle)
                rss = _rss(e.worker_pids())
            by_key = {r["key"]: r["kpis"] for r in results}
            identical = [by_key[task.key] for task in work] == kpis
            inside = sum(r["wall_time"] for r in results)
            out[f"{kind}_{n}"] = {"startup_s": start_s, "time_s": par_s, "efficiency": serial_s / (n * par_s),
                                  # busy time outside the point function, per point: scheduling, transfer, results
                                  "engine_overhead_per_point_s": (n * par_s - inside) / k,
                                  "point_cpu_s": sum(r["cpu_time"] for r in results) / k,
                                  "point_wall_s": inside / k,
                                  "kpis_identical_to_serial": identical, "load": os.getloadavg()[0],
                                  "worker_rss_mb": rss}
    out["overhead_per_point_s"] = (out["pool_1"]["time_s"] - serial_s) / k
    out["points_per_hour_2_workers"] = 3600.0 * k / out["pool_2"]["time_s"]
    return out


def _yardstick_point(scenario) -> dict:
    """One point as a user's script runs it: ``run`` on the point's scenario, the FMUs of the build folder."""
    from mrcosim.master.run import run
    return {k: float(v) for k, v in run(scenario).runs[0].kpis.items()}


def bench_yardstick(k: int, stop_time: float, repeats: int = 1, cluster: bool = False) -> dict:
    """``mrcosim sweep`` on 2 workers against the yardstick, back to back, ``repeats`` times each (alternating):
    a ``multiprocessing.Pool(2)`` mapping ``mrcosim.master.run.run`` over the same K points, from this process.

    Both are timed whole, start-up of the pool or of the cluster included (what a command or a script costs):
    the sweep through ``study.run_sweep`` (the command without argument parsing and imports, table written,
    no plots), the pool from ``Pool(2)`` to its close. Parallel efficiency of the engine: its in-process run of
    the K points (``Engine(workers=1)``, what ``--workers 1`` does) / (2 x its warm 2-worker map)."""
    import multiprocessing
    import tempfile
    from mrcosim.sweep.engine import Engine
    from mrcosim.sweep.study import bundle_for, make_tasks, run_sweep
    tmp = Path(tempfile.mkdtemp(prefix="bench_yardstick_"))
    sweep = make_sweep(tmp, k, stop_time, warm=0)
    bundle, system_file = bundle_for(sweep.scenario)
    tasks = [t for _, t in make_tasks(sweep, bundle, system_file, False)]
    import resource

    def cpu() -> float:   # this process and its finished children (the pool's, the cluster's workers)
        return sum(r.ru_utime + r.ru_stime for r in (resource.getrusage(resource.RUSAGE_SELF),
                                                     resource.getrusage(resource.RUSAGE_CHILDREN)))
    sweeps, pools, sweep_cpu, pool_cpu, clusters, cluster_cpu = [], [], [], [], [], []
    for i in range(repeats):
        c = cpu()
        t = time.perf_counter()
        ctx = multiprocessing.get_context("spawn")   # what a script gets on macOS and Windows, and the cluster does
        with ctx.Pool(2) as pool:
            yard = pool.map(_yardstick_point, [task.scenario for task in tasks], chunksize=1)
        pools.append(time.perf_counter() - t)
        pool_cpu.append(cpu() - c)
        c = cpu()
        t = time.perf_counter()
        outcome = run_sweep(sweep, tmp / f"out{i}", workers=2, progress=False, plots=False)
        sweeps.append(time.perf_counter() - t)
        sweep_cpu.append(cpu() - c)
        if cluster:   # the same sweep on the Dask LocalCluster: the engine before the local pool, the baseline
            c = cpu()
            t = time.perf_counter()
            old = run_sweep(sweep, tmp / f"cluster{i}", workers=2, progress=False, plots=False,
                            engine_options={"cluster": "dask"})
            clusters.append(time.perf_counter() - t)
            cluster_cpu.append(cpu() - c)
            assert [r["key"] for r in old.rows] == [r["key"] for r in outcome.rows]
    by_key = {task.key: i for i, task in enumerate(tasks)}
    rows = sorted((r for r in outcome.rows if r["key"] in by_key), key=lambda r: by_key[r["key"]])
    sweep_kpis = [{name: r[name] for name in yard[0]} for r in rows]
    with Engine(workers=1) as engine:
        serial_s, serial = timed_map(engine, tasks, bundle)
    with Engine(workers=2) as engine:
        timed_map(engine, tasks[:2], bundle)   # warm: bundle folder made, FMU code imported on both
        par_s, par = timed_map(engine, tasks, bundle)
    old_rows = sorted((r for r in old.rows if r["key"] in by_key), key=lambda r: by_key[r["key"]]) if cluster else []
    old_kpis = [{name: r[name] for name in yard[0]} for r in old_rows] if cluster else None
    return {"points": k, "stop_time": stop_time, "pool_s": pools, "sweep_s": sweeps,
            "pool_cpu_s": pool_cpu, "sweep_cpu_s": sweep_cpu,
            "ratio_points_per_hour": [p / s for p, s in zip(pools, sweeps)],
            "cluster_s": clusters, "cluster_cpu_s": cluster_cpu,
            "cluster_ratio_points_per_hour": [p / s for p, s in zip(pools, clusters)],
            "cluster_kpis_identical": old_kpis == yard if cluster else None,
            "kpis_identical": sweep_kpis == yard and len(rows) == k,
            "serial_s": serial_s, "warm_2_workers_s": par_s, "efficiency": serial_s / (2 * par_s),
            "engine_kpis_identical": sorted(map(str, (r["kpis"] for r in par))) == sorted(map(str, yard))
            and [r["kpis"] for r in serial] == yard,
            "load": os.getloadavg()[0]}


def _cpu(who: str = "both") -> float:
    """CPU seconds of this process ("self"), of its reaped children ("children": the engines' workers once
    closed) or both."""
    import resource
    kinds = {"self": (resource.RUSAGE_SELF,), "children": (resource.RUSAGE_CHILDREN,),
             "both": (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)}[who]
    return sum(r.ru_utime + r.ru_stime for r in map(resource.getrusage, kinds))


def bench_startup(repeats: int = 3, cluster: bool = False) -> dict:
    """What starting the engine costs before its points (``sweep/cli.ENGINE_STARTUP_S``): the wall and CPU time
    of a whole ``Engine(workers=2)`` (start, two points of 0.1 s, close) less the same two points in this
    process, warm. The points are tiny, so what is left is the start-up: worker processes, their imports, the
    bundle written and its FMUs extracted in each worker, the close."""
    import tempfile
    from mrcosim.sweep.engine import Engine
    from mrcosim.sweep.study import bundle_for, make_tasks
    tmp = Path(tempfile.mkdtemp(prefix="bench_startup_"))
    sweep = make_sweep(tmp, 2, 0.1, warm=0)
    bundle, system_file = bundle_for(sweep.scenario)
    tasks = [t for _, t in make_tasks(sweep, bundle, system_file, False)]
    with Engine(workers=1) as engine:
        timed_map(engine, tasks, bundle)   # warm: imports, bundle folder
        c = _cpu()
        serial_s, _ = timed_map(engine, tasks, bundle)
        serial_cpu = _cpu() - c
    out = {"serial_s": serial_s, "serial_cpu_s": serial_cpu, "load_before": os.getloadavg()[0]}
    for kind in ("pool", "dask") if cluster else ("pool",):
        walls, cpus, workers_cpu = [], [], []
        for _ in range(repeats):
            c, w = _cpu(), _cpu("children")
            t = time.perf_counter()
            with Engine(workers=2, cluster=kind) as engine:
                _, results = timed_map(engine, tasks, bundle)
            walls.append(time.perf_counter() - t - serial_s)
            cpus.append(_cpu() - c - serial_cpu)
            workers_cpu.append(_cpu("children") - w)   # the two points included (serial_cpu of them)
            assert [r["status"] for r in results] == ["ok", "ok"], results
        out[kind] = {"startup_s": walls, "startup_cpu_s": cpus, "workers_cpu_s": workers_cpu}
    out["load_after"] = os.getloadavg()[0]
    return out


def bench_tune() -> dict:
    """The same search with the product's engine (2 workers) and with the pure-Python loop (tools/pure_loop.py)."""
    import math
    import tempfile
    import pure_loop
    from mrcosim.sweep.tune import grid_then_nelder_mead, load_tune, objective, tune
    tmp = Path(tempfile.mkdtemp(prefix="bench_tune_"))
    key = "components.Controller.parameters.skyhook.c_sky"
    path = tmp / "tune.toml"
    path.write_text(f"""[tune]
scenario = "{SCENARIO}"
case = "fuzzy"
baseline = "passive"
train_seeds = [1]
test_seeds = [2]
[tune.parameters]
"components.Controller.parameters.variant" = {{ grid = ["skyhook_continuous"] }}
"{key}" = {{ grid = [1000.0, 2000.0, 4000.0, 6000.0], bounds = [500.0, 8000.0], scale = "log", digits = 1 }}
[tune.nelder_mead]
maxfev = 12
""")
    spec = load_tune(path)
    t = time.perf_counter()
    doc = tune(spec, tmp / "out", workers=2, progress=False, log=lambda m: None)
    product_s = time.perf_counter() - t
    loop = pure_loop.Loop()
    t = time.perf_counter()
    passive = loop.run(None, 1, stop_time=10.0)

    def evaluate(cands):
        return [objective(loop.run({"variant": "skyhook_continuous", "skyhook.c_sky": c[key]}, 1, stop_time=10.0),
                          passive) for c in cands]
    res = grid_then_nelder_mead(evaluate, [{key: v} for v in (1000.0, 2000.0, 4000.0, 6000.0)],
                                lambda c: [math.log(c[key])],
                                lambda x, b: {key: round(math.exp(float(x[0])), 1)},
                                [(math.log(500.0), math.log(8000.0))], {"maxfev": 12, "xatol": 1e-3, "fatol": 1e-5})
    fast_s = time.perf_counter() - t
    return {"product": {"wall_s": product_s, "search_s": doc["search_wall_time"], "tuned": doc["tuned"][key],
                        "J_train": doc["J_train"], "candidates": doc["candidates"], "points": doc["points_run"],
                        "J_test_tuned": doc["report"]["test"]["tuned"]["J"][0]},
            "fast_loop": {"wall_s": fast_s, "tuned": res.best[key], "J_train": res.value,
                          "candidates": len(res.history)}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--points", type=int, default=8)
    ap.add_argument("--stop-time", type=float, default=2.0, help="s of simulated time per point")
    ap.add_argument("--tune", action="store_true",
                    help="also compare a tune with the pure-Python loop (tools/pure_loop.py)")
    ap.add_argument("--engine", choices=("master", "container"), default="master",
                    help="the scenario's experiment.engine for every point (master/engines.py)")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--yardstick", action="store_true",
                    help="only the sweep on 2 workers against multiprocessing.Pool(2) over run() (issue 17)")
    ap.add_argument("--repeats", type=int, default=3, help="back-to-back pairs for --yardstick")
    ap.add_argument("--cluster", action="store_true",
                    help="also the Dask LocalCluster (Engine(cluster='dask'), the engine before the local pool)")
    ap.add_argument("--startup", action="store_true",
                    help="only the engine's start-up on 2 workers (sweep/cli.ENGINE_STARTUP_S)")
    args = ap.parse_args(argv)
    if args.startup:
        s_ = bench_startup(args.repeats, args.cluster)
        print(f"engine start-up on 2 workers, beyond two warm in-process points of 0.1 s ({s_['serial_s']:.2f} s; "
              f"load average {s_['load_before']:.1f} before, {s_['load_after']:.1f} after, {os.cpu_count()} cores):")
        for kind in ("pool", "dask"):
            if kind in s_:
                print(f"  {'local pool' if kind == 'pool' else 'Dask LocalCluster'}: wall "
                      f"{', '.join(f'{v:.2f}' for v in s_[kind]['startup_s'])} s; CPU "
                      f"{', '.join(f'{v:.2f}' for v in s_[kind]['startup_cpu_s'])} s, of which the worker processes "
                      f"{', '.join(f'{v:.2f}' for v in s_[kind]['workers_cpu_s'])} s (with the two points)")
        if args.json:
            args.json.write_text(json.dumps({"startup": s_}, indent=1) + "\n")
        return 0
    if args.yardstick:
        y = bench_yardstick(args.points, args.stop_time, args.repeats, args.cluster)
        print(f"{y['points']} points of {y['stop_time']:g} s (load average {y['load']:.1f} on {os.cpu_count()} cores), "
              f"back to back, whole (start-up included):")
        for p, s_, r in zip(y["pool_s"], y["sweep_s"], y["ratio_points_per_hour"]):
            print(f"  Pool(2) over run(): {p:.2f} s; sweep on 2 workers: {s_:.2f} s; "
                  f"points per hour sweep / Pool(2): {r:.3f}")
        for c_, r in zip(y["cluster_s"], y["cluster_ratio_points_per_hour"]):
            print(f"  baseline, the sweep on the Dask LocalCluster of 2: {c_:.2f} s; "
                  f"points per hour / Pool(2): {r:.3f}")
        print(f"  CPU (this process and its children), Pool(2): {', '.join(f'{c:.1f}' for c in y['pool_cpu_s'])} s; "
              f"sweep: {', '.join(f'{c:.1f}' for c in y['sweep_cpu_s'])} s"
              + (f"; LocalCluster: {', '.join(f'{c:.1f}' for c in y['cluster_cpu_s'])} s" if y["cluster_s"] else ""))
        if y["cluster_s"]:
            print(f"  KPIs of the LocalCluster sweep identical to the Pool(2)'s run(): {y['cluster_kpis_identical']}")
        print(f"  KPIs of the sweep identical to the Pool(2)'s run(): {y['kpis_identical']}")
        print(f"  engine, warm: in process {y['serial_s']:.2f} s, 2 workers {y['warm_2_workers_s']:.2f} s, "
              f"parallel efficiency {y['efficiency']:.3f}; KPIs identical: {y['engine_kpis_identical']}")
        if args.json:
            args.json.write_text(json.dumps({"yardstick": y}, indent=1) + "\n")
        return 0
    res = {"engine": bench_engine(args.points, args.stop_time, args.engine, args.cluster)}
    e = res["engine"]
    print(f"{e['points']} points of {e['stop_time']:g} s simulated (engine {e['engine']}), "
          f"{e['point_s']:.2f} s each serially, CPU {e['point_cpu_s']:.2f} s "
          f"(load average {e['load_before']:.1f} on {os.cpu_count()} cores)")
    for name in [k_ for k_ in e if k_.startswith(("pool_", "cluster_"))]:
        w, n = e[name], int(name.rsplit("_", 1)[1])
        engine_name = "local pool" if name.startswith("pool") else "Dask LocalCluster"
        print(f"  {engine_name}, {n} worker(s): {w['time_s']:.2f} s (start-up {w['startup_s']:.1f} s), efficiency "
              f"{w['efficiency']:.3f}, KPIs identical to serial: {w['kpis_identical_to_serial']} "
              f"(load {w['load']:.1f}); per point in the worker {w['point_wall_s']:.2f} s wall, {w['point_cpu_s']:.2f} s CPU; "
              f"engine time outside the points {1e3 * w['engine_overhead_per_point_s']:.0f} ms per point; "
              f"worker memory (RSS) {', '.join(f'{m:.0f}' for m in w['worker_rss_mb'])} MB")
    print(f"  1 worker - serial, per point: {1e3 * e['overhead_per_point_s']:.0f} ms; "
          f"points per hour on 2 workers: {e['points_per_hour_2_workers']:.0f}")
    if args.tune:
        res["tune"] = bench_tune()
        p, f = res["tune"]["product"], res["tune"]["fast_loop"]
        print(f"tune (skyhook c_sky, grid 4 + Nelder-Mead 12, 10 s of seed 1): product on 2 workers "
              f"{p['wall_s']:.0f} s (search {p['search_s']:.0f} s, c_sky {p['tuned']:g}, J {p['J_train']:.4f}); "
              f"pure loop in-process {f['wall_s']:.1f} s (c_sky {f['tuned']:g}, J {f['J_train']:.4f}); "
              f"ratio {p['search_s'] / f['wall_s']:.1f}")
    if args.json:
        args.json.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
