"""Benchmark: the paper scenario through every engine, side by side in ONE process.

    PYTHONPATH=src python tools/bench.py [--quick] [--stop-time S] [--seed N] [--json FILE.json]

For each case of scenarios/paper-table4.toml (passive, fuzzy, improved
fuzzy) on one road seed (default: the scenario's first), at the scenario's
step (1 ms) and coupling (Jacobi), it times these engines, one after the
other in this process:

``baseline master``
    the master and the Python-flavour FMUs of commit ``BASELINE`` (before
    the lean master loop, the lazy FMU outputs and the scalar RK4): the
    master's module is read from git (``git show``) and the FMUs are built
    from that commit's sources (``git archive``, cached under
    build/bench-baseline/). Skipped with a message without git history.
``master, python FMUs`` and ``master, native FMUs``
    this tree's master (``mrcosim.master.cosim``) with each FMU flavour.
``pure Python loop``
    the closed loop written by hand in one Python function, on the same
    physics core objects (road of the seed, tanh damper coefficients, the
    project's controller, classical RK4 on scalars, controller sampled every
    1 ms): ``Loop`` of tools/pure_loop.py, 4 RK4 sub-steps per 1 ms,
    its accuracy measured in tests/test_paper_reproduction.py and here (KPI column).
``libcosim, native FMUs``
    libcosim (libcosimpy) running the case's exported SSP with the native
    FMUs: its own fixed-step algorithm (the master's ``jacobi-transfer``),
    its observer recording the KPI signals; stepping time only.
``container engine, native FMUs``
    ``experiment.engine = "container"`` (mrcosim.master.engines): fmpy's
    container FMU (Rust) around the native FMUs with the master's Jacobi
    written into its connections, one fmi2DoStep per macro step, the
    master's recorder reading through the container: the fastest engine
    before the compiled one (its numbers are the master's, bit for bit, tests/test_engines.py).
``container FMU, SSD order, native FMUs``
    the container as ``mrcosim export-container`` writes it for the
    scenario's coupling set to ``sequential-transfer`` (connections in SSD
    order), stepped by raw ctypes calls with one fmi2GetReal of the KPI
    outputs: the container without the master's recorder, and the accuracy
    of the plain transfer order.
``compiled engine, native FMUs``
    ``experiment.engine = "compiled"`` (the default, mrcosim.master.cengine): the master's plan
    executed in C against the native FMUs' function pointers, the recorder and the plausibility
    checks in the same loop (as ``run()`` drives it); stepping time only.
``run(), compiled engine`` and ``run(), master``
    the whole ``mrcosim.master.run.run`` of the case with each engine (scenario read, FMUs
    checked and extracted, parameter ranges checked, instantiation, stepping with recording and
    plausibility checks, KPIs; no files written), per macro step: what a user's script pays.
``C loop``
    the loop as one C program over the native physics
    (``monolithic_c_loop`` of tools/bench_fmus.py: tools/bench_monolith.c,
    the variant's default parameters): the speed limit. It returns no time
    histories (a speed limit, not a physics reference), so its KPI column
    is empty.

Per engine and case: wall time of the stepping loop only (the ``run()`` rows excepted; FMUs
instantiated and initialized before the clock starts, terminated after it
stops; initialization is reported apart), microseconds per 1 ms macro step,
the ratio to the pure Python loop, to the C loop and to the Python master with the native FMUs
(its stepping loop, or its ``run()`` for the ``run()`` rows), the largest relative
difference of the Table 4 KPIs from the monolithic reference
``mrcosim.reference.simulate_reference`` (Radau, rtol 1e-8), and for the
masters the memory per recorded sample (bytes held by the recorder per
output point, all recorded signals and time; the baseline's Python lists
are measured with sys.getsizeof, the new recorder's preallocated arrays by
their size). ``--repeat N`` keeps the fastest of N runs per engine and
case (the others differ by the load of a shared machine). ``--quick`` runs
0.5 s (warm-up 0): the smoke test. The numbers are measurements of this
machine at this moment: nothing asserts on them. ``--json`` writes
everything to a file.
"""
from __future__ import annotations

