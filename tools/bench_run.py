"""What one run costs around its steps (issue 17): the whole ``run()`` per macro step, and a whole
``mrcosim run`` process, in CPU seconds (the figure a shared machine's load hides least) and wall.

    .venv/bin/python tools/bench_run.py [--repeat 3] [--processes 5] [--fmu-dir build/fmus/native]

``run()``: each case of scenarios/paper-table4.toml on road seed 2 (10 s at 1 ms), in this process
after one warm-up run (imports, the compiled engine loaded), best of ``--repeat`` by CPU; no files.
``mrcosim run``: a one-case (fuzzy), seed-2 copy of paper-table4 written to a temp folder, run
``--processes`` times as its own process with ``--out`` (results and KPIs, no plots; ``--plots`` to
draw them too), each with its CPU (user + sys of the child) and wall time and the load average.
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
    args = ap.parse_args(argv)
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
