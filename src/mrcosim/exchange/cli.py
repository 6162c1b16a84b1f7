"""``mrcosim export-ssp``, ``mrcosim export-toolbox``, ``mrcosim libcosim``, ``mrcosim export-container``,
``mrcosim validate``."""
from __future__ import annotations

import json
import sys
from pathlib import Path


def _user_errors():
    from ..master.cosim import ConfigurationError
    from ..master.scenario import ScenarioError
    from ..master.ssp import SystemStructureError
    from .container import ContainerError
    from .ssp_export import ExportError
    return (ScenarioError, ConfigurationError, SystemStructureError, ExportError, ContainerError)


def cmd_export_ssp(args) -> int:
    from ..errors import UserError
    from .ssp_export import export_ssp
    try:
        path = export_ssp(args.scenario, args.case, out=args.out, seed=args.seed, fmu_dir=args.fmu_dir,
                          overrides=args.set, stop_time=args.stop_time, parameters=args.parameters,
                          system_outputs=args.system_outputs)
    except _user_errors() as exc:
        raise UserError(str(exc)) from None
    print(f"wrote {path}")
    return 0


def cmd_export_toolbox(args) -> int:
    import shutil
    from ..archive import scratch_dir
    from ..errors import UserError
    from .ssp_export import export_ssp
    from .toolbox import toolbox_assembly
    scratch = scratch_dir("mrcosim-toolbox-")
    try:
        ssp = export_ssp(args.scenario, args.case, out=scratch / "case.ssp", seed=args.seed, fmu_dir=args.fmu_dir,
                         overrides=args.set, stop_time=args.stop_time)
        path = toolbox_assembly(ssp, args.out)
    except _user_errors() as exc:
        raise UserError(str(exc)) from None
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    print(f"wrote {path} and its FMUs; build the container with: "
          f"fmucontainer -container {path.name} -fmu-directory {path.parent}")
    return 0


def cmd_libcosim(args) -> int:
    from ..errors import UserError
    from ..master.results import write_csv
    from .libcosim import LibcosimError, compare, run_libcosim, run_ours
    import importlib.util
    if importlib.util.find_spec("libcosimpy") is None:
        raise UserError("libcosimpy is not installed: pip install libcosimpy==0.0.6 (it is in the 'test' extra)")
    if not Path(args.ssp).is_file():
        raise UserError(f"SSP file {args.ssp} not found")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        run = run_libcosim(args.ssp, step=args.step, stop_time=args.stop_time)
    except (LibcosimError, ValueError) as exc:
        raise UserError(str(exc)) from None
    write_csv(out / "results.csv", run.columns)
    summary = {"ssp": str(args.ssp), "step": run.step, "stop_time": run.stop_time, "wall_time_s": run.wall_time,
               "kpis": run.kpis, "parameters_checked": run.parameters_checked,
               "parameter_mismatches": run.parameter_mismatches}
    print(f"libcosim: {round(run.stop_time / run.step)} steps of {run.step} s in {run.wall_time:.2f} s wall time; "
          f"{run.parameters_checked} bound parameters read back, {len(run.parameter_mismatches)} mismatches")
    for line in run.parameter_mismatches:
        print(f"  parameter not applied: {line}", file=sys.stderr)
    for k, v in run.kpis.items():
        print(f"  {k} = {v:.6g}")
    if args.compare:
        ours = run_ours(args.ssp, coupling=args.coupling, step=args.step, stop_time=args.stop_time)
        agreement = compare(run, ours)
        summary["ours"] = {"coupling": args.coupling, "wall_time_s": ours.wall_time, "kpis": ours.kpis}
        summary["agreement"] = agreement.as_dict()
        summary["wall_time_ratio_libcosim_over_ours"] = run.wall_time / ours.wall_time
        print(f"our master ({args.coupling}): {ours.wall_time:.2f} s wall time; libcosim/ours = "
              f"{run.wall_time / ours.wall_time:.2f}")
        print(f"agreement: largest relative difference {agreement.worst_rel:.3g} over {agreement.samples} samples "
              f"(signals and KPIs), time points {agreement.time_max_abs:.3g} s apart at most")
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {out / 'results.csv'} and {out / 'summary.json'}")
    return 1 if run.parameter_mismatches else 0


