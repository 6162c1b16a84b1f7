"""``mrcosim tune``: the search (grid then bounded Nelder-Mead), tune files, a short tune on the FMUs.

The search is the one tools/tune_controllers.py runs (each candidate one run through the
product); the explicit initial simplex must give scipy's default iterates, else the tool's
measured tuning (docs/paper-reproduction.md section 4) would not reproduce.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize

from mrcosim import cli
from mrcosim.sweep.tune import grid_then_nelder_mead, initial_simplex, load_tune, objective, tune

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "scenarios" / "paper-table4.toml"
C_SKY = "components.Controller.parameters.skyhook.c_sky"


def rosen(x):
    return float(sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2))


@pytest.mark.parametrize("x0, bounds", [
    ([-1.2, 1.0, 0.5], [(-2.0, 2.0), (-2.0, 2.0), (-2.0, 2.0)]),
    ([0.0, 1.99, 1.0], [(-2.0, 2.0), (-2.0, 2.0), (0.0, 1.02)]),    # a zero coordinate; vertices beyond a bound
    ([math.log(53.5), math.log(1.7), math.log(0.25)], [(0.0, 4.9), (-1.0, 2.6), (-4.2, -1.4)]),
])
def test_explicit_initial_simplex_gives_scipys_default_iterates(x0, bounds):
    x0 = np.asarray(x0)
    opts = {"maxfev": 80, "xatol": 1e-3, "fatol": 1e-5}
    default = minimize(rosen, x0, method="Nelder-Mead", bounds=bounds, options=opts)
    ours = minimize(rosen, x0, method="Nelder-Mead", bounds=bounds,
                    options={**opts, "initial_simplex": initial_simplex(x0, bounds)})
    assert ours.nfev == default.nfev
    assert np.array_equal(ours.x, default.x) and ours.fun == default.fun


def test_search_takes_the_grid_then_polishes_in_batches():
    batches = []

    def evaluate(cands):
        batches.append(len(cands))
        return [(c["a"] - 2.7) ** 2 + (math.log(c["b"]) - 1.0) ** 2 + (0.0 if c["s"] == "x" else 1.0) for c in cands]

    grid = [{"a": a, "b": b, "s": s} for a in (0.0, 2.0, 4.0) for b in (1.0, 3.0) for s in ("x", "y")]
    res = grid_then_nelder_mead(evaluate, grid, lambda c: [c["a"], math.log(c["b"])],
                                lambda x, best: {**best, "a": float(x[0]), "b": math.exp(x[1])},
                                [(0.0, 5.0), (-1.0, 2.0)], {"maxfev": 200, "xatol": 1e-6, "fatol": 1e-10})
    assert res.grid_best == {"a": 2.0, "b": 3.0, "s": "x"} and res.grid_size == 12
    assert batches[0] == 12 and batches[1] == 3     # the grid, then the N+1 = 3 simplex vertices in one batch
    assert res.best["s"] == "x"
    assert res.best["a"] == pytest.approx(2.7, abs=1e-3) and res.best["b"] == pytest.approx(math.e, rel=1e-3)
    assert res.value <= res.grid_value


def test_search_respects_the_bounds():
    res = grid_then_nelder_mead(lambda cs: [(c["a"] - 10.0) ** 2 for c in cs], [{"a": 0.0}, {"a": 1.0}],
                                lambda c: [c["a"]], lambda x, best: {"a": float(x[0])}, [(0.0, 3.0)],
                                {"maxfev": 100})
    assert res.best["a"] == pytest.approx(3.0, abs=1e-6) and res.best["a"] <= 3.0


def test_default_objective_is_the_paper_reproduction_one():
    base = {"rms_body_acceleration_wk": 2.0, "rms_suspension_deflection": 0.01, "rms_tyre_deflection": 0.004}
    better = {"rms_body_acceleration_wk": 1.8, "rms_suspension_deflection": 0.009, "rms_tyre_deflection": 0.004}
    worse_defl = {**better, "rms_suspension_deflection": 0.011}
    assert objective(better, base) == pytest.approx(0.9)
    assert objective(worse_defl, base) == pytest.approx(0.9 + 10 * 0.1)


def tune_file(tmp_path: Path, body: str = "", params: str | None = None, name="t.toml") -> Path:
    text = f"""[tune]
