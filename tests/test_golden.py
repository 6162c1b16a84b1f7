"""Golden results: every scenario x coupling x step multiples gives the stored numbers BIT FOR BIT.

The files in tests/golden/ hold every output of every FMU at every macro step
and the KPIs, as computed by the master and the Python-flavour FMUs of the
commit named in tools/make_golden.py (before the lean master loop, the lazy
FMU outputs and the scalar RK4). A speed-up must not change one bit:
``np.array_equal``, no tolerance; on both engines, the compiled one (master/cengine.py) and the
Python master. The FMUs are built here from the current
sources by ``make_golden.build_fmus`` (the one place that picks the flavour).
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("make_golden", ROOT / "tools" / "make_golden.py")
make_golden = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_golden)

RUNS = make_golden.golden_runs()


def _id(entry) -> str:
    return make_golden.file_name(*entry)[:-len(".npz")]


@pytest.fixture(scope="module")
def golden_fmus(tmp_path_factory) -> Path:
    return make_golden.build_fmus(tmp_path_factory.mktemp("golden_fmus"))


def test_every_scenario_and_coupling_has_golden_results():
    names = {p.stem for p in make_golden.scenario_files()}
    covered = {(s, c) for s, c, m in RUNS if not m}
    from mrcosim.master.cosim import COUPLINGS
    assert covered == {(s, c) for s in names for c in COUPLINGS}
    missing = [make_golden.file_name(*e) for e in RUNS if not (make_golden.GOLDEN / make_golden.file_name(*e)).is_file()]
    assert not missing, f"no golden file for {missing}: run tools/make_golden.py at the commit its docstring names"


@pytest.mark.parametrize("engine", ["compiled", "master"])
@pytest.mark.parametrize("entry", RUNS, ids=_id)
def test_results_equal_golden_bit_for_bit(entry, engine, golden_fmus):
    if engine == "compiled":   # a compiled engine that fell back to the Python master would prove nothing
        from mrcosim.master.cengine import available
        assert available() is None, available()
    path = make_golden.GOLDEN / make_golden.file_name(*entry)
    with np.load(path) as stored:
        golden = {k: stored[k] for k in stored.files}
    now = make_golden.compute(*entry, golden_fmus, engine=engine)
    assert sorted(now) == sorted(golden)
    differ = []
    for key, want in golden.items():
        got = now[key]
        if got.shape != want.shape or not np.array_equal(got, want):
            first = int(np.argmax(got != want)) if got.shape == want.shape and got.ndim else 0
            worst = float(np.max(np.abs(got - want))) if got.shape == want.shape else float("nan")
            differ.append(f"{key} (first at sample {first}, max |diff| {worst:.3g})")
    assert not differ, f"{len(differ)} of {len(golden)} arrays differ: " + "; ".join(differ[:8])
