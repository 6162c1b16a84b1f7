"""``mrcosim run`` and ``mrcosim ssd``: the master's subcommands."""
from __future__ import annotations

import sys
from pathlib import Path


def cmd_run(args) -> int:
    from ..errors import UserError
    from .cosim import ConfigurationError
    from .results import table
    from .run import run
    from .scenario import ScenarioError, load_scenario
    from .ssp import SystemStructureError
    overrides = step_overrides(args)
    if args.print_plan:
        return _print_plan(args.scenario, overrides, args.fmu_dir)
    from .results import OutputError
    from .run import RunInterrupted
    source, fmu_dir, extracted = args.scenario, args.fmu_dir, None
    interrupted = False
    try:
        if str(source).lower().endswith(".ssp"):   # an archive: its system, experiment, bindings and FMUs
            from .bindings import open_ssp
            data, ssp_fmus, extracted = open_ssp(source)
            scenario = load_scenario(data, overrides, origin=str(args.scenario))
            fmu_dir = fmu_dir or ssp_fmus
        else:
            scenario = load_scenario(source, overrides)
        out = Path(args.out) if args.out else Path("out") / scenario.name
        # --jobs, its engine and when to use it come from the sweep layer above (mrcosim.sweep.cli.register)
        on_engine = getattr(args, "run_on_engine", None)
        if on_engine is None or extracted is not None or args.runs_in_process(scenario, args):
            result = run(scenario, fmu_dir=fmu_dir, out=out, progress=True, plots=args.plots)
        else:   # the cases x seeds on the sweep engine (same results, same files, same order)
            result = on_engine(scenario, args, fmu_dir, out)
    except (ScenarioError, ConfigurationError, SystemStructureError, OutputError) as exc:
        if getattr(exc, "result", None) is not None:
            print(table(exc.result))   # the writing failed, the KPIs were computed
        raise UserError(str(exc)) from None
    except RunInterrupted as exc:
        result, interrupted = exc.result, True
    except KeyboardInterrupt:   # a second Ctrl-C: stopped at once, nothing written
        print("mrcosim: interrupted; no results written", file=sys.stderr)
        return 130
    finally:
        if extracted is not None:
            import shutil
            shutil.rmtree(extracted, ignore_errors=True)
    for warning in result.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    for note in result.loop_breaks:
        print(f"note: {note}", file=sys.stderr)
    print(table(result))
    if result.runs:
        plots = ", time_histories.png, kpis.png" if args.plots else ""
        print(f"\nwrote {2 * len(result.runs) + 1 + 2 * bool(args.plots)} files to {out}/ (summary.json, per run "
              f"results.csv and results.mat{plots})" + ("" if args.plots else f"; plots: mrcosim plot {out}"))
    failed = [r for r in result.runs if not r.complete]
    for r in failed:
        if r.kpi_errors:   # the run finished; one or more KPIs could not be computed
            print(f"error: run '{r.label}': {r.error} (its time series and other KPIs are kept)", file=sys.stderr)
        else:
            print(f"error: run '{r.label}' stopped: {r.error} (results up to there are kept)", file=sys.stderr)
    if interrupted:
        kept = sum(r.complete for r in result.runs)
        print(f"mrcosim: interrupted: {kept} finished run(s) kept in {out}/; summary.json marks the interrupted "
              f"run incomplete" if result.runs else "mrcosim: interrupted before the first run; nothing written",
              file=sys.stderr)
        return 130
    return 1 if failed else 0


def cmd_plot(args) -> int:
    from ..errors import UserError
    from .results import OutputError, plot_folder
    try:
        paths = plot_folder(Path(args.out))
    except OutputError as exc:
        raise UserError(str(exc)) from None
    print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0


