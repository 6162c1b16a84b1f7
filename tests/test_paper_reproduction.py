"""Paper reproduction (Meng & Zhou 2019, Table 4): scenario, tuned controller sets, and the
measured statements of docs/paper-reproduction.md.

Oracles: the paper's Table 4 written out here from REFERENCE.md section 5; the monolithic
reference ``mrcosim.reference`` (stiff solver) for the pure-Python loop of tools/pure_loop.py (the
gap study's loop); the scenario file itself for the tuning tool's evaluations (``Product``);
seed-to-seed scatter measured in the test for every tolerance on a paper number; a frequency-
domain integral (numpy, written here) for the covariance analysis; the LQ optimum's defining
property (no linear feedback does better on its own cost) for the bound.

Runtime: one 10 s evaluation through the product (native FMUs, container engine) costs about
0.4 s, the reference about 1.2 s per simulated second; the default tests take about 30 s.
"""
from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from mrcosim import metrics
from mrcosim.master.scenario import load_scenario
from mrcosim.physics import control
from mrcosim.physics.params import load_parameter_set
from mrcosim.reference import LoopConfig, simulate_reference

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "paper-table4.toml"


def _load_tool():
    spec = importlib.util.spec_from_file_location("tune_controllers", ROOT / "tools" / "tune_controllers.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("tune_controllers", module)
    spec.loader.exec_module(module)
    return module


tool = _load_tool()

# Paper Table 4 as REFERENCE.md section 5 gives it: (body acceleration m/s2, suspension
# deflection m, tyre displacement m) per case.
PAPER_TABLE_4 = {
    "passive": (1.0837, 0.0100, 0.0042),
    "fuzzy": (0.5458, 0.0041, 0.0026),
    "improved_fuzzy": (0.4044, 0.0036, 0.0020),
}
TUNED_SETS = {"fuzzy": "controller-fuzzy-tuned", "improved_fuzzy": "controller-improved-fuzzy-tuned"}


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SCENARIO)


@pytest.fixture(scope="module")
def product(native_fmu_dir):
    """The tuning tool's evaluations: mrcosim.run on the native FMUs, container engine."""
    return tool.Product(native_fmu_dir)


@pytest.fixture(scope="module")
def passive_runs(product, scenario):
    return {s: product.run(None, s) for s in scenario.experiment.seeds}


def tuned(name: str) -> dict:
    pset = load_parameter_set(TUNED_SETS[name])
    return dict(pset.values, variant=pset.variant)


# ------------------------------------------------------------------ the scenario file

@pytest.mark.parametrize("case", sorted(PAPER_TABLE_4), ids=str)
def test_paper_table4_comparison_carries_the_papers_numbers_exactly(scenario, case):
    acc, defl, tyre = PAPER_TABLE_4[case]
    ref = scenario.comparison.reference[case]
    # the paper's acceleration sits beside both our unweighted and our Wk-weighted RMS
    assert ref == {"rms_body_acceleration": acc, "rms_body_acceleration_wk": acc,
                   "rms_suspension_deflection": defl, "rms_tyre_deflection": tyre}
    assert scenario.comparison.baseline == "passive"


def test_paper_table4_runs_several_roads_and_never_the_tuning_road(scenario):
    seeds = scenario.experiment.seeds
    assert len(seeds) >= 5
    assert tool.TUNING_SEED not in seeds


def test_paper_table4_cases_are_passive_at_0A_and_the_tuned_sets(scenario):
    cases = {c.name: c.parameters["Controller"] for c in scenario.cases}
    assert {k: v.value for k, v in cases["passive"].items()} == {"variant": "passive", "passive.current": 0.0}
    for name, set_name in TUNED_SETS.items():
        given = {k: v.value for k, v in cases[name].items() if not k.startswith("@")}
        assert given == load_parameter_set(set_name).values


def test_improved_set_uses_the_fuzzy_set_as_its_main_system():
    fuzzy, improved = tuned("fuzzy"), tuned("improved_fuzzy")
    assert {k: v for k, v in improved.items() if k.startswith("fuzzy.")} == \
        {k: v for k, v in fuzzy.items() if k.startswith("fuzzy.")}


# ------------------------------------------------------------------ the sign convention

def _mean_current_by_add_sign(controller) -> tuple[float, float]:
    """Mean current (A) where zs_dd*(zs_d - zu_d) > 0 and where it is < 0, over a grid of states."""
    on, off = [], []
    for acc in (-3.0, -1.0, -0.3, 0.3, 1.0, 3.0):           # m/s2
        for zd in (-0.2, -0.05, -0.01, 0.01, 0.05, 0.2):     # m/s
            u = control.ControllerInputs(acc, 0.0, -zd, 0.0, zd)
            (on if acc * zd > 0 else off).append(controller.current(u))
    return float(np.mean(on)), float(np.mean(off))


