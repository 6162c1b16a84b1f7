"""``mrcosim sweep``, ``mrcosim tune`` and ``mrcosim run --jobs``: studies on the engine (docs/sweeps.md)."""
from __future__ import annotations

import sys
from pathlib import Path

EXIT_INTERRUPTED = 130   # the shell's code for a Ctrl-C


def _positive_int(text: str) -> int:
    import argparse
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return n


# When `mrcosim run` without --jobs starts workers (issue 17): a run costs about STEP_COST_S per macro step
# in process, the engine about ENGINE_STARTUP_S before its first step. Workers are started only when the
# estimated in-process time pays that start-up PAYS_OFF times over. STEP_COST_S is the compiled engine's
# (the default) whole run() per macro step, set-up, range checks and KPIs included, writing not (the parent
# writes either way): tools/bench.py's "run(), compiled engine" row, in CPU seconds as tools/bench_run.py
# gives it, paper-table4 seed 2, 10 s at 1 ms: 7.8-9.0 us per step for the three cases (main's run() 13.7-15.9
# in the same measurements; docs/convergence.md, section 8). It was 70 us with the Python master and writing.
# ENGINE_STARTUP_S is the local pool's start on 2 workers in CPU seconds, like STEP_COST_S (two spawned
# interpreters importing mrcosim.master.run, the bundle sent and its FMUs extracted in each, the close):
# `tools/bench_sweep.py --startup --repeats 3` gave 1.34-1.58 s (load 14-17 on 2 cores, where its wall time,
# 4.5-5.7 s, was the load's); the Dask LocalCluster it replaced took 4.1-5.3 s of CPU in the same run, which
# was the 4.0 s here before (docs/sweeps.md, "Against the yardstick").
STEP_COST_S = 9e-6
ENGINE_STARTUP_S = 1.5
PAYS_OFF = 4


def add_cluster_arguments(p) -> None:
    """--scheduler, its TLS credentials and --dashboard (docs/sweeps.md, "A cluster by hand")."""
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on an existing Dask cluster, tls://host:8786 (default $DASK_SCHEDULER_ADDRESS)")
    p.add_argument("--tls-ca-file", metavar="PEM", help="CA certificate of the cluster (with --scheduler tls://...)")
    p.add_argument("--tls-cert", metavar="PEM", help="this client's certificate, signed by that CA")
    p.add_argument("--tls-key", metavar="PEM", help="this client's private key")
    p.add_argument("--dashboard", action="store_true",
                   help="run the local workers as a Dask LocalCluster, with its dashboard on 127.0.0.1:8787 "
                        "(default: the engine's own worker processes, no dashboard, 3-4 s of CPU quicker to start)")


def add_jobs_argument(p) -> None:
    p.add_argument("--jobs", type=_positive_int, default=None, metavar="N",
                   help="run the cases x seeds as N worker processes on the sweep engine (1 = in this "
                        "process); results and files are the same either way. Default: in this process "
                        f"unless runs x macro steps x {STEP_COST_S * 1e6:g} us is at least {PAYS_OFF} times "
                        f"the engine's start-up of about {ENGINE_STARTUP_S:g} s, then one worker per core")
    add_cluster_arguments(p)


def engine_options(args) -> dict:
    """Engine keywords from the cluster arguments; a warning for a scheduler without TLS; UserError if unusable."""
    import os
    from ..errors import UserError
    from .engine import EngineError, insecure, tls_security
    try:
        security = tls_security(getattr(args, "tls_ca_file", None), getattr(args, "tls_cert", None),
                                getattr(args, "tls_key", None))
    except EngineError as exc:
        raise UserError(str(exc)) from None
    address = getattr(args, "scheduler", None) or os.environ.get("DASK_SCHEDULER_ADDRESS")
    if address and insecure(address):
        _log(f"warning: {address} has no authentication: whoever reaches it can run code in this process and on "
             f"its workers; use tls:// (docs/sweeps.md, \"A cluster by hand\")")
    return {"security": security, "dashboard": bool(getattr(args, "dashboard", False))}


def runs_in_process(scenario, args) -> bool:
    """``mrcosim run``: in this process for --jobs 1, or with neither --jobs nor --scheduler when the work
    is too small to pay the engine's start-up (STEP_COST_S, ENGINE_STARTUP_S, PAYS_OFF above)."""
    jobs = getattr(args, "jobs", None)
    if jobs is not None:
        return jobs == 1
    if getattr(args, "scheduler", None):
        return False
    runs = len(scenario.cases) * len(scenario.experiment.seeds or (None,))
    return runs < 2 or runs * scenario.experiment.n_steps * STEP_COST_S < PAYS_OFF * ENGINE_STARTUP_S