def _print_plan(scenario, overrides, fmu_dir) -> int:
    """The master's plan of the scenario's first run (mrcosim.master.cosim, "The plan"); nothing runs."""
    from ..errors import UserError
    from .cosim import ConfigurationError
    from .run import prepare
    from .scenario import ScenarioError, load_scenario
    from .ssp import SystemStructureError
    try:
        _, plans = prepare(load_scenario(scenario, overrides), fmu_dir)
    except (ScenarioError, ConfigurationError, SystemStructureError) as exc:
        raise UserError(str(exc)) from None
    case, seed, cosim, recorder = plans[0]
    print(f"case '{case.name}'" + ("" if seed is None else f", seed {seed}") + f": {cosim.plan()}")
    groups = {c for c, _ in recorder.variables}
    print(f"observers: recorder, every {recorder.every} macro step(s) before the step: "
          f"{len(groups)} getReal ({', '.join(sorted(groups))}), {len(recorder.variables)} values")
    return 0


def step_overrides(args) -> list[str]:
    """--set, then --stop-time and --step as overrides. --step also sets the output interval to the step,
    unless a --set gives experiment.output_interval explicitly (that one is kept)."""
    overrides = list(args.set or [])
    if getattr(args, "engine", None):
        overrides.append(f'experiment.engine="{args.engine}"')
    if getattr(args, "interface", None):
        overrides.append(f'experiment.interface="{args.interface}"')
    if getattr(args, "clock", None):
        overrides.append(f'experiment.clock="{args.clock}"')
    explicit_interval = any(item.split("=", 1)[0].strip() == "experiment.output_interval" for item in overrides)
    if args.stop_time is not None:
        overrides.append(f"experiment.stop_time={args.stop_time!r}")
    if args.step is not None:
        overrides.append(f"experiment.step={args.step!r}")
        if not explicit_interval:
            overrides.append(f"experiment.output_interval={args.step!r}")
    return overrides


def cmd_converge(args) -> int:
    from ..errors import UserError
    from .converge import DEFAULT_STEPS, converge
    from .cosim import ConfigurationError
    from .scenario import ScenarioError
    from .ssp import SystemStructureError

    def show(row):
        errs = "  ".join(f"{100 * v:+.3f}" for k, v in row.relative_error.items() if k in _TABLE_KPIS)
        print(f"  {row.label}: step {1e3 * row.step:g} ms, {row.coupling}: "
              f"{errs + ' %' if row.complete else ('diverged: ' if row.diverged else 'failed: ') + str(row.error)}",
              file=sys.stderr, flush=True)
    try:
        table = converge(args.scenario, steps=args.steps or DEFAULT_STEPS, couplings=args.couplings,
                         stop_time=args.stop_time, controller_period=args.controller_period,
                         overrides=list(args.set or []), fmu_dir=args.fmu_dir, progress=show)
    except (ScenarioError, ConfigurationError, SystemStructureError) as exc:
        raise UserError(str(exc)) from None
    for warning in table.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    for note in table.loop_breaks:
        print(f"note: {note}", file=sys.stderr)
    print(table.format())
    out = Path(args.out) if args.out else Path("out") / table.scenario
    path = table.write_json(out / "converge.json")
    print(f"\nwrote {path}")
    return 0 if all(r.complete for r in table.rows) else 1


_TABLE_KPIS = ("rms_body_acceleration", "rms_body_acceleration_wk", "rms_suspension_deflection",
               "rms_tyre_deflection", "rms_dynamic_tyre_load")


def cmd_ssd(args) -> int:
    from ..build import all_specs
    from .ssp import derive_system, write_ssd
    specs = all_specs()
    unknown = sorted(set(args.components) - set(specs))
    if unknown:
        from ..errors import UserError
        raise UserError(f"unknown component(s) {unknown}; known: {sorted(specs)}")
    system = derive_system(args.name, [specs[n] for n in args.components])
    path = write_ssd(system, args.out)
    print(f"wrote {path} ({len(system.connections)} connections derived by port name)")
    return 0