def cmd_export_container(args) -> int:
    from ..errors import UserError
    from .container import export_container
    try:
        path = export_container(args.scenario, args.case, out=args.out, seed=args.seed, fmu_dir=args.fmu_dir,
                                overrides=args.set)
    except _user_errors() as exc:
        raise UserError(str(exc)) from None
    print(f"wrote {path}")
    return 0


def cmd_validate(args) -> int:
    from .compliance import cmd_validate as run
    return run(args)


def _case_arguments(p, out_help: str) -> None:
    """The arguments every export of one scenario case takes (export-ssp, -toolbox, -container)."""
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--case", required=True, help="case name")
    p.add_argument("--seed", type=int, help="Road seed (default: the scenario's first seed, if any)")
    p.add_argument("--out", required=True, help=out_help)
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="scenario override, as for `mrcosim run`")
    p.add_argument("--fmu-dir", help="folder with built FMUs of either kind (default: build/fmus/native, built if missing)")


def register(sub) -> None:
    p = sub.add_parser("export-ssp", help="write one scenario case as an SSP 1.0 archive (.ssp)")
    _case_arguments(p, "output .ssp file")
    p.add_argument("--stop-time", type=float, help="s, replaces the scenario's stop time")
    p.add_argument("--parameters", choices=("inline", "ssv"), default="inline",
                   help="parameter values inside the SSD (inline, default) or in resources/<Component>.ssv")
    p.add_argument("--system-outputs", action="store_true",
                   help="the recorded signals as output connectors of the System (for fmu-manipulation-toolbox's "
                        "container; libcosim refuses such an archive)")
    p.set_defaults(func=cmd_export_ssp)

    p = sub.add_parser("export-toolbox", help="one scenario case as an fmu-manipulation-toolbox assembly (JSON + FMUs) "
                                              "whose container keeps the case's parameter values")
    _case_arguments(p, "output folder (new or without the files it writes)")
    p.add_argument("--stop-time", type=float, help="s, replaces the scenario's stop time")
    p.set_defaults(func=cmd_export_toolbox)

    p = sub.add_parser("libcosim", help="run an .ssp in libcosim (Open Simulation Platform), write results.csv")
    p.add_argument("ssp", help=".ssp archive (e.g. from `mrcosim export-ssp`)")
    p.add_argument("--step", type=float, help="s (default: the archive's base step)")
    p.add_argument("--stop-time", type=float, help="s (default: the archive's DefaultExperiment)")
    p.add_argument("--out", required=True, help="output folder: results.csv, summary.json")
    p.add_argument("--compare", action="store_true",
                   help="also run the archive in our master and report the agreement and the wall-time ratio")
    p.add_argument("--coupling", default="jacobi-transfer", help="our master's coupling for --compare "
                   "(default jacobi-transfer: libcosim's semantics)")
    p.set_defaults(func=cmd_libcosim)

    p = sub.add_parser("export-container", help="one FMU with the whole quarter-car loop (fmpy container FMU)")
    _case_arguments(p, "output .fmu file")
    p.set_defaults(func=cmd_export_container)

    p = sub.add_parser("validate", help="FMU compliance suite: fmpy, FMI XSD, C host, cross-check, call sequences")
    p.add_argument("fmus", nargs="*", help="FMU files (default: every FMU of the project, in build/fmus/<kind>)")
    p.add_argument("--kind", choices=("native", "python", "all"),
                   help="which flavour's FMUs to check when no files are named (default: the default kind)")
    p.add_argument("--json", help="also write the report as JSON to this file")
    p.add_argument("--cross-check-dir", help="root of the FMI cross-check tree (default build/cross-check)")
    p.set_defaults(func=cmd_validate)
