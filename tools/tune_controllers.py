#!/usr/bin/env python3
"""Sign-convention study, tuning and gap measurements for the fuzzy controllers (Meng & Zhou 2019).

Run from the repository root (``.venv/bin/python tools/tune_controllers.py CMD``):

``signs``     the four readings of the unstated input sign conventions (velocity
              zs_d - zu_d or zu_d - zs_d, acceleration up- or down-positive),
              for fuzzy and improved fuzzy, at the default factors and at each
              reading's own best point of ``SIGN_GRID`` (factors, gain, the 'L'
              cell), with Table 3 read the same way or as printed.
``tune``      the documented tuning (see TUNING below) on ONE road seed; prints the
              tuned sets as TOML parameter lines.
``evaluate``  passive / fuzzy / improved fuzzy (printed defaults and the tuned sets
              shipped in models/) and the classic laws on the evaluation seeds
              2..21: mean and spread, per-road reductions, paired comparison.
``gaps``      the measurements behind docs/paper-reproduction.md: noise scaling,
              semi-active limits (linear-system covariance bound, ideal active and
              clipped skyhook), Wk weighting, constant-current sweep.
``all``       everything above, in that order.

Every candidate is evaluated through the product
------------------------------------------------
``Product.run`` is one ``mrcosim.run`` of the candidate on the native FMUs
(the paper scenario's road, car and damper; Jacobi at 1 ms; engine
"container", whose numbers are the master's bit for bit): the KPIs a user
gets from ``mrcosim run``. Measured on this 2-core machine, one 60 s tuning
record of road seed 1 with the tuned fuzzy set (idle machine, two runs each):
0.72-0.75 s through the product (container engine), 1.2-1.4 s through the
master with the native FMUs, 1.9-2.1 s through the hand-written pure-Python
loop this tool used to evaluate with (now tools/pure_loop.py): the product
is 2.6 times faster than the private
loop, so the loop retired from the tuning (issue 9, part 4). It stays for
what no FMU models, in ``gaps`` only (marked [pure loop] in its output): a
road scaled by a factor that is no ISO class, and ideal force laws in place
of the damper; and as the benchmark's pure-Python yardstick (tools/bench.py).
The search is the product's too (``mrcosim.sweep.tune.grid_then_nelder_mead``,
which ``mrcosim tune`` runs on the sweep engine).

TUNING (method, also in models/controller-*.toml provenance)
------------------------------------------------------------
Seed: road seed ``TUNING_SEED`` = 1 only, a ``TUNING_STOP_TIME`` = 60 s record
of it (class C, 50 km/h, 1 s warm-up excluded from the KPIs, tanh damper
reading A, 1 ms controller period). Why 60 s and not the paper's 10 s: on a
10 s record the objective of one road scatters by about 0.02 from road to road
(measured: std of J over 20 seeds), as much as the effects being tuned; the
first tuning on 10 s of seed 1 reached J 0.969 there but 1.000 +- 0.019 on
seeds 2..21. A longer record of the SAME road is still one seed, disjoint from
the evaluation seeds, and its J follows the evaluation mean more closely.
Objective J: the Wk-weighted RMS body acceleration (ISO 2631-1, the comfort
measure the paper names in its section 4.3) relative to passive (0 A, same
road), plus 10*(relative excess) for each of RMS suspension deflection and RMS
tyre deflection above passive (the paper's controllers reduce all three; a
controller that buys comfort with a larger deflection or tyre load is not what
it claims). J < 1 beats passive. Search: a deterministic grid (``GRID``) over the
fuzzy quantisation factors k_velocity, k_acceleration and output_gain in the
reading chosen by ``signs`` (``FUZZY_READING``), then a Nelder-Mead polish
(scipy.optimize.minimize, fixed start, ``NM_OPTIONS`` budget) on their logs;
for the improved controller, with the fuzzy set fixed (the output gain is not
re-tuned: Kc multiplies it, so scaling the Kc range is the same freedom), a
grid over (kc_min, kc_max, the two Kc quantisation factors) and
a Nelder-Mead polish on (kc_min, kc_max - kc_min, log factors). Deterministic:
no random numbers besides the road seed. Runtime: see docs/paper-reproduction.md.
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "src") not in sys.path:
    sys.path.insert(0, str(ROOT / "src"))
if str(ROOT / "tools") not in sys.path:
    sys.path.insert(0, str(ROOT / "tools"))

from pure_loop import PERIOD, STOP_TIME, TUNING_SEED, WARMUP, Loop  # noqa: E402  (gaps: what no FMU models)

from mrcosim import metrics  # noqa: E402
from mrcosim.physics.params import load_parameter_set  # noqa: E402
from mrcosim.sweep.tune import grid_then_nelder_mead  # noqa: E402

# TUNING_SEED = 1 (pure_loop): the one road seed the factors are tuned on.
EVALUATION_SEEDS = tuple(range(2, 22))
"""Seeds the tuned factors are reported on (never the tuning seed); paper-table4 runs 2..6."""

# STOP_TIME = 10 s (the paper's run length), WARMUP = 1 s, PERIOD = 1 ms (the controller's sampling
# period and the scenarios' step): pure_loop, shared with the gap study's loop.
TUNING_STOP_TIME = 60.0   # s, length of the tuning record of TUNING_SEED (see TUNING in the docstring)


# ------------------------------------------------------------------ evaluation through the product

RECORD = ("Vehicle.body_acceleration", "Vehicle.suspension_deflection", "Vehicle.tyre_deflection",
          "Controller.current")


class Product:
    """KPIs of one controller on one road, through the product: ``mrcosim.run`` of the paper scenario's
    system (class C road of the seed at 50 km/h, the quarter car, the tanh damper reading A, the
    controller's parameters as the one case) on the native FMUs, Jacobi at the controller period,
    engine "container" (the master's numbers at about a third of its cost per step, docs/convergence.md
    section 8).

    ``run(controller, seed, stop_time=...)`` has the interface of the pure loop's (tools/pure_loop.py)
    so that the studies below take either; the KPIs are ``mrcosim.metrics.kpis`` of the run, as
    ``mrcosim run`` reports them, plus the mean current after the warm-up."""

    def __init__(self, fmu_dir=None, engine: str = "container"):
        from mrcosim.build import all_specs, build_all, kind_dir
        self.fmu_dir = Path(fmu_dir) if fmu_dir else kind_dir("native")
        if not all((self.fmu_dir / f"{n}.fmu").is_file() for n in all_specs()):
            build_all(self.fmu_dir, kind="native")
        self.engine = engine
        self.runs = 0
        self.wall_time = 0.0

    def scenario(self, controller: dict | None, seed: int, stop_time: float, period: float = PERIOD) -> dict:
        """The scenario of one evaluation, as data (what ``mrcosim run`` would read from a TOML file)."""
        return {
            "scenario": {"name": "tune-controllers", "system": "quarter-car",
                         "description": "one candidate of tools/tune_controllers.py on one road"},
            "experiment": {"stop_time": stop_time, "step": period, "output_interval": period,
                           "warmup": WARMUP, "seeds": [seed], "engine": self.engine},
            "components": {"Road": {"parameter_set": "road-iso8608-class-c"},
                           "Vehicle": {"parameter_set": "vehicle-quarter-car-meng-zhou-2019"},
                           "Damper": {"parameter_set": "damper-tanh-reading-a"}},
            "cases": [{"name": "candidate",
                       "components": {"Controller": {"parameters": dict(controller or {"variant": "passive"})}}}],
            "record": list(RECORD)}

    def run(self, controller: dict | None = None, seed: int = TUNING_SEED, *, stop_time: float = STOP_TIME,
            period: float = PERIOD) -> dict[str, float]:
        from mrcosim.master.run import run
        start = time.perf_counter()
        result = run(self.scenario(controller, seed, stop_time, period), fmu_dir=self.fmu_dir)
        self.wall_time += time.perf_counter() - start
        self.runs += 1
        r = result.runs[0]
        if not r.complete or not r.kpis:
            raise RuntimeError(f"controller {controller} on road seed {seed}: {r.error or 'no KPIs'}")
        k = dict(r.kpis)
        keep = r.columns["time"] >= WARMUP
        k["mean_current"] = float(np.mean(r.columns["Controller.current"][keep]))
        return k


# ------------------------------------------------------------------ objective

KEYS = ("rms_body_acceleration_wk", "rms_body_acceleration", "rms_suspension_deflection", "rms_tyre_deflection")
PENALTY = 10.0


def objective(k: dict, passive: dict) -> float:
    """Wk RMS body acceleration relative to passive, plus 10*(relative excess) of deflection and tyre."""
    j = k["rms_body_acceleration_wk"] / passive["rms_body_acceleration_wk"]
    for key in ("rms_suspension_deflection", "rms_tyre_deflection"):
        j += PENALTY * max(0.0, k[key] / passive[key] - 1.0)
    return j


def fmt(k: dict) -> str:
    return (f"Wk {k['rms_body_acceleration_wk']:.4f}  acc {k['rms_body_acceleration']:.4f} m/s2  "
            f"defl {1e3 * k['rms_suspension_deflection']:.3f}  tyre {1e3 * k['rms_tyre_deflection']:.3f} mm  "
            f"mean I {1e3 * k.get('mean_current', float('nan')):.1f} mA")


class Counter:
    """Objective on the tuning seed, with an evaluation count and a cache (the search is deterministic)."""

    def __init__(self, loop: "Product", seed: int = TUNING_SEED, stop_time: float = TUNING_STOP_TIME):
        self.loop, self.seed, self.stop_time = loop, seed, stop_time
        self.passive = loop.run(None, seed, stop_time=stop_time)
        self.calls = 0
        self._cache: dict = {}

    def kpis(self, params: dict) -> dict:
        key = tuple(sorted(params.items()))
        if key not in self._cache:
            self.calls += 1
            self._cache[key] = self.loop.run(params, self.seed, stop_time=self.stop_time)
        return self._cache[key]

    def __call__(self, params: dict) -> float:
        return objective(self.kpis(params), self.passive)


# ------------------------------------------------------------------ 1. sign conventions

# (sign of the velocity factor, sign of the acceleration factor). A negative quantisation
# factor mirrors its input (control.py docstring): "velocity mirrored" reads the paper's
# relative velocity as zu_d - zs_d, "acceleration mirrored" reads zs_dd as down-positive.
READINGS = {"printed": (1, 1), "velocity mirrored": (-1, 1), "acceleration mirrored": (1, -1),
            "both mirrored": (-1, -1)}
DEFAULT_MAGNITUDES = {"k_velocity": 2.0, "k_acceleration": 0.4, "output_gain": 1.0}
SIGN_GRID = {"k_velocity": (1.0, 4.0, 16.0, 64.0), "k_acceleration": (0.4, 1.6, 6.4),
             "output_gain": (0.03, 0.06, 0.12, 0.25), "rule_pb_pb": ("H", "S")}


def fuzzy_params(kv, ka, gain, reading=(1, 1), rule_pb_pb="H") -> dict:
    sv, sa = reading
    return {"variant": "fuzzy", "fuzzy.k_velocity": sv * kv, "fuzzy.k_acceleration": sa * ka,
            "fuzzy.output_gain": gain, "fuzzy.rule_pb_pb": rule_pb_pb}


def improved_params(main: dict, kc_kv, kc_ka, kc_min, kc_max, kc_reading=(1, 1)) -> dict:
    p = dict(main, variant="improved_fuzzy")
    p.update({"improved_fuzzy.k_velocity": kc_reading[0] * kc_kv,
              "improved_fuzzy.k_acceleration": kc_reading[1] * kc_ka,
              "improved_fuzzy.kc_min": kc_min, "improved_fuzzy.kc_max": kc_max})
    return p


def sign_study(f: Counter, log=print) -> dict:
    """Each reading at the default factor magnitudes and at its own best point of SIGN_GRID."""
    log(f"\n== 1. sign conventions (seed {f.seed}, {f.stop_time:g} s; objective = Wk/Wk_passive + penalties; passive: "
        f"{fmt(f.passive)})")
    out = {}
    d = DEFAULT_MAGNITUDES
    for name, reading in READINGS.items():
        row = {}
        p = fuzzy_params(d["k_velocity"], d["k_acceleration"], d["output_gain"], reading)
        row["fuzzy_default"] = (f(p), f.kpis(p))
        q = improved_params(p, d["k_velocity"], d["k_acceleration"], 0.0, 2.0, reading)
        row["improved_default"] = (f(q), f.kpis(q))
        best = min((fuzzy_params(kv, ka, g, reading, rule)
                    for kv, ka, g, rule in itertools.product(*SIGN_GRID.values())), key=f)
        row["fuzzy_best"] = (f(best), f.kpis(best), best)
        mags = (abs(best["fuzzy.k_velocity"]), abs(best["fuzzy.k_acceleration"]))
        for kc_name, kc_reading in (("improved_best_same_reading", reading), ("improved_best_kc_printed", (1, 1))):
            q = improved_params(best, *mags, 0.0, 2.0, kc_reading)
            row[kc_name] = (f(q), f.kpis(q))
        out[name] = row
        log(f"-- {name} (velocity factor sign {reading[0]:+d}, acceleration factor sign {reading[1]:+d})")
        for key, value in row.items():
            extra = ""
            if key == "fuzzy_best":
                extra = (f"   [k_velocity {value[2]['fuzzy.k_velocity']:g} s/m, k_acceleration "
                         f"{value[2]['fuzzy.k_acceleration']:g} s2/m, gain {value[2]['fuzzy.output_gain']:g}, "
                         f"'L' = {value[2]['fuzzy.rule_pb_pb']}]")
            log(f"   {key:28s} J {value[0]:.4f}  {fmt(value[1])}{extra}")
    log(f"   ({f.calls} runs so far)")
    return out


# ------------------------------------------------------------------ 2. tuning

FUZZY_READING = READINGS["velocity mirrored"]
"""Table 2's reading, chosen from the sign study (the only reading family where fuzzy beats passive)."""
KC_READING = READINGS["printed"]
"""Table 3's reading, chosen from the sign study (Kc large where zs_dd*(zs_d - zu_d) > 0)."""

GRID = {
    "fuzzy": {"k_velocity": (2.0, 8.0, 32.0, 128.0), "k_acceleration": (0.8, 3.2, 12.8),
              "output_gain": (0.03, 0.06, 0.12, 0.25), "rule_pb_pb": ("H", "S")},
    "improved_fuzzy": {"kc_min": (0.0, 0.5), "kc_max": (1.5, 2.5, 4.0),
                       "kc_k_velocity": (2.0, 8.0, 32.0, 128.0), "kc_k_acceleration": (0.8, 3.2, 12.8)},
}
NM_OPTIONS = {"maxfev": 60, "xatol": 1e-3, "fatol": 1e-5}


def _log_bounds(grid: dict, n: int) -> list[tuple[float, float]]:
    """Nelder-Mead bounds on the log of the first n grid parameters: [min/2, max] of each grid.

    Why bounded: beyond the grid's largest quantisation factor the input is saturated almost
    always (full scale below 8 mm/s or 0.08 m/s2) and the objective is flat, so an unbounded
    search drifts to meaningless factors (it reached k_velocity = 1300 s/m) for a change of
    J below 0.004."""
    return [(math.log(min(v) / 2), math.log(max(v))) for v in list(grid.values())[:n]]


def _search(f: Counter, cands: list[dict], encode, decode, bounds, log, label: str):
    """The product's search (mrcosim.sweep.tune.grid_then_nelder_mead; ``mrcosim tune`` runs it too),
    each candidate one run through the product (``Product``)."""
    res = grid_then_nelder_mead(lambda batch: [f(c) for c in batch], cands, encode, decode, bounds,
                                dict(NM_OPTIONS))
    log(f"   {label} grid ({len(cands)} points): best J {res.grid_value:.5f}; Nelder-Mead: {res.nm_evaluations} "
        f"evaluations, J {res.value:.5f}")
    return res


def tune(f: Counter, log=print) -> dict:
    log(f"\n== 2. tuning on seed {f.seed} ({f.stop_time:g} s record)")
    t0 = time.perf_counter()
    g = GRID["fuzzy"]
    cands = [fuzzy_params(kv, ka, gn, FUZZY_READING, rule) for kv, ka, gn, rule in itertools.product(*g.values())]

    def fz_encode(c):
        return np.log([abs(c["fuzzy.k_velocity"]), abs(c["fuzzy.k_acceleration"]), c["fuzzy.output_gain"]])

    def fz_decode(x, best):
        kv, ka, gn = np.exp(x)
        return fuzzy_params(round(kv, 4), round(ka, 4), round(gn, 5), FUZZY_READING, best["fuzzy.rule_pb_pb"])
    res = _search(f, cands, fz_encode, fz_decode, _log_bounds(g, 3), log, "fuzzy, log factors")
    best = res.grid_best
    rule = best["fuzzy.rule_pb_pb"]
    log(f"   fuzzy grid best at k_velocity {best['fuzzy.k_velocity']:g}, k_acceleration "
        f"{best['fuzzy.k_acceleration']:g}, gain {best['fuzzy.output_gain']:g}, 'L' read as {rule}")
    fuzzy = res.best
    other = "S" if rule == "H" else "H"
    alt = dict(fuzzy, **{"fuzzy.rule_pb_pb": other})
    log(f"   fuzzy tuned: J {f(fuzzy):.5f}  {fmt(f.kpis(fuzzy))}")
    log(f"   same with Table 2's 'L' read as {other}: J {f(alt):.5f}  {fmt(f.kpis(alt))}")

    g = GRID["improved_fuzzy"]
    cands = [improved_params(fuzzy, kv, ka, lo, hi, KC_READING)
             for lo, hi, kv, ka in itertools.product(*g.values()) if hi > lo]

    def make_improved(x, _best=None):
        lo, width, lkv, lka = x
        lo, hi = round(max(lo, 0.0), 4), round(max(lo, 0.0) + abs(width), 4)
        return improved_params(fuzzy, round(math.exp(lkv), 4), round(math.exp(lka), 4), lo, hi, KC_READING)

    def im_encode(c):
        return [c["improved_fuzzy.kc_min"], c["improved_fuzzy.kc_max"] - c["improved_fuzzy.kc_min"],
                math.log(abs(c["improved_fuzzy.k_velocity"])), math.log(abs(c["improved_fuzzy.k_acceleration"]))]

    bounds = [(0.0, max(g["kc_min"])), (0.05, 2 * max(g["kc_max"]))] + _log_bounds(
        {"kv": g["kc_k_velocity"], "ka": g["kc_k_acceleration"]}, 2)
    res = _search(f, cands, im_encode, make_improved, bounds, log, "improved, Kc range and factors")
    best = res.grid_best
    log(f"   improved grid best at kc [{best['improved_fuzzy.kc_min']:g}, {best['improved_fuzzy.kc_max']:g}], "
        f"Kc factors {best['improved_fuzzy.k_velocity']:g} s/m, {best['improved_fuzzy.k_acceleration']:g} s2/m")
    improved = res.best
    log(f"   improved tuned: J {f(improved):.5f}  {fmt(f.kpis(improved))}")
    log(f"   tuning: {f.calls} distinct runs in {time.perf_counter() - t0:.0f} s")
    return {"fuzzy": fuzzy, "improved_fuzzy": improved}


# ------------------------------------------------------------------ 3. evaluation on other seeds

def classic_cases() -> dict:
    return {v: {"variant": v} for v in ("skyhook_onoff", "skyhook_continuous", "groundhook", "hybrid", "add",
                                        "sh_add")}


def stats(values) -> tuple[float, float]:
    a = np.asarray(values, float)
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def evaluate(loop: "Product", cases: dict, seeds=EVALUATION_SEEDS, log=print, label="") -> dict:
    excluded = "tuning seed excluded" if TUNING_SEED not in seeds else "INCLUDES the tuning seed"
    log(f"\n== 3. evaluation{label} on seeds {seeds[0]}..{seeds[-1]} ({len(seeds)} roads, {excluded}): "
        f"mean ± std over seeds; reductions vs passive per road, then averaged")
    passive = {s: loop.run(None, s) for s in seeds}
    out = {}
    all_runs = {}
    for name, params in {"passive": None, **cases}.items():
        runs = {s: (passive[s] if params is None else loop.run(params, s)) for s in seeds}
        all_runs[name] = runs
        row = {k: stats([r[k] for r in runs.values()]) for k in KEYS + ("mean_current",)}
        js = [objective(runs[s], passive[s]) for s in seeds]
        row["J"] = stats(js)
        row["beats_passive_J"] = sum(j < 1.0 for j in js)
        row["beats_passive_all_three"] = sum(all(runs[s][k] < passive[s][k] for k in
                                                 ("rms_body_acceleration_wk", "rms_suspension_deflection",
                                                  "rms_tyre_deflection")) for s in seeds)
        row["reduction_wk"] = stats([1 - runs[s]["rms_body_acceleration_wk"] / passive[s]["rms_body_acceleration_wk"]
                                     for s in seeds])
        row["reduction_acc"] = stats([1 - runs[s]["rms_body_acceleration"] / passive[s]["rms_body_acceleration"]
                                      for s in seeds])
        out[name] = row
        m = lambda k, scale=1.0, d=4: f"{scale * row[k][0]:.{d}f} ± {scale * row[k][1]:.{d}f}"
        log(f"   {name:26s} Wk {m('rms_body_acceleration_wk')}  acc {m('rms_body_acceleration')}  "
            f"defl {m('rms_suspension_deflection', 1e3, 2)}  tyre {m('rms_tyre_deflection', 1e3, 2)} mm  "
            f"J {m('J', 1, 3)}  J<1 on {row['beats_passive_J']}/{len(seeds)}, all three better on "
            f"{row['beats_passive_all_three']}/{len(seeds)}; reduction Wk {m('reduction_wk', 100, 1)} %, "
            f"unweighted {m('reduction_acc', 100, 1)} %")
    pair = ("fuzzy tuned", "improved fuzzy tuned")
    if all(p in all_runs for p in pair) and len(seeds) > 1:
        d = [all_runs[pair[1]][s]["rms_body_acceleration_wk"] / all_runs[pair[0]][s]["rms_body_acceleration_wk"] - 1
             for s in seeds]
        out["improved_vs_fuzzy_wk"] = stats(d)
        log(f"   improved vs fuzzy (tuned), paired per road: Wk {100 * stats(d)[0]:+.2f} ± {100 * stats(d)[1]:.2f} %, "
            f"improved lower on {sum(x < 0 for x in d)}/{len(seeds)} roads")
    return out


# ------------------------------------------------------------------ 4. gap measurements

class LinearQuarterCar:
    """Stationary covariance analysis of the linear quarter car on the filtered-noise road.

    State [zs, vs, zu, vu, zr] (m, m/s, m, m/s, m), input u = suspension force (N) acting like
    the damper force (ms*zs_dd = -ks*(zs - zu) - u), road zr_d = -2*pi*n00*v*zr + 2*pi*n0*
    sqrt(Gq*v)*w with w of unit ONE-SIDED intensity (E[w(t)w(t+r)] = delta(r)/2, REFERENCE 4).
    The ISO 2631-1 Wk filter (metrics._sections, cascaded second-order sections) is appended
    for the weighted acceleration.
    """

    def __init__(self, gq=256e-6, speed=50 / 3.6, n0=0.1, n00=0.011):
        from scipy import signal
        p = Loop().car
        ms, mu, ks, kt = p.ms, p.mu, p.ks, p.kt
        a = 2 * math.pi * n00 * speed
        b = 2 * math.pi * n0 * math.sqrt(gq * speed)
        self.A = np.array([[0, 1, 0, 0, 0], [-ks / ms, 0, ks / ms, 0, 0], [0, 0, 0, 1, 0],
                           [ks / mu, 0, -(ks + kt) / mu, 0, kt / mu], [0, 0, 0, 0, -a]], float)
        self.B = np.array([[0], [-1 / ms], [0], [1 / mu], [0]], float)
        self.G = np.array([[0], [0], [0], [0], [b]], float)
        self.C_acc = np.array([[-ks / ms, 0, ks / ms, 0, 0]])
        self.D_acc = np.array([[-1 / ms]])
        self.C_defl = np.array([[1.0, 0, -1, 0, 0]])
        self.C_tyre = np.array([[0, 0, 1.0, 0, -1]])
        aw = np.zeros((0, 0)); bw = np.zeros((0, 1)); cw = np.zeros((1, 0)); dw = np.ones((1, 1))
        for num, den in metrics._sections("Wk"):
            a2, b2, c2, d2 = signal.tf2ss(num, den)
            n1, n2 = aw.shape[0], a2.shape[0]
            aw, bw, cw, dw = (np.block([[aw, np.zeros((n1, n2))], [b2 @ cw, a2]]), np.vstack([bw, b2 @ dw]),
                              np.hstack([d2 @ cw, c2]), d2 @ dw)
        self.Aw, self.Bw, self.Cw, self.Dw = aw, bw, cw, dw
        n, nw = 5, aw.shape[0]
        # augmented plant [x; xw]: the Wk filter is driven by the body acceleration
        self.Ab = np.block([[self.A, np.zeros((n, nw))], [bw @ self.C_acc, aw]])
        self.Bb = np.vstack([self.B, bw @ self.D_acc])
        self.Gb = np.vstack([self.G, np.zeros((nw, 1))])
        z = np.zeros((1, nw))
        self.Cb = {"acc": np.hstack([self.C_acc, z]), "defl": np.hstack([self.C_defl, z]),
                   "tyre": np.hstack([self.C_tyre, z]), "wk": np.hstack([dw @ self.C_acc, cw])}
        self.Db = {"acc": self.D_acc, "defl": np.zeros((1, 1)), "tyre": np.zeros((1, 1)), "wk": dw @ self.D_acc}

    def rms(self, K) -> dict:
        """RMS of acc, wk (m/s2), defl, tyre (m) under u = -K [x; xw] (K 1x5 or 1x(5+nw))."""
        from scipy import linalg
        K = np.atleast_2d(np.asarray(K, float))
        if K.shape[1] == 5:
            K = np.hstack([K, np.zeros((1, self.Aw.shape[0]))])
        acl = self.Ab - self.Bb @ K
        if np.max(np.linalg.eigvals(acl).real) >= 0:
            raise ValueError("closed loop unstable")
        P = linalg.solve_continuous_lyapunov(acl, -0.5 * self.Gb @ self.Gb.T)
        out = {}
        for key, C in self.Cb.items():
            Ce = C - self.Db[key] @ K
            out[key] = math.sqrt(max(float((Ce @ P @ Ce.T).item()), 0.0))
        return out

    def passive(self, c: float) -> dict:
        """Linear damper F = c*(vs - vu), c in N*s/m."""
        return self.rms(-np.array([[0.0, c, 0.0, -c, 0.0]]))

    def active_skyhook(self, c: float, c_sky: float) -> dict:
        """Ideal active force F = c*(vs - vu) + c_sky*vs (N)."""
        return self.rms(-np.array([[0.0, c + c_sky, 0.0, -c, 0.0]]))

    def lqr(self, q_defl: float, q_tyre: float, weighted: bool, eps: float = 1e-4) -> dict:
        """Optimal full-state (incl. road height) controller of E[a^2 + q_defl*d^2 + q_tyre*t^2].

        a is the Wk-weighted acceleration if ``weighted`` (plus eps times the unweighted one,
        which keeps the control weight R > 0), else the unweighted body acceleration. By the
        linear-quadratic-Gaussian theorem no causal controller of any kind (active, semi-active,
        nonlinear) reaches a lower value of this cost on this linear plant and Gaussian road.
        """
        from scipy import linalg
        ca = self.Cb["wk" if weighted else "acc"]
        da = self.Db["wk" if weighted else "acc"]
        Q = ca.T @ ca + q_defl * self.Cb["defl"].T @ self.Cb["defl"] + q_tyre * self.Cb["tyre"].T @ self.Cb["tyre"]
        R = da.T @ da
        N = ca.T @ da
        if weighted:
            c2, d2 = self.Cb["acc"], self.Db["acc"]
            Q, R, N = Q + eps * c2.T @ c2, R + eps * d2.T @ d2, N + eps * c2.T @ d2
        P = linalg.solve_continuous_are(self.Ab, self.Bb, Q, R, s=N)
        K = np.linalg.solve(R, self.Bb.T @ P + N.T)
        out = self.rms(K)
        a = out["wk" if weighted else "acc"]
        out["cost"] = a * a + (eps * out["acc"] ** 2 if weighted else 0.0) + q_defl * out["defl"] ** 2 + \
            q_tyre * out["tyre"] ** 2
        return out


def gaps(product: "Product", pure: Loop, tuned: dict, seeds=EVALUATION_SEEDS[:5], log=print) -> dict:
    """The measurements behind docs/paper-reproduction.md section 7. Through the product, except what
    no FMU models: a road scaled by a factor that is no ISO class (a) and the ideal force laws of (b),
    which run on the pure loop (tools/pure_loop.py; within 1e-3 % of the reference, tools/bench.py)."""
    res: dict = {}
    lin = LinearQuarterCar()
    log(f"\n== 4. gap measurements (simulations on seeds {seeds[0]}..{seeds[-1]}; linear analysis: stationary "
        f"covariance, ensemble values; [pure loop] marks the rows no FMU can run)")

    def over_seeds(params=None, **kw):
        kw = {k: v for k, v in kw.items() if v is not None}   # a road scale or a force law: no FMU has it
        runs = [pure.run(params, s, **kw) if kw else product.run(params, s) for s in seeds]
        return {k: stats([r[k] for r in runs]) for k in KEYS}

    def line(label, row):
        log(f"   {label:44s} Wk {row['rms_body_acceleration_wk'][0]:.4f} ± {row['rms_body_acceleration_wk'][1]:.4f}  "
            f"acc {row['rms_body_acceleration'][0]:.4f} ± {row['rms_body_acceleration'][1]:.4f}  "
            f"defl {1e3 * row['rms_suspension_deflection'][0]:.2f} ± {1e3 * row['rms_suspension_deflection'][1]:.2f}  "
            f"tyre {1e3 * row['rms_tyre_deflection'][0]:.2f} ± {1e3 * row['rms_tyre_deflection'][1]:.2f} mm")

    # (a) noise scaling
    log("-- (a) road noise scaling, passive 0 A (paper: Wk? 1.0837 m/s2, defl 10.0 mm, tyre 4.2 mm) [pure loop]")
    res["noise"] = {}
    for label, scale in (("correct one-sided N(0, 1/(2 dt))", 1.0), ("N(0, 1/dt) error (x sqrt 2)", math.sqrt(2)),
                         ("n0 gain dropped (x10)", 10.0)):
        row = over_seeds(None, road_scale=scale)
        res["noise"][label] = row
        line(label, row)
    log("   tuned controllers on the scaled roads (quantisation factors divided by the scale, so they see the "
        "same normalised inputs): reductions vs passive on the same scaled road")
    res["noise_reductions"] = {}
    for scale in (1.0, math.sqrt(2), 10.0):
        for name in ("fuzzy", "improved_fuzzy"):
            params = {k: (v / scale if k.endswith(("k_velocity", "k_acceleration")) else v)
                      for k, v in tuned[name].items()}
            red = {k: stats([1 - pure.run(params, s, road_scale=scale)[k] / pure.run(None, s, road_scale=scale)[k]
                             for s in seeds]) for k in ("rms_body_acceleration_wk", "rms_body_acceleration")}
            res["noise_reductions"][f"x{scale:.4g} {name}"] = red
            log(f"     x{scale:.3g} {name:15s} Wk reduction {100 * red['rms_body_acceleration_wk'][0]:.1f} ± "
                f"{100 * red['rms_body_acceleration_wk'][1]:.1f} %, unweighted "
                f"{100 * red['rms_body_acceleration'][0]:.1f} ± {100 * red['rms_body_acceleration'][1]:.1f} %")
    # (c) weighting
    p = res["noise"]["correct one-sided N(0, 1/(2 dt))"]
    log(f"-- (c) Wk weighting: passive Wk/unweighted = {p['rms_body_acceleration_wk'][0] / p['rms_body_acceleration'][0]:.3f};"
        f" paper passive 1.0837 vs ours Wk {p['rms_body_acceleration_wk'][0]:.3f}, unweighted "
        f"{p['rms_body_acceleration'][0]:.3f}")
    # (d) constant current and linear damping sweep
    log("-- (d) constant current (the 0 A damper is the softest setting) and linear damper c (covariance)")
    res["constant_current"] = {}
    for i in (0.0, 0.005, 0.01, 0.02, 0.05, 0.1, 0.3):
        row = over_seeds({"variant": "passive", "passive.current": i})
        res["constant_current"][i] = row
        line(f"constant {i:g} A", row)
    res["linear_c"] = {}
    for c in (1000, 1500, 1700, 1850, 2000, 2500, 3000, 4000, 6000, 10000, 28000):
        r = lin.passive(c)
        res["linear_c"][c] = r
        log(f"   linear c = {c:5d} N*s/m: Wk {r['wk']:.4f}  acc {r['acc']:.4f}  defl {1e3 * r['defl']:.2f}  "
            f"tyre {1e3 * r['tyre']:.2f} mm")
    from scipy.optimize import minimize_scalar
    for key in ("wk", "acc"):
        o = minimize_scalar(lambda lc: lin.passive(math.exp(lc))[key], bounds=(math.log(300), math.log(3e4)),
                            method="bounded")
        c = math.exp(o.x)
        res[f"linear_optimum_{key}"] = (c, lin.passive(c))
        log(f"   best linear passive for {key}: c = {c:.0f} N*s/m, {key} {o.fun:.4f} "
            f"({100 * (1 - o.fun / lin.passive(1700)[key]):.1f} % below c = 1700)")
    # (b) semi-active limits
    log("-- (b) what a dissipative damper can buy vs an active force (simulations)")
    res["devices"] = {}

    def clipped_skyhook(c_sky):
        def law(f0, zs_d, zu_d, x, v):
            target = c_sky * zs_d
            # ideal semi-active device: any dissipative force at least as large as the 0 A force
            return target if target * v > 0.0 and abs(target) > abs(f0) and target * f0 >= 0.0 else f0
        return law

    def active_skyhook(c_sky):
        return lambda f0, zs_d, zu_d, x, v: f0 + c_sky * zs_d

    devices = {"MR damper, continuous skyhook c_sky 4000 (default)": ({"variant": "skyhook_continuous"}, None),
               "MR damper, continuous skyhook c_sky 6000": ({"variant": "skyhook_continuous",
                                                            "skyhook.c_sky": 6000.0}, None),
               "MR damper, tuned fuzzy": (tuned["fuzzy"], None),
               "MR damper, tuned improved fuzzy": (tuned["improved_fuzzy"], None),
               "ideal semi-active (no upper force limit), skyhook 6000": (None, clipped_skyhook(6000.0)),
               "ideal active skyhook 4000 + 0 A damper": (None, active_skyhook(4000.0)),
               "ideal active skyhook 8000 + 0 A damper": (None, active_skyhook(8000.0))}
    for label, (params, law) in devices.items():
        row = over_seeds(params, force_law=law)
        res["devices"][label] = row
        line(label + (" [pure loop]" if law is not None else ""), row)
    log("-- (b) bounds for ANY causal controller (linear-quadratic-Gaussian optimum, full state incl. road height;"
        " ratios to the linear passive c = 1700 N*s/m)")
    # For every weight q, any controller satisfies E[a^2] >= J*(q) - q_d*E[d^2] - q_t*E[t^2], so one
    # that keeps d <= d_max and t <= t_max needs a^2 >= max_q (J*(q) - q_d*d_max^2 - q_t*t_max^2):
    # a LOWER bound on the RMS acceleration; the best LQ design on the grid meeting both limits
    # is an attained UPPER bound. A (d, t) pair below the frontier makes the lower bound grow
    # without limit as q grows: no controller reaches it at any acceleration.
    base = lin.passive(1700.0)
    res["lqr"] = {"passive_linear_1700": base}
    qs = np.logspace(1, 11, 41)
    targets = {"defl and tyre <= passive": (1.0, 1.0)}
    targets.update({f"paper {k} (defl {v[1]:.2f}, tyre {v[2]:.2f} x passive)": (v[1], v[2])
                    for k, v in PAPER_RATIOS.items()})
    for weighted, key in ((False, "acc"), (True, "wk")):
        pts = []
        for q1, q2 in itertools.product(qs, qs):
            try:
                pts.append((q1, q2, lin.lqr(q1, q2, weighted)))
            except (ValueError, np.linalg.LinAlgError):
                continue
        for name, (rd, rt) in targets.items():
            d_max, t_max = rd * base["defl"], rt * base["tyre"]
            # weighted: the cost also holds eps*acc^2 (eps 1e-4), which only makes the bound looser
            lb2, q_at = max(((r["cost"] - q1 * d_max ** 2 - q2 * t_max ** 2), (q1, q2)) for q1, q2, r in pts)
            lb = math.sqrt(max(lb2, 0.0))
            feas = [r for _, _, r in pts if r["defl"] <= d_max and r["tyre"] <= t_max]
            ub = min(feas, key=lambda r: r[key]) if feas else None
            res["lqr"][f"{key}: {name}"] = {"lower_bound": lb, "q": q_at, "best_design": ub}
            log(f"   {key:3s} {name:44s} lower bound {lb / base[key]:9.3f} x passive (at q_d {q_at[0]:.0e}, "
                f"q_t {q_at[1]:.0e})" + (f"; best LQ design {ub[key] / base[key]:.3f} x passive (defl "
                                         f"{ub['defl'] / base['defl']:.2f}, tyre {ub['tyre'] / base['tyre']:.2f})"
                                         if ub else "; no LQ design on the grid meets the limits"))
    # (defl, tyre) frontier ignoring comfort
    log("   (deflection, tyre) frontier with comfort nearly ignored (acc weight 1, q_tyre 1e12):")
    res["frontier"] = []
    for ratio in np.logspace(-2, 2, 9):
        r = lin.lqr(ratio * 1e12, 1e12, False)
        res["frontier"].append((r["defl"] / base["defl"], r["tyre"] / base["tyre"]))
        log(f"     defl {r['defl'] / base['defl']:.3f} x passive -> tyre >= {r['tyre'] / base['tyre']:.3f} x passive")
    return res


PAPER = {"passive": (1.0837, 0.0100, 0.0042), "fuzzy": (0.5458, 0.0041, 0.0026),
         "improved_fuzzy": (0.4044, 0.0036, 0.0020)}
"""Paper Table 4: RMS body acceleration (m/s2), suspension deflection (m), tyre displacement (m)."""
PAPER_RATIOS = {k: tuple(v / b for v, b in zip(PAPER[k], PAPER["passive"])) for k in ("fuzzy", "improved_fuzzy")}


# ------------------------------------------------------------------ main

def toml_lines(params: dict) -> str:
    units = load_parameter_set("controller-defaults").units
    lines = []
    for k, v in params.items():
        if k == "variant":
            continue
        lines.append(f'"{k}" = {{ value = {json.dumps(v)}, unit = "{units[k]}" }}')
    return "\n".join(lines)


def load_tuned() -> dict:
    """The tuned sets shipped in models/ (what the scenarios use)."""
    out = {}
    for name in ("fuzzy", "improved_fuzzy"):
        pset = load_parameter_set(f"controller-{name.replace('_', '-')}-tuned")
        out[name] = dict(pset.values, variant=pset.variant)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("command", choices=("signs", "tune", "evaluate", "gaps", "all"))
    ap.add_argument("--json", type=Path, help="write the results as JSON here")
    ap.add_argument("--fmu-dir", type=Path, help="native FMUs (default build/fmus/native, built when missing)")
    ap.add_argument("--engine", choices=("container", "master"), default="container",
                    help="the co-simulation engine of every evaluation (default container: the same numbers)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    product = Product(args.fmu_dir, args.engine)
    results: dict = {}
    f = Counter(product)
    if args.command in ("signs", "all"):
        results["signs"] = sign_study(f)
    tuned = None
    if args.command in ("tune", "all"):
        tuned = tune(f)
        results["tuned"] = tuned
        for name, params in tuned.items():
            print(f"\n[{name}] -> models/controller-{name.replace('_', '-')}-tuned.toml [parameters]:\n"
                  + toml_lines(params))
    if args.command in ("evaluate", "gaps", "all"):
        shipped = load_tuned()
        if tuned is not None and any(shipped[k] != {**shipped[k], **tuned[k]} for k in tuned):
            print("\nNOTE: the freshly tuned factors differ from the shipped models/controller-*-tuned.toml; "
                  "evaluating the shipped ones")
        cases = {"fuzzy (printed reading, default factors)": {"variant": "fuzzy"},
                 "improved (printed reading, defaults)": {"variant": "improved_fuzzy"},
                 "fuzzy tuned": shipped["fuzzy"], "improved fuzzy tuned": shipped["improved_fuzzy"],
                 "passive 0.3 A": {"variant": "passive", "passive.current": 0.3}, **classic_cases()}
        if args.command in ("evaluate", "all"):
            results["evaluate"] = evaluate(product, cases)
            results["evaluate_tuning_seed"] = evaluate(product, cases, seeds=(TUNING_SEED,),
                                                       label=" (tuning seed, for reference)")
        if args.command in ("gaps", "all"):
            results["gaps"] = gaps(product, Loop(), shipped)
    print(f"\n{product.runs} runs through the product ({product.engine} engine, native FMUs) in "
          f"{product.wall_time:.0f} s; total {time.perf_counter() - t0:.0f} s")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