scenario = "{SCENARIO}"
case = "fuzzy"
baseline = "passive"
train_seeds = [1]
test_seeds = [2, 3]
set = {{ "experiment.stop_time" = 0.6, "experiment.warmup" = 0.1 }}
{body}
[tune.parameters]
{params if params is not None else f'"{C_SKY}" = {{ grid = [1000.0, 4000.0], bounds = [500.0, 8000.0], scale = "log", digits = 1 }}'}
"components.Controller.parameters.variant" = {{ grid = ["skyhook_continuous"] }}
[tune.nelder_mead]
maxfev = 5
"""
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def short_tune(tmp_path_factory, fmu_dir):
    """A 2-candidate grid and 5 Nelder-Mead evaluations of the skyhook gain, in this process."""
    tmp = tmp_path_factory.mktemp("tune")
    spec = load_tune(tune_file(tmp), fmu_dir=fmu_dir)
    doc = tune(spec, tmp / "out", workers=1, fmu_dir=fmu_dir, progress=False, log=lambda m: None)
    return tmp, spec, doc


def test_short_tune_on_the_fmus_reports_train_and_held_out_seeds(short_tune, fmu_dir):
    tmp, spec, doc = short_tune
    assert doc["grid_size"] == 2 and doc["nm_evaluations"] <= 5 + 1
    assert doc["J_train"] <= doc["J_grid_best"]
    assert 500.0 <= doc["tuned"][C_SKY] <= 8000.0 and doc["tuned"][C_SKY] == round(doc["tuned"][C_SKY], 1)
    for label, seeds in (("train", [1]), ("test", [2, 3])):
        rep = doc["report"][label]
        assert rep["seeds"] == seeds
        assert rep["baseline"]["J"][0] == pytest.approx(1.0)   # the baseline against itself
        assert rep["tuned"]["complete"] == f"{len(seeds)}/{len(seeds)}"
    # the tuned J on the training seed is the search's own value
    assert doc["report"]["train"]["tuned"]["J"][0] == doc["J_train"]
    saved = json.loads((tmp / "out" / "tune.json").read_text())
    assert saved["tuned"] == doc["tuned"]


def test_tune_again_reruns_nothing_and_finds_the_same(short_tune, fmu_dir):
    tmp, spec, doc = short_tune
    again = tune(spec, tmp / "out", workers=1, fmu_dir=fmu_dir, progress=False, log=lambda m: None)
    assert again["points_run"] == 0 and again["tuned"] == doc["tuned"] and again["history"] == doc["history"]


def test_tune_on_two_workers_finds_the_same_as_in_process(short_tune, tmp_path, fmu_dir):
    _, spec, one = short_tune
    two = tune(spec, tmp_path / "b", workers=2, fmu_dir=fmu_dir, progress=False, log=lambda m: None)
    assert two["points_run"] == one["points_run"]
    assert (two["tuned"], two["J_train"], two["history"], two["report"]) == \
        (one["tuned"], one["J_train"], one["history"], one["report"])


def test_cli_tune_prints_the_tuned_values(short_tune, fmu_dir, capsys):
    tmp, _, _ = short_tune
    code = cli.main(["tune", str(tmp / "t.toml"), "--out", str(tmp / "out"), "--workers", "1",
                     "--fmu-dir", str(fmu_dir)])
    out = capsys.readouterr().out
    assert code == 0
    assert f"  {C_SKY} = " in out and "test seeds [2, 3]:" in out


BAD = [
    ('case = "fuzzy"', 'case = "fuzy"', "tune.case", "no case named 'fuzy'"),
    ("test_seeds = [2, 3]", "test_seeds = [1, 2]", "tune.test_seeds", "also training seeds"),
    ('baseline = "passive"', 'baseline = "fuzzy"', "tune.baseline", "another case"),
    ("maxfev = 5", "maxfev = -1", "tune.nelder_mead.maxfev", "integer >= 0"),
    ("[tune.nelder_mead]", '[tune.objective]\nkpi = "comfort"\n[tune.nelder_mead]', "tune.objective", "unknown KPI"),
    ("grid = [1000.0, 4000.0], bounds", "grid = [1000.0, 9000.0], bounds", f"tune.parameters.{C_SKY}.grid",
     "outside the bounds"),
    ('scale = "log"', 'scale = "cubic"', f"tune.parameters.{C_SKY}.scale", "linear"),
    (f'"{C_SKY}"', '"components.Controller.parameters.skyhook.c_skyy"',
     "tune.parameters.components.Controller.parameters.skyhook.c_skyy", "c_skyy"),
]


@pytest.mark.parametrize("old, new, key, fragment", BAD, ids=[b[2] for b in BAD])
def test_bad_tune_file_gives_one_line_naming_file_and_key(tmp_path, fmu_dir, capsys, old, new, key, fragment):
    path = tune_file(tmp_path)
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    code = cli.main(["tune", str(path), "--out", str(tmp_path / "o"), "--fmu-dir", str(fmu_dir)])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1
    assert lines[0].startswith(f"mrcosim: error: {path}") and f"key '{key}'" in lines[0] and fragment in lines[0]
    assert not (tmp_path / "o").exists()
