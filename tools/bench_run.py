"""What one run costs around its steps (issue 17): the whole ``run()`` per macro step, and a whole
``mrcosim run`` process, in CPU seconds (the figure a shared machine's load hides least) and wall.

    .venv/bin/python tools/bench_run.py [--repeat 3] [--processes 5] [--fmu-dir build/fmus/native] [--phases]

``run()``: each case of scenarios/paper-table4.toml on road seed 2 (10 s at 1 ms), in this process
after one warm-up run (imports, the compiled engine loaded), best of ``--repeat`` by CPU; no files.
``mrcosim run``: a one-case (fuzzy), seed-2 copy of paper-table4 written to a temp folder, run
``--processes`` times as its own process with ``--out`` (results and KPIs, no plots; ``--plots`` to
draw them too), each with its CPU (user + sys of the child) and wall time and the load average.
``--phases``: where one ``run()`` of the fuzzy case spends its CPU, as the mean of ``--repeat`` runs
after the warm-up: the first ``run()`` of a fresh process (its own child process, imports and the
compiled engine's load excluded) and the later ones in one process, each split into set-up (reading the
system and the model descriptions, ``run.prepare``), check (``run.check_parameter_ranges``), loop
(``run.run_loop``: the instances' initialization, the compiled loop with recording and plausibility
checks, terminate), KPIs (``run._kpis``), write (``results.write_results`` into a temp folder, no plots)
and the rest (scenario copy, the extractions' removal when ``run()`` ends), then the whole without the
write against the C loop of tools/bench.py (tools/bench_monolith.c, fuzzy, fastest of 3, wall). The phases are found by
wrapping those functions from outside, so main's code can be timed the same way (``PYTHONPATH``).
Add ``PYTHONPATH=OTHER/src`` to time another tree's code with the same FMUs. Nothing is asserted.
"""
from __future__ import annotations

import argparse
import copy
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "paper-table4.toml"


def one_case_copy(folder: Path, case: str = "fuzzy", seed: int = 2) -> Path:
    """paper-table4 with one case and one seed (its comparison, which names the other cases, left out)."""
    text = SCENARIO.read_text(encoding="utf-8")
    head, rest = text.split("[[cases]]", 1)
    cases = rest.split("[comparison]")[0].split("[[cases]]")
    (body,) = [c for c in cases if f'name = "{case}"' in c]
    head = head.replace('name = "paper-table4"', f'name = "{case}-one"')
    head = "\n".join(f"seeds = [{seed}]" if line.startswith("seeds = ") else line for line in head.splitlines())
    path = folder / f"{case}-one.toml"
    path.write_text(head + "\n[[cases]]" + body, encoding="utf-8")
    return path


def bench_run(fmu_dir: str, repeat: int) -> list[dict]:
    from mrcosim.master.run import run
    from mrcosim.master.scenario import load_scenario
    sc = load_scenario(SCENARIO, ["experiment.seeds=[2]"])
    run(sc, fmu_dir=fmu_dir)   # warm
    rows = []
    for case in sc.cases:
        one = copy.copy(sc)
        one.cases = [case]
        best = None
        for _ in range(repeat):
            c, w = time.process_time(), time.perf_counter()
            result = run(one, fmu_dir=fmu_dir)
            cw = (time.process_time() - c, time.perf_counter() - w)
            assert result.complete, result.runs[0].error
            best = cw if best is None or cw[0] < best[0] else best
        n = sc.experiment.n_steps
        rows.append({"case": case.name, "cpu_us_per_step": 1e6 * best[0] / n, "wall_us_per_step": 1e6 * best[1] / n})
    return rows


PHASES = (("set-up", "mrcosim.master.run", "prepare"), ("check", "mrcosim.master.run", "check_parameter_ranges"),
          ("loop", "mrcosim.master.run", "run_loop"), ("KPIs", "mrcosim.master.run", "_kpis"),
          ("write", "mrcosim.master.results", "write_results"))


def _timed(spent: dict, phase: str, fn):
    def wrapper(*args, **kwargs):
        start = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            spent[phase] = spent.get(phase, 0.0) + time.process_time() - start
    return wrapper