@pytest.mark.parametrize("params, add_like", [
    ({}, False),                                           # printed reading, default factors
    ({"fuzzy.k_velocity": -2.0}, True),                    # relative velocity mirrored
    ({"fuzzy.k_acceleration": -0.4}, True),                # acceleration mirrored
    ({"fuzzy.k_velocity": -2.0, "fuzzy.k_acceleration": -0.4}, False),
], ids=["printed", "velocity-mirrored", "acceleration-mirrored", "both-mirrored"])
def test_table2_commands_high_current_where_add_does_only_with_one_input_mirrored(params, add_like):
    on, off = _mean_current_by_add_sign(control.make_controller("fuzzy", params))
    assert (on > off) == add_like


def test_tuned_fuzzy_set_is_add_like():
    on, off = _mean_current_by_add_sign(control.make_controller("fuzzy", {k: v for k, v in tuned("fuzzy").items()
                                                                          if k != "variant"}))
    assert on > 5.0 * off


# ------------------------------------------------------------------ the pure loop of the gap study

def test_the_pure_loop_of_the_gap_study_matches_the_monolithic_reference():
    # 3 s of the improved fuzzy controller (the most switching of the three) on seed 2, with the
    # factors of its first tuning (tests/golden/models: the set these bounds were measured with). The
    # re-tuned set sits where one sample's decision flips between two integrators: at t = 2.571 s the
    # current differs by 7.7 % of its RMS for one sample (RMS difference 1.7e-3 of the acceleration's);
    # for it the KPIs are compared instead (test_cosimulated_paper_table4_agrees_with_the_pure_loop).
    pset = load_parameter_set(ROOT / "tests" / "golden" / "models" / "controller-improved-fuzzy-tuned.toml")
    ctrl = dict(pset.values, variant=pset.variant)
    loop = tool.Loop()
    fast = loop.simulate(ctrl, 2, stop_time=3.0)
    road = dict(load_parameter_set("road-iso8608-class-c").values, seed=2)
    damper = dict(load_parameter_set("damper-tanh-reading-a").values, variant="tanh")
    ref = simulate_reference(LoopConfig(road=road, damper=damper, controller=ctrl), 3.0, 1e-3)
    # measured: RMS differences 1.5e-4 (acceleration) to 4.8e-4 (current) of the signals' RMS; the
    # largest single sample (current 1.5 %) is where the steep Kc velocity input (full scale
    # 7.8 mm/s) turns a tiny state difference into a current difference for one sample
    for key in ("body_acceleration", "suspension_deflection", "tyre_deflection", "current"):
        scale = math.sqrt(np.mean(ref[key] ** 2))
        diff = fast[key] - ref[key]
        assert math.sqrt(np.mean(diff ** 2)) < 1e-3 * scale, key
        assert np.max(np.abs(diff)) < 3e-2 * scale, key


# ------------------------------------------------------------------ passive column vs the paper

def _within_seed_scatter(values, paper_value) -> tuple[bool, float, float]:
    """Is the paper's single-road value inside our mean +- 2 sigma of (one road - our mean)?"""
    v = np.asarray(values)
    sigma = float(v.std(ddof=1)) * math.sqrt(1.0 + 1.0 / v.size)
    return abs(float(v.mean()) - paper_value) < 2.0 * sigma, float(v.mean()), sigma


@pytest.mark.parametrize("kpi, paper_value, matches", [
    ("rms_suspension_deflection", 0.0100, True),
    ("rms_tyre_deflection", 0.0042, True),
    ("rms_body_acceleration_wk", 1.0837, True),
    ("rms_body_acceleration", 1.0837, False),
], ids=["deflection", "tyre", "acceleration-Wk", "acceleration-unweighted"])
def test_passive_column_matches_the_paper_within_seed_scatter(passive_runs, kpi, paper_value, matches):
    # the paper's body acceleration is consistent with the Wk-weighted RMS, not the unweighted one
    ok, mean, sigma = _within_seed_scatter([r[kpi] for r in passive_runs.values()], paper_value)
    assert ok == matches, (kpi, mean, sigma, paper_value)


# ------------------------------------------------------------------ tuned controllers on other roads

@pytest.mark.parametrize("name", sorted(TUNED_SETS), ids=str)
def test_tuned_controller_beats_passive_on_every_non_tuning_road_of_the_scenario(product, passive_runs, name):
    for seed, passive in passive_runs.items():
        k = product.run(tuned(name), seed)
        assert tool.objective(k, passive) < 1.0, seed
        for kpi in ("rms_body_acceleration_wk", "rms_suspension_deflection", "rms_tyre_deflection"):
            assert k[kpi] < passive[kpi], (seed, kpi)


def test_printed_reading_with_default_factors_is_worse_than_passive(product, passive_runs):
    seed = min(passive_runs)
    k = product.run({"variant": "fuzzy"}, seed)
    assert k["rms_body_acceleration_wk"] > 1.5 * passive_runs[seed]["rms_body_acceleration_wk"]


# ------------------------------------------------------------------ covariance analysis and the bound