import argparse
import copy
import importlib.util
import json
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
import types
from io import BytesIO
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO / "tools"))

import numpy as np  # noqa: E402

from mrcosim import metrics  # noqa: E402
from mrcosim.master.converge import loop_config  # noqa: E402
from mrcosim.master.cosim import CoSimulation, Recorder  # noqa: E402
from mrcosim.master.engines import ContainerRun  # noqa: E402
from mrcosim.master.results import TABLE_KPIS, _format  # noqa: E402
from mrcosim.master.run import fmu_paths, prepare  # noqa: E402
from mrcosim.master.scenario import load_scenario  # noqa: E402
from mrcosim.master.ssp import read_ssd  # noqa: E402
from mrcosim.reference import simulate_reference  # noqa: E402

SCENARIO = REPO / "scenarios" / "paper-table4.toml"
BASELINE = "52deea5"   # the branch point of the lean master (tools/make_golden.py: GOLDEN_COMMIT)
BASELINE_CACHE = REPO / "build" / "bench-baseline"
QUICK_STOP_TIME = 0.5


# ----------------------------------------------------------------- engines

def _git(*args: str) -> bytes:
    return subprocess.run(["git", "-C", str(REPO), *args], check=True, capture_output=True).stdout


def baseline_engine(commit: str = BASELINE, cache: Path = BASELINE_CACHE):
    """(master module, FMU folder) of ``commit``; raises RuntimeError with the reason if unavailable."""
    try:
        full = _git("rev-parse", "--verify", f"{commit}^{{commit}}").decode().strip()
        source = _git("show", f"{full}:src/mrcosim/master/cosim.py").decode()
    except (OSError, subprocess.CalledProcessError) as exc:
        raise RuntimeError(f"no git history with commit {commit} ({exc})") from None
    module = types.ModuleType("mrcosim_bench_baseline_cosim")
    module.__file__ = f"{commit}:src/mrcosim/master/cosim.py"
    sys.modules[module.__name__] = module
    exec(compile(source.replace("from .ssp import", "from mrcosim.master.ssp import"), module.__file__, "exec"),
         module.__dict__)
    fmus = cache / full[:12] / "fmus"
    if not (fmus / ".complete").is_file():
        tree = cache / full[:12] / "tree"
        tree.mkdir(parents=True, exist_ok=True)
        with tarfile.open(fileobj=BytesIO(_git("archive", full, "src", "fmus", "models"))) as tar:
            names = tar.getnames()
            if any(n.startswith("/") or ".." in Path(n).parts for n in names):
                raise RuntimeError(f"git archive of {commit} has unsafe entry names")
            tar.extractall(tree, filter="data")
        code = ("import sys; from pathlib import Path; sys.path.insert(0, sys.argv[1]); "
                "from mrcosim.build import build_all; build_all(Path(sys.argv[2]))")
        subprocess.run([sys.executable, "-c", code, str(tree / "src"), str(fmus)], check=True,
                       capture_output=True)
        (fmus / ".complete").write_text(full + "\n")
    return module, fmus


def _recorder_bytes_per_sample(recorder) -> float:
    """Bytes the recorder holds per recorded sample (all signals and the time)."""
    if hasattr(recorder, "bytes_per_sample"):
        return float(recorder.bytes_per_sample)
    rows, times = recorder.rows, recorder.time   # the baseline: lists of Python floats
    held = sys.getsizeof(rows) + sys.getsizeof(times) + sum(sys.getsizeof(t) for t in times)
    held += sum(sys.getsizeof(r) + sum(sys.getsizeof(v) for v in r) for r in rows)
    return held / max(1, len(rows))


