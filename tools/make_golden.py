"""Golden results of the co-simulation master: every scenario x coupling x case, bit for bit.

    PYTHONPATH=src python tools/make_golden.py [--out tests/golden] [--fmu-dir DIR]

The files in tests/golden/ were written by this script at commit 52deea5
(branch point of the ``speed`` branch: the master, SpecSlave and the Vehicle
RK4 before the lean loop, the lazy outputs and the scalar RK4), with the
Python-flavour FMUs built from that commit's sources. tests/test_golden.py
re-runs every entry of ``golden_runs()`` with the FMUs built from the
current sources and compares every recorded sample and every KPI with
``np.array_equal`` (no tolerance): a change to the master or to the FMUs that
moves any value by one bit fails it.

What is pinned, per scenario in scenarios/ (``golden_runs``):

- every coupling of ``mrcosim.master.cosim.COUPLINGS``;
- every case, with the scenario's first road seed (the seed only selects the
  Road's noise; one is enough to pin the arithmetic);
- the multi-rate step multiples of ``MULTI_RATE`` (no scenario uses step
  multiples today; these cover the multi-rate paths of every coupling that
  allows them: all but sequential-transfer, which is single-rate; Controller
  x3 with Damper x2 is the case where the Damper is due only after the
  Controller's communication point, so the master reads the Controller into
  a hold buffer there: master/cosim.py, "Multi-rate");
- every output of every FMU, recorded at every macro step (the scenario's
  ``record`` list is replaced by all outputs), plus the KPIs of the run;
- short runs (``STEPS`` macro steps, warm-up 0) so that the whole set takes
  seconds; bump.toml moves its bump to 0.1 m so that it is crossed within them (from 7 ms to 79 ms).

Each golden file is one ``.npz`` per (scenario, coupling, step multiples),
with arrays ``<run label>/<column>`` (``time`` and ``Component.variable``)
and ``<run label>/kpi/<name>``.

The FMUs are built by ``build_fmus`` only: the one place that says which
flavour the golden results pin (the Python flavour; when ``build_all`` gets a
flavour argument, pass it there).
"""
from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO / "src") not in sys.path:
    sys.path.insert(0, str(REPO / "src"))

from mrcosim.build import all_specs, build_all  # noqa: E402
from mrcosim.master.cosim import COUPLINGS  # noqa: E402
from mrcosim.master.run import run  # noqa: E402
from mrcosim.master.scenario import load_scenario  # noqa: E402
from mrcosim.master.ssp import read_ssd  # noqa: E402

SCENARIOS = REPO / "scenarios"
GOLDEN = REPO / "tests" / "golden"
GOLDEN_COMMIT = "52deea5"
STEPS = 300          # macro steps per run: 0.3 s at 1 ms, 75 ms at 0.25 ms
MULTI_RATE = {       # scenario -> extra step-multiple sets (the single-rate run is always there)
    "paper-table4": ({"Controller": 2}, {"Controller": 4, "Damper": 2}, {"Controller": 3, "Damper": 2}),
    "damper-rig": ({"Damper": 2},),
}
SCENARIO_EDITS = {   # scenario -> component -> parameters added so that short runs see the event
    "bump": {"Road": {"bump.position": 0.1}},
}
PINNED_SETS = GOLDEN / "models"
"""Parameter sets as they were when the golden files were written (the tuned controller sets, re-tuned
since through the product: tools/tune_controllers.py): a scenario naming one of these runs with the
pinned copy, so that the golden files keep pinning the arithmetic, not today's tuning."""


def build_fmus(out: Path) -> Path:
    """The FMUs the golden results pin: the Python flavour, built from the current sources."""
    build_all(out, kind="python")
    return out


def scenario_files() -> list[Path]:
    return sorted(SCENARIOS.glob("*.toml"))


def golden_runs() -> list[tuple[str, str, dict]]:
    """(scenario name, coupling, step multiples) of every golden file."""
    out = []
    for path in scenario_files():
        for coupling in COUPLINGS:
            out.append((path.stem, coupling, {}))
            if coupling != "sequential-transfer":
                out += [(path.stem, coupling, dict(m)) for m in MULTI_RATE.get(path.stem, ())]
    return out


def file_name(scenario: str, coupling: str, multiples: dict) -> str:
    rate = "".join(f"__{c}x{m}" for c, m in sorted(multiples.items()))
    return f"{scenario}__{coupling}{rate}.npz"


def _all_outputs(system_path: Path) -> tuple[str, ...]:
    specs = all_specs()
    system = read_ssd(system_path)
    return tuple(f"{c.name}.{v.name}" for c in system.components
                 for v in specs[Path(c.fmu_name).stem].by_causality("output"))


def scenario_for(name: str, coupling: str, multiples: dict, engine: str | None = None):
    """The golden entry's scenario; ``engine``: experiment.engine (None: the scenario's, i.e. the default)."""
    path = SCENARIOS / f"{name}.toml"
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    exp = data["experiment"]
    if engine is not None:
        exp["engine"] = engine
    exp["stop_time"] = STEPS * exp["step"]
    exp["output_interval"] = exp["step"]
    exp["warmup"] = 0.0
    exp["coupling"] = coupling
    exp["step_multiples"] = dict(multiples)
    if exp.get("seeds"):
        exp["seeds"] = exp["seeds"][:1]
    for comp, params in SCENARIO_EDITS.get(name, {}).items():
        data.setdefault("components", {}).setdefault(comp, {}).setdefault("parameters", {}).update(params)
    tables = list(data.get("components", {}).values()) + [c for case in data.get("cases", [])
                                                          for c in case.get("components", {}).values()]
    for table in tables:
        pinned = PINNED_SETS / f"{table.get('parameter_set')}.toml"
        if pinned.is_file():
            table["parameter_set"] = str(pinned)
    scenario = load_scenario(data, origin=str(path))
    scenario.record = _all_outputs(scenario.system_path)
    return scenario


def compute(name: str, coupling: str, multiples: dict, fmu_dir: Path, engine: str | None = None) -> dict[str, np.ndarray]:
    """Every recorded column and KPI of every run of one golden entry, keyed as in the files."""
    result = run(scenario_for(name, coupling, multiples, engine), fmu_dir=fmu_dir)
    arrays = {}
    for r in result.runs:
        if not r.complete:
            raise RuntimeError(f"{name} {coupling} {multiples}: run {r.label} failed: {r.error}")
        for column, values in r.columns.items():
            arrays[f"{r.label}/{column}"] = np.asarray(values, dtype=np.float64)
        for kpi, value in r.kpis.items():
            arrays[f"{r.label}/kpi/{kpi}"] = np.float64(value)
    return arrays


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(GOLDEN), help="folder for the .npz files (default tests/golden)")
    ap.add_argument("--fmu-dir", help="folder for the freshly built FMUs (default: a temporary folder)")
    args = ap.parse_args(argv)
    import tempfile
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        fmu_dir = build_fmus(Path(args.fmu_dir or tmp))
        for name, coupling, multiples in golden_runs():
            arrays = compute(name, coupling, multiples, fmu_dir)
            target = out / file_name(name, coupling, multiples)
            np.savez_compressed(target, **arrays)
            print(f"wrote {target} ({len(arrays)} arrays)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
