"""The closed loop with Model Exchange FMUs, measured (issue 15, item 2): KPIs of paper-table4 with every
component ME against the co-simulation loop, in our master and in OMSimulator; each FMU alone in fmusim
on the inputs the co-simulation loop recorded; the ME solver's convergence. Nothing is asserted here
(tests/test_me_loop.py, tests/test_me_hosts.py do); the numbers go to docs and notes.

    .venv/bin/python tools/me_loop.py [--fmu-dir build/fmus/native] [--stop-time 10] [--seeds 2 3 4 5 6]
                                      [--parts kpis,solvers,omsimulator,fmusim] [--out out/me-loop.json]

- kpis: ``mrcosim run`` of the scenario as it is (CS, the compiled engine) and with
  ``experiment.interface = "me"`` (our master, rk4 at 1 sub-step); relative KPI differences per
  run, and of the KPIs' mean over the seeds per case (the table the scenario reports).
- solvers: per ME setting (euler 1/4/16 sub-steps, rk4 1/2/4, cvode 1e-4/1e-6/1e-8) the largest relative
  KPI difference from rk4 at 16 sub-steps, first case and seed: how the error shrinks with the step or
  the tolerance.
- omsimulator: each case's exported SSP (first seed) in OMSimulator with all FMUs ME (an sc system,
  mrcosim.exchange.me_hosts): euler at 1e-4, 2.5e-5, 1e-5 s and cvode at 1e-6, 1e-8, against our ME loop
  and the CS loop.
- fmusim: each FMU alone in fmusim (ME, cvode 1e-6), its inputs replayed from the CS loop's recording
  (held over each step; the Vehicle's road height and damper force ramped at 10 treads per step, as near
  as an input file gets to the CS Vehicle's in-step model of them), its outputs against the CS loop's. fmusim cannot run the loop (no connections): this checks each FMU, not the loop.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from mrcosim.master.run import prepare, run   # noqa: E402
from mrcosim.master.scenario import load_scenario   # noqa: E402
from mrcosim.spec import COMPONENTS, selector_code   # noqa: E402

KPIS = ("rms_body_acceleration", "rms_body_acceleration_wk", "rms_suspension_deflection", "rms_tyre_deflection")
SHORT = {"rms_body_acceleration": "acc", "rms_body_acceleration_wk": "acc_wk", "rms_suspension_deflection": "susp",
         "rms_tyre_deflection": "tyre"}


def _rel(a: dict, b: dict) -> dict:
    """b/a - 1 per table KPI, in %."""
    return {k: 100 * (b[k] / a[k] - 1) for k in KPIS if k in a and k in b}


def _fmt(d: dict) -> str:
    return "  ".join(f"{SHORT[k]} {v:+.4f}" for k, v in d.items())


def _every_output() -> list[str]:
    return [f"{c.name}.{p.name}" for c in COMPONENTS if c.name in ("Road", "Vehicle", "Damper", "Controller")
            for p in c.variables if p.causality == "output"]


def _scenario(path, base, extra=()):
    return load_scenario(path, list(base) + list(extra))


def part_kpis(path, fmu_dir, base) -> dict:
    out = {"runs": {}, "means": {}}
    timings = {}
    results = {}
    for label, extra in (("cs", []), ("me-rk4-1", ['experiment.interface="me"'])):
        began = time.perf_counter()
        results[label] = run(_scenario(path, base, extra), fmu_dir=fmu_dir)
        timings[label] = time.perf_counter() - began
        bad = [r.label for r in results[label].runs if not r.complete]
        if bad:
            raise SystemExit(f"{label}: runs {bad} incomplete: {[r.error for r in results[label].runs if not r.complete]}")
    out["wall_time_s"] = timings
    cs = results["cs"]
    for label in ("me-rk4-1",):
        me = results[label]
        out["runs"][label] = {a.label: _rel(a.kpis, b.kpis) for a, b in zip(cs.runs, me.runs)}
        means = {}
        for case in cs.case_names():
            mean = lambda res: {k: float(np.mean([r.kpis[k] for r in res.runs_of(case)])) for k in KPIS}
            means[case] = _rel(mean(cs), mean(me))
        out["means"][label] = means
    out["cs_means"] = {case: {k: float(np.mean([r.kpis[k] for r in cs.runs_of(case)])) for k in KPIS}
                       for case in cs.case_names()}
    return out


def part_solvers(path, fmu_dir, base) -> dict:
    settings = [("euler", n, None) for n in (1, 4, 16)] + [("rk4", n, None) for n in (1, 2, 4)] + \
               [("cvode", 1, tol) for tol in (1e-4, 1e-6, 1e-8)]
    first = load_scenario(path, list(base))
    case = first.cases[1].name if len(first.cases) > 1 else first.cases[0].name   # a controlled case
    one = list(base) + [f"experiment.seeds=[{(first.experiment.seeds or (None,))[0]}]"]

    def kpis(method, n, tol):
        extra = ['experiment.interface="me"', f'experiment.me_solver="{method}"', f"experiment.me_substeps={n}"]
        if tol is not None:
            extra.append(f"experiment.me_tolerance={tol!r}")
        res = run(_scenario(path, one, extra), fmu_dir=fmu_dir)
        r = res.runs_of(case)[0]
        if not r.complete:
            return None, r.error
        return r.kpis, None
    exact, _ = kpis("rk4", 16, None)
    rows = []
    for method, n, tol in settings:
        began = time.perf_counter()
        k, error = kpis(method, n, tol)
        rows.append({"method": method, "substeps": n, "tolerance": tol, "error": error,
                     "max_abs_rel_pct": None if k is None else max(abs(v) for v in _rel(exact, k).values()),
                     "wall_time_s": time.perf_counter() - began})
    return {"case": case, "against": "rk4, 16 sub-steps", "rows": rows}


def part_omsimulator(path, fmu_dir, base, stop) -> dict:
    from mrcosim.exchange.libcosim import _kpis
    from mrcosim.exchange.me_hosts import omsimulator_me
    from mrcosim.exchange.ssp_export import export_ssp, read_ssp, remove
    import tempfile
    scenario = load_scenario(path, list(base))
    seed = (scenario.experiment.seeds or (None,))[0]
    one = list(base) + ([f"experiment.seeds=[{seed}]"] if seed is not None else [])
    cs = run(_scenario(path, one), fmu_dir=fmu_dir)
    me = run(_scenario(path, one, ['experiment.interface="me"']), fmu_dir=fmu_dir)
    out = {}
    work = Path(tempfile.mkdtemp(prefix="me-loop-oms-"))
    for case in [c.name for c in scenario.cases]:
        ssp = export_ssp(path, case, out=work / f"{case}.ssp", fmu_dir=fmu_dir, seed=seed, stop_time=stop)
        content = read_ssp(ssp)
        rows = []
        for method, value in (("euler", 1e-4), ("euler", 2.5e-5), ("euler", 1e-5), ("cvode", 1e-6), ("cvode", 1e-8)):
            began = time.perf_counter()
            try:
                host = omsimulator_me(ssp, stop, method, value, scenario.experiment.output_interval)
                k = _kpis(host.columns, content)
                rows.append({"method": method, "value": value, "vs_cs": _rel(cs.runs_of(case)[0].kpis, k),
                             "vs_me": _rel(me.runs_of(case)[0].kpis, k), "messages": host.messages[:5],
                             "wall_time_s": time.perf_counter() - began})
            except Exception as exc:   # a host failure is a row of the table, not the end of the study
                rows.append({"method": method, "value": value, "error": str(exc)[-500:]})
        remove(content)
        ssp.unlink()
        out[case] = {"seed": seed, "me_vs_cs": _rel(cs.runs_of(case)[0].kpis, me.runs_of(case)[0].kpis), "rows": rows}
    work.rmdir()
    return out


INPUTS = {   # the quarter car's connections (models/quarter-car.ssd): input -> source output
    "Vehicle": {"road_height": "Road.road_height", "road_velocity": "Road.road_velocity",
                "damper_force": "Damper.damper_force"},
    "Damper": {"suspension_deflection": "Vehicle.suspension_deflection",
               "suspension_velocity": "Vehicle.suspension_velocity", "current": "Controller.current"},
    "Controller": {"body_acceleration": "Vehicle.body_acceleration", "body_velocity": "Vehicle.body_velocity",
                   "wheel_velocity": "Vehicle.wheel_velocity", "suspension_deflection": "Vehicle.suspension_deflection",
                   "suspension_velocity": "Vehicle.suspension_velocity"},
    "Road": {},
}


FMUSIM_TOLERANCE = 1e-6   # fmusim's CVODE on the Vehicle at 1e-8: "error test failed repeatedly" (t = 1.88 s, passive)


def part_fmusim(path, fmu_dir, base, stop) -> dict:
    """Each FMU alone in fmusim on the CS loop's recorded inputs (module docstring)."""
    from mrcosim.exchange.me_hosts import fmusim_me
    scenario = load_scenario(path, list(base))
    seed = (scenario.experiment.seeds or (None,))[0]
    one = list(base) + ([f"experiment.seeds=[{seed}]"] if seed is not None else [])
    record = [f'record={json.dumps(_every_output())}']
    cs = run(_scenario(path, one + record), fmu_dir=fmu_dir)
    _, plans = prepare(_scenario(path, one + record), fmu_dir)
    out = {}
    interval = scenario.experiment.output_interval
    for (case, _, cosim, _), result in zip(plans, cs.runs):
        cols = result.columns
        t = np.asarray(cols["time"])
        rows = {}
        for comp, ins in INPUTS.items():
            slave = cosim.slaves[comp]
            starts = {}
            for name, value in cosim.parameters.get(comp, {}).items():
                if name in slave.choices and isinstance(value, str):
                    value = selector_code(name, slave.choices[name], value)
                starts[name] = value
            outputs = [c.split(".", 1)[1] for c in cols if c.startswith(comp + ".")]
            try:
                # the CS Vehicle integrates its step with the road's first-order hold and the damper force
                # linearized in the suspension velocity; a held input cannot carry that: ramp both, at 10 treads
                vehicle = comp == "Vehicle"
                host = fmusim_me(slave.path, stop, interval, starts, {i: np.asarray(cols[s]) for i, s in ins.items()},
                                 t, outputs, ramped=("road_height", "damper_force") if vehicle else (), name=comp,
                                 tolerance=FMUSIM_TOLERANCE, substeps=10 if vehicle else 1)
                n = min(len(t), len(host.columns["time"]))
                diffs = {}
                for o in outputs:
                    ref = np.asarray(cols[f"{comp}.{o}"])[:n]
                    got = host.columns[f"{comp}.{o}"][:n]
                    scale = float(np.ptp(ref)) or 1.0
                    diffs[o] = float(np.max(np.abs(got - ref)) / scale)
                rows[comp] = {"max_diff_over_range": diffs, "samples": n, "messages": host.messages[:5]}
            except Exception as exc:
                rows[comp] = {"error": str(exc)[-800:]}
        out[case.name] = rows
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default=str(REPO / "scenarios" / "paper-table4.toml"))
    p.add_argument("--fmu-dir", default=str(REPO / "build" / "fmus" / "native"))
    p.add_argument("--stop-time", type=float, default=10.0)
    p.add_argument("--seeds", type=int, nargs="*")
    p.add_argument("--solver-stop-time", type=float, default=4.0, help="stop time of the solvers part (s)")
    p.add_argument("--parts", default="kpis,solvers,omsimulator,fmusim")
    p.add_argument("--out", default=str(REPO / "out" / "me-loop.json"))
    args = p.parse_args(argv)
    base = [f"experiment.stop_time={args.stop_time!r}", 'experiment.engine="master"']
    if args.seeds:
        base.append(f"experiment.seeds={args.seeds!r}")
    report = {"scenario": args.scenario, "fmu_dir": args.fmu_dir, "stop_time": args.stop_time,
              "command": " ".join(sys.argv)}
    parts = args.parts.split(",")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)

    def save():   # after every part: a later part's failure keeps the earlier numbers
        Path(args.out).write_text(json.dumps(report, indent=1, default=str), encoding="utf-8")
    if "kpis" in parts:
        report["kpis"] = k = part_kpis(args.scenario, args.fmu_dir, [b for b in base if "engine" not in b])
        save()
        print(f"== KPIs, ME loop (our master) vs CS loop, % (wall: {k['wall_time_s']})")
        for label, runs in k["runs"].items():
            for run_label, d in runs.items():
                print(f"{label:10s} {run_label:24s} {_fmt(d)}")
            for case, d in k["means"][label].items():
                print(f"{label:10s} {'mean ' + case:24s} {_fmt(d)}")
    if "solvers" in parts:
        short = [b for b in base if not b.startswith("experiment.stop_time")] + \
            [f"experiment.stop_time={args.solver_stop_time!r}"]
        report["solvers"] = s = part_solvers(args.scenario, args.fmu_dir, short)
        save()
        print(f"== ME solver settings, {s['case']}: largest |KPI difference| from {s['against']}, %")
        for r in s["rows"]:
            print(f"{r['method']:6s} sub-steps {r['substeps']:3d} tol {r['tolerance']!s:7s} "
                  f"{r['max_abs_rel_pct'] if r['error'] is None else r['error']}  ({r['wall_time_s']:.1f} s)")
    if "omsimulator" in parts:
        report["omsimulator"] = o = part_omsimulator(args.scenario, args.fmu_dir, base, args.stop_time)
        save()
        print("== OMSimulator, all FMUs ME (sc system), KPI difference %")
        for case, d in o.items():
            print(f"{case}: our ME vs CS {_fmt(d['me_vs_cs'])}")
            for r in d["rows"]:
                if "error" in r:
                    print(f"   {r['method']} {r['value']}: FAILED {r['error'][-200:]}")
                else:
                    print(f"   {r['method']:5s} {r['value']:<7g} vs CS {_fmt(r['vs_cs'])} | vs our ME {_fmt(r['vs_me'])}"
                          f"  ({r['wall_time_s']:.1f} s{', messages' if r['messages'] else ''})")
    if "fmusim" in parts:
        report["fmusim"] = f = part_fmusim(args.scenario, args.fmu_dir, base, args.stop_time)
        save()
        print(f"== fmusim, one FMU at a time (ME, cvode {FMUSIM_TOLERANCE:g}) on the CS loop's inputs: max |diff| / range")
        for case, rows in f.items():
            for comp, r in rows.items():
                if "error" in r:
                    print(f"{case:16s} {comp:10s} FAILED {r['error'][-300:]}")
                else:
                    print(f"{case:16s} {comp:10s} " + "  ".join(f"{o} {v:.2e}" for o, v in r["max_diff_over_range"].items()))
    save()
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