def bench_phases(fmu_dir: str, repeat: int, first: bool) -> dict:
    """Mean CPU ms per phase of ``run()`` of the fuzzy case (seed 2, 10 s) with ``out``, over ``repeat`` runs after
    a warm-up run; ``first``: one run, the first of this process (module doc)."""
    import importlib
    from mrcosim.master.run import run
    from mrcosim.master.scenario import load_scenario
    sc = load_scenario(SCENARIO, ["experiment.seeds=[2]"])
    one = copy.copy(sc)
    one.cases = [c for c in sc.cases if c.name == "fuzzy"]
    spent: dict[str, float] = {}
    for phase, module, name in PHASES:
        mod = importlib.import_module(module)
        setattr(mod, name, _timed(spent, phase, getattr(mod, name)))
    totals = []
    with tempfile.TemporaryDirectory() as work:
        if not first:
            run(one, fmu_dir=fmu_dir, out=Path(work) / "warm")
        spent.clear()
        for i in range(1 if first else repeat):
            start = time.process_time()
            result = run(one, fmu_dir=fmu_dir, out=Path(work) / f"out{i}")
            totals.append(time.process_time() - start)
            assert result.complete, result.runs[0].error
    n = len(totals)
    row = {phase: 1e3 * spent.get(phase, 0.0) / n for phase, _, _ in PHASES}
    row["total"] = 1e3 * sum(totals) / n
    row["rest"] = row["total"] - sum(row[p] for p, _, _ in PHASES)
    row["steps"] = sc.experiment.n_steps
    return row


def _first_in_process(fmu_dir: str) -> dict:
    """``bench_phases(first=True)`` in a child process (the same interpreter and PYTHONPATH), after its imports
    and the compiled engine's load (a warm-up run of another case in the child would parse the same FMUs)."""
    import json
    code = ("import json, sys; sys.path.insert(0, sys.argv[2]); import bench_run; "
            "from mrcosim.master import cengine, results, run; cengine.library(); "
            "print(json.dumps(bench_run.bench_phases(sys.argv[1], 1, True)))")
    proc = subprocess.run([sys.executable, "-c", code, fmu_dir, str(ROOT / "tools")], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"bench_run: the first-run child exited {proc.returncode}: {proc.stderr.strip()[-300:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def bench_processes(fmu_dir: str, n: int, plots: bool) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as work:
        scenario = one_case_copy(Path(work))
        for i in range(n):
            load = os.getloadavg()[0]
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            t = time.perf_counter()
            proc = subprocess.run([sys.executable, "-m", "mrcosim.cli", "run", str(scenario), "--fmu-dir", fmu_dir,
                                   "--out", str(Path(work) / "out")] + (["--plots"] if plots else []),
                                  capture_output=True, text=True)
            wall = time.perf_counter() - t
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            if proc.returncode != 0:
                raise SystemExit(f"bench_run: mrcosim run exited {proc.returncode}: {proc.stderr.strip()[-300:]}")
            cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
            rows.append({"cpu_s": cpu, "wall_s": wall, "load": load})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="run() calls per case; the least CPU counts")
    ap.add_argument("--processes", type=int, default=5, help="whole `mrcosim run` processes")
    ap.add_argument("--plots", action="store_true", help="the processes draw the plots too")
    ap.add_argument("--fmu-dir", default=str(ROOT / "build" / "fmus" / "native"))
    ap.add_argument("--phases", action="store_true", help="only the CPU of run() per phase (module doc)")
    args = ap.parse_args(argv)
    if args.phases:
        from bench_fmus import monolithic_c_loop   # tools/: the C loop of tools/bench.py, the speed limit
        load = os.getloadavg()[0]
        c_ms = 1e3 * monolithic_c_loop({"variant": "fuzzy"}, 2, 10.0, 1e-3)["wall_time"]
        for label, row in (("first run() in a process", _first_in_process(args.fmu_dir)),
                           (f"later run()s, mean of {max(1, args.repeat)}",
                            bench_phases(args.fmu_dir, max(1, args.repeat), False))):
            parts = ", ".join(f"{p} {row[p]:.1f}" for p in [p for p, _, _ in PHASES] + ["rest"])
            print(f"{label}: {row['total']:.1f} ms CPU = {1e3 * row['total'] / row['steps']:.2f} us per step "
                  f"({parts}; ms, load {load:.1f}); without write {(row['total'] - row['write']) / c_ms:.2f}x "
                  f"the C loop ({c_ms:.1f} ms, fastest of 3)")
        return 0
    for row in bench_run(args.fmu_dir, max(1, args.repeat)):
        print(f"run() {row['case']}: {row['cpu_us_per_step']:.1f} us CPU per step, "
              f"{row['wall_us_per_step']:.1f} wall")
    rows = bench_processes(args.fmu_dir, args.processes, args.plots)
    for row in rows:
        print(f"mrcosim run (fuzzy, 10 s): {row['cpu_s']:.2f} s CPU, {row['wall_s']:.2f} s wall, "
              f"load {row['load']:.1f}")
    if rows:
        cpu, wall = [r["cpu_s"] for r in rows], [r["wall_s"] for r in rows]
        print(f"mrcosim run: CPU {min(cpu):.2f}-{max(cpu):.2f} s, wall {min(wall):.2f}-{max(wall):.2f} s "
              f"over {len(rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