def time_master(cosim, recorder, n_steps: int) -> dict:
    """Initialize (untimed), step n_steps with the recorder observing (timed), terminate."""
    recorder.bind(cosim)
    start = time.perf_counter()
    cosim.initialize()
    init = time.perf_counter() - start
    try:
        if hasattr(recorder, "start"):
            recorder.start(cosim, n_steps)
        start = time.perf_counter()
        for _ in range(n_steps):
            cosim.propagate()
            recorder.observe(cosim)
            cosim.step()
        cosim.propagate()
        recorder.observe(cosim)
        wall = time.perf_counter() - start
    finally:
        cosim.terminate()
        for slave in cosim.slaves.values():   # the baseline master leaves its extracted FMUs (issue 11)
            if getattr(slave, "unzipdir", None):
                shutil.rmtree(slave.unzipdir, ignore_errors=True)
    columns = {k: np.asarray(v, dtype=float) for k, v in recorder.columns().items()}
    return {"wall_time": wall, "init_time": init, "columns": columns,
            "bytes_per_sample": _recorder_bytes_per_sample(recorder)}


def time_compiled(cosim, recorder, n_steps: int) -> dict:
    """The compiled engine's run loop (initialize untimed, stepping with recorder and checks timed)."""
    from mrcosim.master import cengine
    timing = {}
    if not cengine.run_compiled(cosim, recorder, n_steps, timing=timing):
        raise RuntimeError(cengine.available())
    columns = {k: np.asarray(v, dtype=float) for k, v in recorder.columns().items()}
    return {"wall_time": timing["wall_time"], "init_time": timing["init_time"], "columns": columns,
            "bytes_per_sample": float(recorder.bytes_per_sample)}


def time_run(scenario, native_dir: Path, engine: str) -> dict:
    """The whole ``run()`` of a one-case scenario on ``engine`` (no files written)."""
    from mrcosim.master.run import run
    one = copy.copy(scenario)
    one.experiment = copy.copy(scenario.experiment)
    one.experiment.engine = engine
    start = time.perf_counter()
    result = run(one, fmu_dir=native_dir)
    wall = time.perf_counter() - start
    (r,) = result.runs
    if not r.complete:
        raise RuntimeError(f"run() on engine {engine}: {r.error}")
    return {"wall_time": wall, "columns": r.columns}


def _flavour_dir(kind: str, folder=None) -> Path:
    """This tree's FMUs of one flavour: ``folder`` if given, else build/fmus/<kind> (built when missing)."""
    from mrcosim.build import all_specs, build_all, kind_dir
    folder = Path(folder) if folder else kind_dir(kind)
    if not all((folder / f"{name}.fmu").is_file() for name in all_specs()):
        build_all(folder, kind=kind)
    return folder


def time_libcosim(scenario, case: str, seed, overrides, native_dir: Path, work: Path) -> dict:
    """libcosim (Open Simulation Platform, C++) running the case's SSP with the native FMUs.

    Its own fixed-step algorithm (the master's ``jacobi-transfer``); wall time of
    ``simulate_until`` only (loading the archive is not counted), its observer recording the
    quarter-car KPI signals."""
    from mrcosim.exchange.libcosim import run_libcosim
    from mrcosim.exchange.ssp_export import export_ssp
    ssp = export_ssp(scenario, case, out=work / f"{case}.ssp", seed=seed, fmu_dir=native_dir, overrides=overrides)
    run = run_libcosim(ssp)
    return {"wall_time": run.wall_time, "columns": run.columns}


def time_container(scenario, case: str, seed, overrides, native_dir: Path, work: Path, n_steps: int,
                   step: float) -> dict:
    """fmpy's container FMU (Rust) around the native FMUs, stepped by raw ctypes calls.

    Per macro step one fmi2DoStep of the container (it steps the four FMUs and transfers their
    connections itself: the master's ``sequential-transfer``) and one fmi2GetReal of the three KPI
    outputs into preallocated arrays; initialization is not counted."""
    import ctypes
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave
    from mrcosim.archive import extract_temp
    from mrcosim.exchange.container import export_container
    fmu = export_container(scenario, case, out=work / f"{case}-container.fmu", seed=seed, fmu_dir=native_dir,
                           overrides=overrides)
    md = read_model_description(fmu)
    unzip = str(extract_temp(fmu))
    names = ("body_acceleration", "suspension_deflection", "tyre_deflection")
    refs = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="bench")
    try:
        slave.instantiate()
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        vrs = (ctypes.c_uint * 3)(*(refs[n] for n in names))
        values = (ctypes.c_double * 3)()
        rows = np.empty((n_steps + 1, 3))
        get, do_step, component = slave.fmi2GetReal, slave.fmi2DoStep, slave.component
        start = time.perf_counter()
        get(component, vrs, 3, values)
        rows[0] = values
        for k in range(n_steps):
            if do_step(component, k * step, step, 1) != 0:
                raise RuntimeError(f"container doStep at t = {k * step:g} s failed")
            get(component, vrs, 3, values)
            rows[k + 1] = values
        wall = time.perf_counter() - start
        slave.terminate()
    finally:
        slave.freeInstance()
        shutil.rmtree(unzip, ignore_errors=True)
    columns = {"time": step * np.arange(n_steps + 1)}
    columns.update({f"Vehicle.{n}": rows[:, i] for i, n in enumerate(names)})
    return {"wall_time": wall, "columns": columns}


