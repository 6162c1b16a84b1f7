#!/usr/bin/env python3
"""The quarter-car loop written by hand in one pure-Python function: a baseline, not the product.

``Loop`` integrates the closed loop of the paper scenario (class C road of a seed, 2-DOF car, tanh
MR damper, any controller of ``mrcosim.physics.control``) on the SAME physics objects the FMUs use
(``road.make_road``, the damper's ``coefficients(I)``, ``control.make_controller``,
``metrics.kpis``) with classical RK4 on scalars at a fixed sub-step ``h = period/substeps``
(default 1 ms / 4 = 0.25 ms); the controller is sampled every ``period`` with one sample of
computation delay and a zero-order hold (the current it computes at t_k is applied from t_k+1 on; at
t_0 the law at rest), and sees the body acceleration with the current applied at the sample, as in
``mrcosim.reference``. Stability: the stiffest rate is about 1700 1/s (0.3 A, c0 + alpha*beta =
75 kN*s/m on the wheel), h*lambda = 0.42, far inside RK4's limit 2.8. Its accuracy against the
monolithic reference is measured in tests/test_paper_reproduction.py and in the KPI column of
tools/bench.py (within 1e-3 %).

What uses it, and why it is not the product's co-simulation:

* tools/bench.py: the "hand-written pure-Python loop" row, the yardstick of the speed targets;
* tools/tune_controllers.py gaps: the measurements no FMU can make, on a road scaled by a factor
  that is no ISO class (the paper's noise-scaling errors: x sqrt 2, x 10) and with ideal force laws
  (an unbounded semi-active device, an active skyhook force) that replace the damper.

The controller tuning and evaluation went through this loop until the native FMUs made the
co-simulation fast enough; they now run through the product (tools/tune_controllers.py, Product).
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "src") not in sys.path:
    sys.path.insert(0, str(ROOT / "src"))

from mrcosim import metrics  # noqa: E402
from mrcosim.physics import control, damper as damper_module, road as road_module, vehicle  # noqa: E402
from mrcosim.physics.params import load_parameter_set  # noqa: E402

TUNING_SEED = 1    # the road of the tuning (tools/tune_controllers.py); the default seed here
STOP_TIME = 10.0   # s, the paper's (and paper-table4's) run length
WARMUP = 1.0       # s
PERIOD = 1e-3      # s, controller sampling period (the scenarios' communication step)


class Loop:
    """Quarter car + tanh MR damper (reading A unless overridden) on an ISO 8608 road, RK4 fixed step."""

    def __init__(self, damper_set: str = "damper-tanh-reading-a", damper_overrides: dict | None = None,
                 vehicle_set: str = "vehicle-quarter-car-meng-zhou-2019"):
        params = dict(load_parameter_set(damper_set).values)
        params.update(damper_overrides or {})
        if params.get(damper_module.LAG_KEY, 0.0):
            raise ValueError("the pure loop models the lag-free tanh damper only")
        self.damper = damper_module.make_damper("tanh", params)
        self.car = vehicle.QuarterCarParameters.from_dict(load_parameter_set(vehicle_set).values)
        self._coeff_cache: dict[float, tuple] = {}

    def coefficients(self, current: float) -> tuple:
        c = self._coeff_cache.get(current)
        if c is None:
            d = self.damper.coefficients(current)
            c = (d["c0"], d["k0"], d["alpha"], d["nu"], d["beta"], d["f0"])
            if len(self._coeff_cache) < 4096:
                self._coeff_cache[current] = c
        return c

    def road_heights(self, seed: int, n: int, h: float, scale: float = 1.0, road_set="road-iso8608-class-c"):
        """zr at t = j*h/2, j = 0..2n (the RK4 stage times), m."""
        params = dict(load_parameter_set(road_set).values)
        params["seed"] = seed
        road = road_module.make_road(None, params)
        half = 0.5 * h
        return [scale * road.height_at(j * half) for j in range(2 * n + 1)]

    def simulate(self, controller: dict | None = None, seed: int = TUNING_SEED, *, stop_time: float = STOP_TIME,
                 period: float = PERIOD, substeps: int = 4, road_scale: float = 1.0,
                 force_law=None, road_set: str = "road-iso8608-class-c") -> dict[str, np.ndarray]:
        """Time histories on the grid k*period (right limits, as the reference records them).

        controller: controller parameters incl. "variant" (None: passive 0 A).
        force_law: optional callable (f_damper, zs_d, zu_d, x, v) -> suspension force (N)
            that replaces the damper force f_damper (N, the tanh damper at the controller's
            current): an ideal device for the bounds of ``gaps``. None: the damper itself.
        road_scale: the road height multiplied by this factor (same seed): a road whose
            Gq(n0) is road_scale^2 times the class value.
        """
        ctrl = control.make_controller(**_split(controller or {"variant": "passive"}))
        n_samples = int(round(stop_time / period))
        h = period / substeps
        zr = self.road_heights(seed, n_samples * substeps, h, road_scale, road_set)
        p = self.car
        ms, mu, ks, kt = p.ms, p.mu, p.ks, p.kt
        eps = self.damper._eps
        tanh = math.tanh
        zs = vs = zu = vu = 0.0
        Inputs = control.ControllerInputs
        held = ctrl.current(Inputs(0.0, 0.0, 0.0, 0.0, 0.0))   # the law at rest, before the first sample
        out = {k: np.empty(n_samples + 1) for k in ("time", "body_acceleration", "suspension_deflection",
                                                     "tyre_deflection", "current", "damper_force",
                                                     "body_velocity", "suspension_velocity")}
        law = force_law

        def force(c, x, v, vs_, vu_):
            c0, k0, alpha, nu, beta, f0 = c
            sx = tanh(x / eps) if eps > 0.0 else (1.0 if x > 0 else (-1.0 if x < 0 else 0.0))
            f = c0 * v + k0 * x + alpha * tanh(beta * (v + nu * sx)) + f0
            return f if law is None else law(f, vs_, vu_, x, v)

        for k in range(n_samples + 1):
            x, v = zs - zu, vs - vu
            c = self.coefficients(held)
            f = force(c, x, v, vs, vu)
            sampled = ctrl.current(Inputs(-(ks * x + f) / ms, vs, vu, x, v))
            j0 = 2 * k * substeps
            out["time"][k] = k * period
            out["body_acceleration"][k] = -(ks * x + f) / ms
            out["suspension_deflection"][k] = x
            out["tyre_deflection"][k] = zu - zr[j0]
            out["current"][k] = held
            out["damper_force"][k] = f
            out["body_velocity"][k] = vs
            out["suspension_velocity"][k] = v
            if k == n_samples:
                break
            for m in range(substeps):
                j = j0 + 2 * m
                r0, r1, r2 = zr[j], zr[j + 1], zr[j + 2]
                # stage 1
                x1 = zs - zu
                fs = ks * x1 + force(c, x1, vs - vu, vs, vu)
                a1s, a1u = -fs / ms, (fs - kt * (zu - r0)) / mu
                # stage 2
                zs2, vs2, zu2, vu2 = zs + 0.5 * h * vs, vs + 0.5 * h * a1s, zu + 0.5 * h * vu, vu + 0.5 * h * a1u
                x2 = zs2 - zu2
                fs = ks * x2 + force(c, x2, vs2 - vu2, vs2, vu2)
                a2s, a2u = -fs / ms, (fs - kt * (zu2 - r1)) / mu
                # stage 3
                zs3, vs3, zu3, vu3 = zs + 0.5 * h * vs2, vs + 0.5 * h * a2s, zu + 0.5 * h * vu2, vu + 0.5 * h * a2u
                x3 = zs3 - zu3
                fs = ks * x3 + force(c, x3, vs3 - vu3, vs3, vu3)
                a3s, a3u = -fs / ms, (fs - kt * (zu3 - r1)) / mu
                # stage 4
                zs4, vs4, zu4, vu4 = zs + h * vs3, vs + h * a3s, zu + h * vu3, vu + h * a3u
                x4 = zs4 - zu4
                fs = ks * x4 + force(c, x4, vs4 - vu4, vs4, vu4)
                a4s, a4u = -fs / ms, (fs - kt * (zu4 - r2)) / mu
                s6 = h / 6.0
                zs, vs, zu, vu = (zs + s6 * (vs + 2 * vs2 + 2 * vs3 + vs4),
                                  vs + s6 * (a1s + 2 * a2s + 2 * a3s + a4s),
                                  zu + s6 * (vu + 2 * vu2 + 2 * vu3 + vu4),
                                  vu + s6 * (a1u + 2 * a2u + 2 * a3u + a4u))
            if not (math.isfinite(zs) and math.isfinite(zu)):
                raise RuntimeError(f"pure loop diverged at t = {k * period} s with current {held} A")
            held = sampled
        return out

    def kpis(self, columns: dict, warmup: float = WARMUP) -> dict[str, float]:
        p = self.car
        k = metrics.kpis(columns["time"], columns, warmup=warmup, kt=p.kt, static_load=p.static_tyre_load)
        keep = columns["time"] >= warmup
        k["mean_current"] = float(np.mean(columns["current"][keep]))
        return k

    def run(self, controller: dict | None = None, seed: int = TUNING_SEED, **kw) -> dict[str, float]:
        return self.kpis(self.simulate(controller, seed, **kw))


def _split(params: dict) -> dict:
    params = dict(params)
    variant = params.pop("variant")
    return {"variant": variant, "params": params}