def _frequency_domain_rms(c: float) -> dict:
    """RMS of the linear passive car on the filtered-noise road by integrating |H|^2 * G_zr over f."""
    ms, mu, ks, kt = 391.0, 50.7, 60000.0, 181000.0
    v = 50.0 / 3.6
    a, b = 2 * math.pi * 0.011 * v, 2 * math.pi * 0.1 * math.sqrt(256e-6 * v)
    f = np.concatenate([np.linspace(0.0, 1e-3, 50, endpoint=False), np.geomspace(1e-3, 2e3, 400001)])
    w = 2 * math.pi * f
    g_road = b * b / (a * a + w * w)    # one-sided PSD of zr (m^2/Hz) for unit one-sided white noise
    # [zs, zu] / zr from the two equations of motion at j*w
    det = (-w ** 2 * ms + 1j * w * c + ks) * (-w ** 2 * mu + 1j * w * c + ks + kt) - (1j * w * c + ks) ** 2
    zs = (1j * w * c + ks) * kt / det
    zu = (-w ** 2 * ms + 1j * w * c + ks) * kt / det
    acc = -w ** 2 * zs
    out = {"acc": acc, "wk": acc * metrics.frequency_response(f, "Wk"), "defl": zs - zu, "tyre": zu - 1.0}
    return {k: math.sqrt(np.trapezoid(np.abs(h) ** 2 * g_road, f)) for k, h in out.items()}


@pytest.mark.parametrize("c", [1700.0, 5000.0], ids=["c1700", "c5000"])
def test_covariance_analysis_matches_a_frequency_domain_integral(c):
    lyap = tool.LinearQuarterCar().passive(c)
    freq = _frequency_domain_rms(c)
    for key in ("acc", "wk", "defl", "tyre"):
        assert lyap[key] == pytest.approx(freq[key], rel=2e-3), key


def test_lq_optimum_beats_every_passive_damper_on_its_own_cost():
    lin = tool.LinearQuarterCar()
    q_defl, q_tyre = 1e4, 1e5
    best = lin.lqr(q_defl, q_tyre, weighted=False)
    for c in (500.0, 1700.0, 3000.0, 10000.0):
        p = lin.passive(c)
        assert best["cost"] < p["acc"] ** 2 + q_defl * p["defl"] ** 2 + q_tyre * p["tyre"] ** 2


@pytest.mark.parametrize("case", ["fuzzy", "improved_fuzzy"], ids=str)
def test_papers_deflection_and_tyre_reductions_together_are_out_of_reach_of_any_controller(case):
    # For any causal controller (active or semi-active, full state and road height known),
    # E[a^2] + q_d*E[d^2] + q_t*E[t^2] >= J*(q), the LQ optimum. So reaching the paper's
    # deflection and tyre ratios (applied to our linear passive, c = 1700 N*s/m) needs
    # E[a^2] >= J*(q) - q_d*d^2 - q_t*t^2; at large q this exceeds (10 x passive)^2.
    lin = tool.LinearQuarterCar()
    base = lin.passive(1700.0)
    _, rd, rt = (p / b for p, b in zip(PAPER_TABLE_4[case], PAPER_TABLE_4["passive"]))
    q_defl = q_tyre = 1e9
    optimum = lin.lqr(q_defl, q_tyre, weighted=False)["cost"]
    needed_acceleration_squared = optimum - q_defl * (rd * base["defl"]) ** 2 - q_tyre * (rt * base["tyre"]) ** 2
    assert needed_acceleration_squared > (10.0 * base["acc"]) ** 2


# ------------------------------------------------------------------ the co-simulation

@pytest.fixture(scope="module")
def cosimulated_table4(native_fmu_dir):
    from mrcosim.master.run import run
    result = run(SCENARIO, fmu_dir=native_fmu_dir)   # the master engine, as `mrcosim run` does by default
    assert result.complete
    return result


def test_the_tuning_tool_evaluates_exactly_what_paper_table4_runs(cosimulated_table4, product):
    params = {"passive": None, "fuzzy": tuned("fuzzy"), "improved_fuzzy": tuned("improved_fuzzy")}
    for r in cosimulated_table4.runs:
        k = product.run(params[r.name], r.seed)
        assert {key: k[key] for key in r.kpis} == r.kpis, r.label


@pytest.mark.slow
def test_cosimulated_paper_table4_agrees_with_the_pure_loop(cosimulated_table4):
    loop = tool.Loop()
    params = {"passive": None, "fuzzy": tuned("fuzzy"), "improved_fuzzy": tuned("improved_fuzzy")}
    for r in cosimulated_table4.runs:
        fast = loop.run(params[r.name], r.seed)
        for kpi in ("rms_body_acceleration", "rms_body_acceleration_wk", "rms_suspension_deflection",
                    "rms_tyre_deflection"):
            assert r.kpis[kpi] == pytest.approx(fast[kpi], rel=1e-2), (r.label, kpi)
