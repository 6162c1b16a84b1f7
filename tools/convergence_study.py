"""The runs behind docs/convergence.md, split into parts that can run side by side.

`mrcosim converge SCENARIO --steps ...` runs every case of a scenario at every
step in one process, one after the other. The study of docs/convergence.md is
several such calls (single rate, Gauss-Seidel, multi-rate, other road seeds,
the other scenarios) plus a few cases only; on a shared 2-core machine it is
quicker as independent processes. Each part here is exactly one `converge()`
call (the same function the CLI wraps) on the scenario with its case list cut
to the named cases, and writes the table and `<part>.json` into --out.

    .venv/bin/python tools/convergence_study.py --list
    .venv/bin/python tools/convergence_study.py single-1ms --out out/convergence-study
    ls out/convergence-study/*.json | ...   # tools/convergence_study.py --summary DIR

The equivalent CLI command of each part is printed with --list (a part that
keeps some cases only has no CLI equivalent beyond running all cases).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "scenarios"
SWITCHING = ["skyhook_onoff", "groundhook", "hybrid", "add", "sh_add", "improved_fuzzy"]

# name: (scenario, cases or None for all, steps, couplings, controller_period, overrides)
PARTS: dict[str, tuple] = {
    # sections 3 and 4: controllers.toml, seed 1, single rate
    "single-2ms": ("controllers.toml", None, [0.002], ["jacobi"], None, []),
    "single-1ms": ("controllers.toml", None, [0.001], ["jacobi", "gauss-seidel"], None, []),
    "single-0.5ms": ("controllers.toml", None, [0.0005], ["jacobi"], None, []),
    "single-0.25ms": ("controllers.toml", None, [0.00025], ["jacobi", "gauss-seidel"], None, []),
    # the same, one law each (to finish the 0.25 ms column beside a running single-0.25ms)
    **{f"single-0.25ms-{c}": ("controllers.toml", [c], [0.00025], ["jacobi"], None, [])
       for c in ("groundhook", "hybrid", "add", "sh_add")},
    # section 5: multi-rate, controller kept at 1 ms (its 1 ms column is single-1ms)
    "multirate-0.5ms": ("controllers.toml", None, [0.0005], ["jacobi"], 0.001, []),
    "multirate-0.25ms": ("controllers.toml", None, [0.00025], ["jacobi"], 0.001, []),
    # section 3, other seeds (the sensitive laws)
    **{f"seed{s}-0.5ms": ("controllers.toml", SWITCHING if s <= 3 else ["skyhook_onoff"], [0.0005], ["jacobi"],
                          None, [f"components.Road.parameters.seed={s}"]) for s in (2, 3, 4, 5, 6)},
    **{f"seed{s}-onoff-1ms": ("controllers.toml", ["skyhook_onoff"], [0.001], ["jacobi"], None,
                              [f"components.Road.parameters.seed={s}"]) for s in (2, 3, 4, 5, 6)},
    **{f"seed{s}-onoff-0.25ms": ("controllers.toml", ["skyhook_onoff"], [0.00025], ["jacobi"], None,
                                 [f"components.Road.parameters.seed={s}"]) for s in (2, 3, 4, 5, 6)},
    # section 7: the other scenarios
    "paper-table4-1ms": ("paper-table4.toml", None, [0.001], ["jacobi"], None, []),
    "bump": ("bump.toml", None, [0.001, 0.0005, 0.00025], ["jacobi"], None, []),
    "passive-linear": ("passive-linear.toml", None, [0.002, 0.001, 0.0005], ["jacobi"], None, []),
}


def scenario_dict(name: str, cases: list[str] | None) -> dict:
    data = tomllib.loads((SCEN / name).read_text(encoding="utf-8"))
    if cases is not None:
        known = [c["name"] for c in data.get("cases", [])]
        missing = [c for c in cases if c not in known]
        if missing:
            raise SystemExit(f"{name}: no case(s) {', '.join(missing)}")
        data["cases"] = [c for c in data["cases"] if c["name"] in cases]
    return data


def cli_equivalent(part: str) -> str:
    scen, cases, steps, couplings, period, overrides = PARTS[part]
    cmd = (f"mrcosim converge scenarios/{scen} --steps {' '.join(repr(s) for s in steps)} "
           f"--couplings {' '.join(couplings)}")
    if period is not None:
        cmd += f" --controller-period {period!r}"
    cmd += "".join(f" --set {o}" for o in overrides)
    return cmd + ("" if cases is None else f"   (cases {', '.join(cases)} only)")


def run_part(part: str, out: Path) -> Path:
    from mrcosim.master.converge import converge   # heavy: only when a part runs

    from dataclasses import asdict
    scen, cases, steps, couplings, period, overrides = PARTS[part]
    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    partial = out / f"{part}.rows.jsonl"   # each row as it finishes: a stopped part keeps what it measured
    partial.write_text("", encoding="utf-8")

    def progress(r):
        print(f"  {r.label} {1e3 * r.step:g} ms {r.coupling}: {100 * r.max_error():.3f} %", flush=True)
        clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(r).items()}
        with open(partial, "a", encoding="utf-8") as f:
            f.write(json.dumps(clean) + "\n")

    table = converge(scenario_dict(scen, cases), steps=steps, couplings=couplings, controller_period=period,
                     overrides=overrides, progress=progress)
    path = table.write_json(out / f"{part}.json")
    text = table.format()
    (out / f"{part}.txt").write_text(text + f"\n\nwall {time.perf_counter() - start:.0f} s\n", encoding="utf-8")
    print(text)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("parts", nargs="*", help="parts to run (see --list)")
    p.add_argument("--list", action="store_true", help="list the parts and their CLI equivalents")
    p.add_argument("--out", default=str(ROOT / "out" / "convergence-study"))
    args = p.parse_args(argv)
    if args.list or not args.parts:
        for name in PARTS:
            print(f"{name:22s} {cli_equivalent(name)}")
        return 0
    unknown = [x for x in args.parts if x not in PARTS]
    if unknown:
        print(f"convergence_study: unknown part(s) {', '.join(unknown)} (see --list)", file=sys.stderr)
        return 2
    for part in args.parts:
        run_part(part, Path(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