def run_on_engine(scenario, args, fmu_dir, out):
    """``mrcosim run`` through the engine: the Result and the files master.run.run gives (runs.run_parallel)."""
    from ..errors import UserError
    from .engine import default_workers
    from .runs import run_parallel
    try:
        return run_parallel(scenario, jobs=args.jobs or default_workers(), scheduler=args.scheduler,
                            fmu_dir=fmu_dir, progress=True, out=out, engine_options=engine_options(args),
                            plots=bool(getattr(args, "plots", False)))
    except RuntimeError as exc:   # a run the engine lost (workers died more often than allowed), or EngineError
        raise UserError(str(exc)) from None


def _load(loader, path, fmu_dir):
    """A sweep or tune file, validated; what is wrong with it becomes one UserError line."""
    from ..errors import UserError
    from ..master.cosim import ConfigurationError
    from ..master.ssp import SystemStructureError
    from .definition import SweepError
    try:
        return loader(path, fmu_dir=fmu_dir)
    except (SweepError, ConfigurationError, SystemStructureError) as exc:
        raise UserError(str(exc)) from None


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def cmd_sweep(args) -> int:
    from ..errors import UserError
    from ..master.results import OutputError
    from .definition import load_sweep
    from .engine import EngineError
    from .study import run_sweep
    sweep = _load(load_sweep, args.sweep, args.fmu_dir)
    out = Path(args.out) if args.out else Path("out") / "sweeps" / Path(args.sweep).stem
    log = _log
    try:
        outcome = run_sweep(sweep, out, workers=args.workers, scheduler=args.scheduler, series=args.series,
                            fmu_dir=args.fmu_dir, log=log, engine_options=engine_options(args))
    except (OutputError, EngineError) as exc:
        raise UserError(str(exc)) from None
    failed = [r for r in outcome.rows if r["status"] != "ok"]
    print(f"{len(outcome.rows)} of {len(sweep.points())} points in {out}/ (points.parquet, points.csv, "
          f"sweep.json, plots/): {outcome.ran} run now, {outcome.skipped} from before, {len(failed)} not ok; "
          f"{outcome.wall_time:.1f} s")
    for r in failed[:10]:
        print(f"  point {r['index']} ({r['case']}, seed {r['seed']}): {r['status']}: {r['error']}", file=sys.stderr)
    if outcome.interrupted:
        print("interrupted: the finished points are kept; the same command resumes", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 1 if failed else 0


def cmd_tune(args) -> int:
    from ..errors import UserError
    from ..master.results import OutputError
    from .definition import SweepError
    from .engine import EngineError
    from .tune import format_report, load_tune, tune
    spec = _load(load_tune, args.tune, args.fmu_dir)
    out = Path(args.out) if args.out else Path("out") / "tune" / Path(args.tune).stem
    log = _log
    try:
        doc = tune(spec, out, workers=args.workers, scheduler=args.scheduler, fmu_dir=args.fmu_dir, log=log,
                   engine_options=engine_options(args))
    except (SweepError, OutputError, EngineError) as exc:
        raise UserError(str(exc)) from None
    except KeyboardInterrupt:
        print(f"interrupted: the finished points are kept in {out}/points; the same command resumes",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    print(format_report(doc))
    print(f"\nwrote {out / 'tune.json'}")
    return 0


def register(sub) -> None:
    # `run --jobs`: the master's run subcommand (registered before this one) gets the engine from here, so
    # that the master never imports the sweep layer above it
    run = sub.choices["run"]
    add_jobs_argument(run)
    run.set_defaults(run_on_engine=run_on_engine, runs_in_process=runs_in_process)
    p = sub.add_parser("sweep", help="run a sweep (grid, quasi-random sample, road seeds) on local workers or "
                                     "a Dask cluster")
    p.add_argument("sweep", help="sweep TOML file (docs/sweeps.md)")
    p.add_argument("--out", help="output folder (default out/sweeps/<sweep file name>)")
    p.add_argument("--workers", type=_positive_int, metavar="N",
                   help="local worker processes (default: one per core; 1 = in this process)")
    add_cluster_arguments(p)
    p.add_argument("--series", action="store_true", help="also write each point's time series (series/*.csv)")
    p.add_argument("--fmu-dir", help="folder with the FMUs (default build/fmus, built when missing)")
    p.set_defaults(func=cmd_sweep)
    p = sub.add_parser("tune", help="tune parameters (grid, then bounded Nelder-Mead) on training road seeds, "
                                    "report on held-out seeds")
    p.add_argument("tune", help="tune TOML file (docs/sweeps.md)")
    p.add_argument("--out", help="output folder (default out/tune/<tune file name>)")
    p.add_argument("--workers", type=_positive_int, metavar="N",
                   help="local worker processes (default: one per core; 1 = in this process)")
    add_cluster_arguments(p)
    p.add_argument("--fmu-dir", help="folder with the FMUs (default build/fmus, built when missing)")
    p.set_defaults(func=cmd_tune)