def _c_loop_hook():
    path = REPO / "tools" / "bench_fmus.py"
    if not path.is_file():
        return None, "tools/bench_fmus.py not found"
    spec = importlib.util.spec_from_file_location("mrcosim_bench_fmus", path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as exc:   # another branch's tool: its failure only skips the row
        return None, f"tools/bench_fmus.py does not import here ({type(exc).__name__}: {exc})"
    fn = getattr(module, "monolithic_c_loop", None)
    if fn is None:
        return None, "tools/bench_fmus.py has no monolithic_c_loop() (the native branch adds it)"
    return fn, None


# ----------------------------------------------------------------- the bench

def _kpis(columns: dict, cfg, warmup: float) -> dict:
    """Table 4 KPIs of a run; columns named as the master records them or as the loops return them."""
    signals = {k: np.asarray(columns.get(f"Vehicle.{k}", columns.get(k)))
               for k in ("body_acceleration", "suspension_deflection", "tyre_deflection")}
    kt = float(cfg.vehicle["kt"])
    static = (float(cfg.vehicle["ms"]) + float(cfg.vehicle["mu"])) * 9.80665
    return metrics.kpis(np.asarray(columns["time"]), signals, warmup=warmup, kt=kt, static_load=static)


def bench(scenario=SCENARIO, stop_time=None, seed=None, fmu_dirs=None, baseline: bool = True, repeat: int = 1,
          log=lambda text: print(text, file=sys.stderr, flush=True), only=None) -> dict:
    """``only``: substrings of engine names; when given, only the engines whose name holds one are timed."""
    def wanted(name: str) -> bool:
        return not only or any(part in name for part in only)
    baseline = baseline and wanted("baseline master")
    overrides = [] if stop_time is None else [f"experiment.stop_time={float(stop_time)!r}"]
    if stop_time is not None and load_scenario(scenario).experiment.warmup >= stop_time:
        overrides.append("experiment.warmup=0.0")
    sc = load_scenario(scenario, overrides)
    seed = seed if seed is not None else (sc.experiment.seeds[0] if sc.experiment.seeds else None)
    if seed is not None:
        overrides.append(f"experiment.seeds=[{int(seed)}]")
    sc = load_scenario(scenario, overrides)
    exp = sc.experiment
    system = read_ssd(sc.system_path)
    fmu_names = {c.name: Path(c.fmu_name).stem for c in system.components}
    period = exp.step * exp.step_multiples.get("Controller", 1)
    n = exp.n_steps
    skipped = {}
    old = None
    if baseline:
        try:
            log(f"baseline {BASELINE}: master from git, FMUs built from its sources (cached)")
            old = baseline_engine()
        except (RuntimeError, subprocess.CalledProcessError) as exc:
            skipped["baseline master"] = str(exc).splitlines()[0]
    flavour_dirs = {kind: _flavour_dir(kind, (fmu_dirs or {}).get(kind)) for kind in ("python", "native")
                    if kind == "native" or wanted(f"master, {kind} FMUs")}
    c_loop, why = _c_loop_hook()
    if c_loop is None:
        skipped["C loop"] = why
    import pure_loop as pure_loop_module   # the hand-written pure-Python loop (tools/pure_loop.py)
    pure_loop = pure_loop_module.Loop()
    rows = []
    for case in sc.cases:
        one = copy.copy(sc)
        one.cases = [case]
        _, plans = prepare(one, flavour_dirs["native"])
        _, _, cosim, recorder = plans[0]
        params = cosim.parameters
        cfg = loop_config(fmu_names, params)
        cfg.controller_period = period
        log(f"{case.name}: reference")
        ref = simulate_reference(cfg, exp.stop_time, period)
        ref_kpis = _kpis(ref, cfg, exp.warmup)
        engines = {}
        controller = dict(params.get("Controller", {}))

        def best(name, run_once):
            """The fastest of ``repeat`` runs (the others differ by the load of a shared machine only)."""
            if not wanted(name):
                return
            runs = []
            for _ in range(repeat):
                log(f"{case.name}: {name}")
                runs.append(run_once())
            engines[name] = min(runs, key=lambda r: r["wall_time"])

        if old is not None:
            module, old_fmus = old
            paths = {c.name: old_fmus / c.fmu_name for c in system.components}
            best("baseline master", lambda: time_master(
                module.CoSimulation(system, paths, params, exp.step, coupling=exp.coupling,
                                    step_multiples=exp.step_multiples, stop_time=exp.stop_time),
                module.Recorder(recorder.variables, exp.record_every), n))
        for kind, folder in flavour_dirs.items():
            best(f"master, {kind} FMUs", lambda folder=folder: time_master(
                CoSimulation(system, fmu_paths(system, folder), params, exp.step, coupling=exp.coupling,
                             step_multiples=exp.step_multiples, stop_time=exp.stop_time),
                Recorder(recorder.variables, exp.record_every), n))

        with tempfile.TemporaryDirectory() as work:
            best("libcosim, native FMUs", lambda: time_libcosim(scenario, case.name, seed, overrides,
                                                                 flavour_dirs["native"], Path(work)))
            best("container FMU, SSD order, native FMUs", lambda: time_container(
                scenario, case.name, seed, overrides + ['experiment.coupling="sequential-transfer"'],
                flavour_dirs["native"], Path(work), n, exp.step))
        best("container engine, native FMUs", lambda: time_master(
            ContainerRun(CoSimulation(system, fmu_paths(system, flavour_dirs["native"]), params, exp.step,
                                      coupling=exp.coupling, step_multiples=exp.step_multiples,
                                      stop_time=exp.stop_time), recorder.variables),
            Recorder(recorder.variables, exp.record_every), n))

        from mrcosim.master.cengine import available
        if available() is None:
            def compiled():   # a freshly prepared run: its recorder carries the plausibility checks
                _, _, cosim_, recorder_ = prepare(one, flavour_dirs["native"])[1][0]
                return time_compiled(cosim_, recorder_, n)
            best("compiled engine, native FMUs", compiled)
            for engine in ("compiled", "master"):
                best(f"run(), {engine}" if engine == "master" else "run(), compiled engine",
                     lambda engine=engine: time_run(one, flavour_dirs["native"], engine))
        else:
            skipped["compiled engine"] = available()

        def pure():
            start = time.perf_counter()
            columns = pure_loop.simulate(controller, seed, stop_time=exp.stop_time, period=period)
            return {"wall_time": time.perf_counter() - start, "columns": columns}
        best("pure Python loop", pure)
        if c_loop is not None and wanted("C loop"):
            log(f"{case.name}: C loop")
            engines["C loop"] = c_loop(controller, seed, exp.stop_time, period)
        for name, res in engines.items():
            kpis = _kpis(res["columns"], cfg, exp.warmup) if res["columns"] is not None else None
            rows.append({"case": case.name, "engine": name, "steps": n, "wall_time": res["wall_time"],
                         "init_time": res.get("init_time"), "us_per_step": 1e6 * res["wall_time"] / n,
                         "bytes_per_sample": res.get("bytes_per_sample"),
                         "n_signals": None if res["columns"] is None else len(res["columns"]) - 1,
                         "max_kpi_relative_difference": None if kpis is None else
                         max(abs(kpis[k] / ref_kpis[k] - 1.0) for k in TABLE_KPIS)})
        base = {name: engines[name]["wall_time"] for name in ("pure Python loop", "C loop", "master, native FMUs",
                                                             "run(), master") if name in engines}
        for row in rows[-len(engines):]:
            row["ratio_to_pure_python"] = row["wall_time"] / base["pure Python loop"] \
                if "pure Python loop" in base else None
            # against the Python master measured in this process: the loop against its loop, run() against run()
            master = "run(), master" if row["engine"].startswith("run()") else "master, native FMUs"
            row["ratio_to_master"] = row["wall_time"] / base[master] if master in base else None
            row["ratio_to_c"] = row["wall_time"] / base["C loop"] if "C loop" in base else None
            if row["engine"].startswith("master, ") and "baseline master" in engines:
                row["speedup_vs_baseline"] = engines["baseline master"]["wall_time"] / row["wall_time"]
    return {"scenario": sc.name, "stop_time": exp.stop_time, "step": exp.step, "coupling": exp.coupling,
            "seed": seed, "controller_period": period, "baseline_commit": BASELINE, "repeat": repeat,
            "skipped": skipped,
            "rows": rows}


def table(data: dict) -> str:
    def num(v, fmt):
        return "-" if v is None else format(v, fmt)
    head = ["case", "engine", "us/step", "x pure Python", "x C", "x master", "x faster than baseline", "init [s]",
            "B/sample (signals)", "max KPI diff vs reference [%]"]
    rows = [[r["case"], r["engine"], f"{r['us_per_step']:.1f}", num(r["ratio_to_pure_python"], ".2f"),
             num(r["ratio_to_c"], ".2f"), num(r.get("ratio_to_master"), ".3f"), num(r.get("speedup_vs_baseline"), ".2f"), num(r["init_time"], ".2f"),
             "-" if r["bytes_per_sample"] is None else f"{r['bytes_per_sample']:.0f} ({r['n_signals']})",
             num(None if r["max_kpi_relative_difference"] is None else 100 * r["max_kpi_relative_difference"], ".3f")]
            for r in data["rows"]]
    title = (f"{data['scenario']}: {data['stop_time']:g} s, seed {data['seed']}, step {1e3 * data['step']:g} ms, "
             f"{data['coupling']}; one process; us/step = stepping loop wall time / macro steps")
    text = title + "\n" + _format(head, rows)
    for name, why in data["skipped"].items():
        text += f"\nskipped {name}: {why}"
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help=f"{QUICK_STOP_TIME} s instead of the scenario's stop time")
    ap.add_argument("--stop-time", type=float, help="stop time in s (overrides --quick)")
    ap.add_argument("--seed", type=int, help="road seed (default: the scenario's first)")
    ap.add_argument("--scenario", default=str(SCENARIO), help="scenario file (default paper-table4.toml)")
    ap.add_argument("--python-fmus", metavar="DIR", help="this tree's Python-flavour FMUs "
                                                          "(default build/fmus/python, built when missing)")
    ap.add_argument("--native-fmus", metavar="DIR", help="this tree's native FMUs (default build/fmus/native)")
    ap.add_argument("--repeat", type=int, default=1, help="runs per engine and case; the fastest counts")
    ap.add_argument("--no-baseline", action="store_true", help="leave out the baseline master")
    ap.add_argument("--only", action="append", metavar="TEXT",
                    help="time only the engines whose name contains TEXT (repeatable), e.g. --only 'run()' "
                         "--only 'C loop' --only 'compiled engine'")
    ap.add_argument("--json", "--out", dest="json", help="write the measurements to this JSON file")
    args = ap.parse_args(argv)
    stop = args.stop_time if args.stop_time is not None else (QUICK_STOP_TIME if args.quick else None)
    try:
        data = bench(args.scenario, stop, args.seed, {"python": args.python_fmus, "native": args.native_fmus},
                     baseline=not args.no_baseline,
                     repeat=max(1, args.repeat), only=args.only)
    except ValueError as exc:   # ScenarioError / ConfigurationError: one line, no traceback
        print(f"bench: error: {exc}", file=sys.stderr)
        return 2
    print(table(data))
    if args.json:
        Path(args.json).write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