def register(sub) -> None:
    p = sub.add_parser("run", help="run a scenario through the co-simulation master")
    p.add_argument("scenario", help="scenario TOML file, or an SSP archive (.ssp: its system, DefaultExperiment, "
                                    "parameter bindings and FMUs)")
    p.add_argument("--out", help="output folder (default out/<scenario name>)")
    p.add_argument("--stop-time", type=float, help="override experiment.stop_time (s)")
    p.add_argument("--step", type=float, help="override experiment.step (s), and output_interval unless "
                                              "--set experiment.output_interval=... is given")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario key, e.g. components.Road.parameters.seed=3 or "
                        "cases.fuzzy.components.Controller.parameters.i_max=0.25")
    p.add_argument("--fmu-dir", help="folder with the FMUs (default build/fmus/native, built when missing)")
    p.add_argument("--print-plan", action="store_true",
                   help="print the FMI calls of each macro step (order, value references) and exit")
    from .scenario import ENGINES
    p.add_argument("--engine", choices=ENGINES,
                   help="override experiment.engine: 'compiled' (default) runs the master's plan in C, "
                        "'master' the Python master (the readable reference), 'container' the same coupling "
                        "inside fmpy's container FMU; the same numbers (docs/convergence.md, section 8)")
    p.add_argument("--interface", choices=("cs", "me"),
                   help="override experiment.interface: every FMU as co-simulation ('cs', the default) or Model "
                        "Exchange ('me': the master integrates them all with one solver, experiment.me_solver; "
                        "per FMU: --set experiment.interfaces.NAME=me)")
    from .clock import CLOCKS
    p.add_argument("--clock", choices=CLOCKS,
                   help="override experiment.clock, how the master counts time: 'product' t0 + k*h (the default; "
                        "jacobi-transfer: 'nanoseconds', libcosim's), 'sum' a running sum of h (OMSimulator's), "
                        "'sum-h' a running sum with each doStep h (ecos's): a host's numbers bit for bit "
                        "(docs/exchange.md)")
    p.add_argument("--plots", action="store_true",
                   help="also draw time_histories.png and kpis.png (matplotlib: about 2 s more than a 10 s run "
                        "costs; `mrcosim plot OUT` draws the same plots later from the files)")
    p.set_defaults(func=cmd_run)
    p = sub.add_parser("plot", help="draw the plots of a run folder (time_histories.png, kpis.png) from its "
                                    "summary.json and results.csv files")
    p.add_argument("out", help="the --out folder of a finished `mrcosim run`")
    p.set_defaults(func=cmd_plot)
    p = sub.add_parser("converge", help="KPI error of the master vs the monolithic reference, per step and coupling")
    p.add_argument("scenario", help="scenario TOML file (the quarter-car loop)")
    p.add_argument("--steps", type=float, nargs="+", metavar="H",
                   help="communication steps in s (default 0.002 0.001 0.0005 0.00025)")
    from .scenario import COUPLINGS
    p.add_argument("--couplings", nargs="+", choices=COUPLINGS, default=["jacobi", "gauss-seidel"],
                   help="couplings to compare (default jacobi gauss-seidel)")
    p.add_argument("--stop-time", type=float, help="override experiment.stop_time (s)")
    p.add_argument("--controller-period", type=float, metavar="S",
                   help="sample the controller every S seconds at every step (multi-rate); default: the "
                        "scenario's Controller step multiple times the step")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key (as for run)")
    p.add_argument("--out", help="folder for converge.json (default out/<scenario name>)")
    p.add_argument("--fmu-dir", help="folder with the FMUs (default build/fmus/native, built when missing)")
    p.set_defaults(func=cmd_converge)
    p = sub.add_parser("ssd", help="write a SystemStructure.ssd wired by port name")
    p.add_argument("components", nargs="*", default=["Road", "Vehicle", "Damper", "Controller"],
                   help="components to wire (default: the quarter-car loop)")
    p.add_argument("--name", default="quarter_car")
    p.add_argument("--out", default="models/quarter-car.ssd")
    p.set_defaults(func=cmd_ssd)
