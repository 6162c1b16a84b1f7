"""Seconds per test module from pytest's JUnit XML (``pytest --junitxml=FILE``), summed over its tests.

A test's time there is its setup, call and teardown together (pytest's default ``junit_duration_report``),
so a module fixture's cost is in the module's first test. Under xdist this is the time on the worker that
ran it, a figure less sensitive to the machine's load than the wall time of the run.

    python tools/test_costs.py run.xml                      # every module, costliest first
    python tools/test_costs.py run.xml --table              # as tests/conftest.py's MODULE_SECONDS
    python tools/test_costs.py before.xml after.xml [-m tests/test_x.py ...]   # the two side by side
    python tools/test_costs.py run.xml --workers 2          # the parallel pass's length, per module order

``--workers N`` replays the modules' figures through list scheduling (each module to the worker that is
free first, as ``--dist loadscope`` hands them out): the pass's length in xdist's own order (most tests
first) and costliest first, ordered by the run's own figures and by tests/conftest.py's MODULE_SECONDS.
The figures' load is the run's; the orders are compared on the same figures. Not replayed: the wait for
the FMU builds at the start, and xdist handing a worker its next module a little early.
"""
from __future__ import annotations

import argparse
import sys
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path


def module_seconds(path: Path) -> dict[str, tuple[float, int]]:
    """module path (tests/test_x.py) -> (seconds, number of tests)."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise SystemExit(f"test_costs: {path}: cannot read JUnit XML: {exc}") from None
    seconds: dict[str, float] = defaultdict(float)
    count: dict[str, int] = defaultdict(int)
    for case in root.iter("testcase"):
        module = case.get("classname", "").split(".")
        # classname is the module's dotted path (tests.test_x), with a class name after it if any
        parts = [p for p in module if p]
        while parts and not parts[-1].startswith("test_"):
            parts.pop()
        name = "/".join(parts) + ".py"
        seconds[name] += float(case.get("time") or 0.0)
        count[name] += 1
    return {m: (seconds[m], count[m]) for m in seconds}


def conftest_order():
    """(module, number of tests) -> the cost tests/conftest.py orders that module by."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    import conftest
    return lambda module, n: conftest.scope_seconds(module, dict.fromkeys(range(n)))


def makespan(costs: list[float], workers: int) -> float:
    """Length of the pass when each cost goes, in order, to the worker that is free first."""
    free = [0.0] * workers
    for cost in costs:
        free[free.index(min(free))] += cost
    return max(free)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("xml", nargs="+", type=Path, help="one JUnit XML, or two (before, after)")
    parser.add_argument("--table", action="store_true", help="print a MODULE_SECONDS dict (one XML)")
    parser.add_argument("--workers", type=int, help="replay the modules on this many workers (one XML)")
    parser.add_argument("-m", "--module", action="append", default=[], help="only these modules")
    args = parser.parse_args(argv)
    if len(args.xml) > 2:
        parser.error("give one JUnit XML, or two (before, after)")
    runs = [module_seconds(p) for p in args.xml]
    names = args.module or sorted(set().union(*runs), key=lambda m: -runs[0].get(m, (0.0, 0))[0])
    if args.workers:
        if len(runs) != 1 or args.workers < 1:
            parser.error("--workers needs one JUnit XML and a count of at least 1")
        run = runs[0]
        by_count = [run[m][0] for m in sorted(run, key=lambda m: -run[m][1])]
        by_cost = sorted((s for s, _ in run.values()), reverse=True)
        order = conftest_order()
        by_table = [run[m][0] for m in sorted(run, key=lambda m: -order(m, run[m][1]))]
        total = sum(by_cost)
        print(f"sum of module seconds {total:.1f} s on {args.workers} worker(s): at best {total / args.workers:.1f} s")
        print(f"most tests first (xdist's order): {makespan(by_count, args.workers):.1f} s")
        print(f"costliest first by these figures: {makespan(by_cost, args.workers):.1f} s")
        print(f"costliest first by tests/conftest.py's MODULE_SECONDS: {makespan(by_table, args.workers):.1f} s")
        return 0
    if args.table:
        print("MODULE_SECONDS: dict[str, float] = {")
        for m in names:
            print(f'    "{m}": {runs[0].get(m, (0.0, 0))[0]:.0f},')
        print("}")
        return 0
    total = [0.0] * len(runs)
    for m in names:
        cells = []
        for i, run in enumerate(runs):
            s, n = run.get(m, (0.0, 0))
            total[i] += s
            cells.append(f"{s:9.1f} s {n:5d}")
        print(f"{m:45s}" + "".join(cells))
    print(f"{'total':45s}" + "".join(f"{t:9.1f} s      " for t in total))
    return 0


if __name__ == "__main__":
    sys.exit(main())
