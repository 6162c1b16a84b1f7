"""Share of ``mrcosim run`` spent writing results (issue 9 part 5: at most 10 % of ``make run``).

Runs the scenario once through ``mrcosim.master.run.run`` (the simulation, timed), then writes its
results ``--repeat`` times with ``write_results`` (CSV, MAT, plots, summary.json, manifest, the
move into place), each part timed, and prints the writing share of simulate + write. Times are
CPU seconds of this process (time.process_time): on a shared machine wall time mostly measures
the neighbours. Beside it, in
the same process on the same data, the CSV formatting as it was before (one ``repr(float(v))`` per
numpy value) as the baseline of the CSV row. Nothing here is asserted anywhere.

    .venv/bin/python tools/bench_write.py [scenarios/paper-table4.toml] [--repeat 3]
"""
from __future__ import annotations

import argparse
import importlib
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

results = importlib.import_module("mrcosim.master.results")
master_run = importlib.import_module("mrcosim.master.run")


def _csv_before(path: Path, columns) -> None:
    """The CSV writer before issue 9 part 5: one numpy-scalar repr at a time (the same numbers)."""
    names = list(columns)
    data = np.column_stack([columns[n] for n in names]) if columns["time"].size else np.empty((0, len(names)))
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        f.write(",".join(f'"{n}"' for n in names) + "\n")
        for row in data:
            f.write(",".join(repr(float(v)) for v in row) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scenario", nargs="?", default="scenarios/paper-table4.toml")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()

    start = time.process_time()
    result = master_run.run(args.scenario)
    simulate = time.process_time() - start

    parts: dict[str, float] = {}

    def timed(name, fn):
        def wrapper(*a, **k):
            t0 = time.process_time()
            try:
                return fn(*a, **k)
            finally:
                parts[name] = parts.get(name, 0.0) + time.process_time() - t0
        return wrapper
    real = {n: getattr(results, n) for n in ("write_csv", "write_mat", "plot")}
    for name, fn in real.items():
        setattr(results, name, timed(name, fn))
    folder = Path(tempfile.mkdtemp(prefix="mrcosim-bench-write-"))
    try:
        writes, before = [], []
        for _ in range(args.repeat):
            t0 = time.process_time()
            results.write_results(result, folder / "out", plots=True)   # as make run writes them
            writes.append(time.process_time() - t0)
            t0 = time.process_time()
            for run in result.runs:
                _csv_before(folder / "before.csv", run.columns)
            before.append(time.process_time() - t0)
    finally:
        for name, fn in real.items():
            setattr(results, name, fn)
        shutil.rmtree(folder, ignore_errors=True)
    write = min(writes)
    n = args.repeat
    print(f"scenario {args.scenario}: {len(result.runs)} runs, simulate {simulate:.2f} s CPU")
    print(f"write_results (best of {n}): {write:.2f} s CPU = {100 * write / (simulate + write):.1f} % of "
          f"simulate + write")
    for name in real:
        print(f"  {name}: {parts.get(name, 0.0) / n:.3f} s per write (mean)")
    csv_now = parts.get("write_csv", 0.0) / n
    print(f"CSV before (per-value repr, same data): {min(before):.3f} s; now / before = "
          f"{csv_now / min(before):.2f}")


if __name__ == "__main__":
    main()
