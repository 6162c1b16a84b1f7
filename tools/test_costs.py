"""Seconds per test module from pytest's JUnit XML (``pytest --junitxml=FILE``), summed over its tests.

A test's time there is its setup, call and teardown together (pytest's default ``junit_duration_report``),
so a module fixture's cost is in the module's first test. Under xdist this is the time on the worker that
ran it, a figure less sensitive to the machine's load than the wall time of the run.

    python tools/test_costs.py run.xml                      # every module, costliest first
    python tools/test_costs.py run.xml --table              # as tests/conftest.py's MODULE_SECONDS
    python tools/test_costs.py before.xml after.xml [-m tests/test_x.py ...]   # the two side by side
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("xml", nargs="+", type=Path, help="one JUnit XML, or two (before, after)")
    parser.add_argument("--table", action="store_true", help="print a MODULE_SECONDS dict (one XML)")
    parser.add_argument("-m", "--module", action="append", default=[], help="only these modules")
    args = parser.parse_args(argv)
    if len(args.xml) > 2:
        parser.error("give one JUnit XML, or two (before, after)")
    runs = [module_seconds(p) for p in args.xml]
    names = args.module or sorted(set().union(*runs), key=lambda m: -runs[0].get(m, (0.0, 0))[0])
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
