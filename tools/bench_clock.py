"""Benchmark: what each clock (master/clock.py) costs per macro step, against ``product``, in ONE process.

    .venv/bin/python tools/bench_clock.py [--stop-time 2] [--repeats 5] [--fmu-dir build/fmus/native]

paper-table4.toml's fuzzy case (1 ms, the scenario's jacobi on every clock), native FMUs, the
compiled engine and the Python master, every clock; the runs alternate clock by clock within each repeat so
that a change of the machine's load falls on all of them; per engine and clock the median wall time of the
stepping (``run_loop``, initialization included) and its ratio to ``product``'s. Prints one JSON line per
engine and clock, and the load (``os.getloadavg``) before and after.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

from mrcosim.build import REPO, kind_dir
from mrcosim.master.clock import CLOCKS
from mrcosim.master.cosim import CoSimulation, Recorder, run_loop
from mrcosim.master.run import fmu_paths, resolve_parameters
from mrcosim.master.scenario import load_scenario
from mrcosim.master.ssp import read_ssd


def _one(engine: str, clock: str, stop: float, fmus: Path) -> float:
    scenario = load_scenario(REPO / "scenarios" / "paper-table4.toml", [f"experiment.stop_time={stop!r}"])
    exp = scenario.experiment
    case = next(c for c in scenario.cases if c.name == "fuzzy")
    system = read_ssd(scenario.system_path)
    cosim = CoSimulation(system, fmu_paths(system, fmus), {}, exp.step, coupling=exp.coupling,
                         stop_time=exp.stop_time, clock=clock)
    params = dict(case.parameters)
    cosim.parameters = resolve_parameters(cosim, params, case.name)
    if engine == "compiled":
        from mrcosim.master.cengine import run_compiled
        cosim.compiled = run_compiled
    recorder = Recorder([tuple(r.split(".", 1)) for r in scenario.record], exp.record_every)
    began = time.perf_counter()
    run_loop(cosim, recorder, exp.n_steps)
    return time.perf_counter() - began


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--stop-time", type=float, default=2.0)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--fmu-dir", default=str(kind_dir("native")))
    args = p.parse_args(argv)
    fmus = Path(args.fmu_dir)
    print(json.dumps({"load_before": os.getloadavg()}), flush=True)
    for engine in ("compiled", "master"):
        times = {c: [] for c in CLOCKS}
        _one(engine, "product", args.stop_time, fmus)   # warm: the FMUs' extraction, the engine's library
        for _ in range(args.repeats):
            for clock in CLOCKS:
                times[clock].append(_one(engine, clock, args.stop_time, fmus))
        base = statistics.median(times["product"])
        for clock in CLOCKS:
            med = statistics.median(times[clock])
            print(json.dumps({"engine": engine, "clock": clock, "median_s": med, "ratio_to_product": med / base,
                              "runs": len(times[clock])}), flush=True)
    print(json.dumps({"load_after": os.getloadavg()}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
