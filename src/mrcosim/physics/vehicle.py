"""Quarter-car vehicle (paper eq. 10-11) and its fixed-step integrator.

    ms*zs_dd = -ks*(zs - zu) - Fd
    mu*zu_dd = -kt*(zu - zr) + ks*(zs - zu) + Fd

Displacements are measured from static equilibrium, so gravity drops out.
State x = [zs, vs, zu, vu] (m, m/s, m, m/s). Fd is the damper force (N) with
the damper acting on the suspension deflection zs - zu.

Co-simulation coupling. Over one communication step the vehicle sees the
damper force the damper computed at the start of the step. Holding that force
constant goes unstable near 1.3 ms at 0.3 A (REFERENCE.md section 3), so the
vehicle also accepts the damper's force-velocity gradient g = dF/dv and
integrates the linearised force  Fd(t) = F_k + g*(zd(t) - zd_k)  inside the
step, where zd_k is the suspension velocity at the start of the step (the one
the damper saw). With g = 0 this is the plain zero-order hold. The road height
is interpolated with its velocity (first-order hold) for the same reason.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .limits import substeps
from .params import load_parameter_set


DEFAULT_SET = "vehicle-quarter-car-meng-zhou-2019"


def _declarations() -> dict:
    pset = load_parameter_set(DEFAULT_SET)
    return {k: (pset.values[k], pset.units[k], pset.descriptions[k]) for k in pset.values}


PARAMETERS: dict[str, tuple[object, str, str]] = _declarations()
"""Vehicle FMU parameters: key -> (default, unit, description), from models/vehicle-*.toml."""


@dataclass(frozen=True)
class QuarterCarParameters:
    ms: float              # sprung mass, kg
    mu: float              # unsprung mass, kg
    ks: float              # suspension stiffness, N/m
    kt: float              # tyre stiffness, N/m

    @classmethod
    def from_dict(cls, params: dict) -> "QuarterCarParameters":
        values = {}
        for name in ("ms", "mu", "ks", "kt"):
            value = float(params[name])
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f"vehicle parameter '{name}' must be a positive finite number, got {value!r}")
            values[name] = value
        return cls(**values)

    @property
    def static_tyre_load(self) -> float:
        """N, (ms + mu)*g with standard gravity."""
        return (self.ms + self.mu) * 9.80665


def derivative(x, p: QuarterCarParameters, zr: float, damper_force: float) -> list[float]:
    zs, vs, zu, vu = x
    fs = p.ks * (zs - zu) + damper_force
    return [vs, -fs / p.ms, vu, (fs - p.kt * (zu - zr)) / p.mu]


def body_acceleration(x, p: QuarterCarParameters, damper_force: float) -> float:
    return -(p.ks * (x[0] - x[2]) + damper_force) / p.ms


def linear_system_matrix(p: QuarterCarParameters, c: float = 0.0) -> list[list[float]]:
    """A of x_dot = A x for zr = 0 and a linear damper F = c*(vs - vu)."""
    return [
        [0.0, 1.0, 0.0, 0.0],
        [-p.ks / p.ms, -c / p.ms, p.ks / p.ms, c / p.ms],
        [0.0, 0.0, 0.0, 1.0],
        [p.ks / p.mu, c / p.mu, -(p.ks + p.kt) / p.mu, -c / p.mu],
    ]


def rk4_step(x, h: float, f) -> list[float]:
    """One classical Runge-Kutta step of x_dot = f(t_local, x), t_local in [0, h]."""
    k1 = f(0.0, x)
    k2 = f(0.5 * h, [xi + 0.5 * h * ki for xi, ki in zip(x, k1)])
    k3 = f(0.5 * h, [xi + 0.5 * h * ki for xi, ki in zip(x, k2)])
    k4 = f(h, [xi + h * ki for xi, ki in zip(x, k3)])
    return [xi + h / 6.0 * (a + 2.0 * b + 2.0 * c + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4)]


class QuarterCar:
    """Stateful quarter car advanced over communication steps with RK4 sub-steps."""

    def __init__(self, params: QuarterCarParameters, max_internal_step: float = 1e-4, x0=None):
        """x0: initial state [zs, vs, zu, vu] (m, m/s, m, m/s), default static equilibrium (zeros)."""
        if not (max_internal_step > 0.0 and math.isfinite(max_internal_step)):
            raise ValueError(f"vehicle parameter 'max_internal_step' must be > 0 s, got {max_internal_step!r}")
        self.p = params
        self.max_internal_step = max_internal_step
        self.x = [0.0, 0.0, 0.0, 0.0] if x0 is None else [float(v) for v in x0]
        if len(self.x) != 4 or not all(math.isfinite(v) for v in self.x):
            raise ValueError(f"vehicle initial state must be 4 finite numbers [zs, vs, zu, vu], got {x0!r}")

    def step(self, h: float, zr: float, zr_dot: float, damper_force: float,
             force_velocity_gradient: float = 0.0) -> None:
        """Advance by h with ceil(h/max_internal_step) RK4 sub-steps of ``derivative``.

        The same arithmetic as ``rk4_step`` over ``derivative`` with the linearised force and the
        first-order-hold road, operation for operation (so the same bits; tests/test_physics_vehicle.py
        checks it against that composition), written out on scalars: lists and closures cost about
        three times the arithmetic.
        """
        n = substeps(h, self.max_internal_step, "vehicle step")   # bounded: limits.MAX_SUBSTEPS_PER_STEP
        sub = h / n
        half, sixth = 0.5 * sub, sub / 6.0
        p = self.p
        ks, kt, ms, mu = p.ks, p.kt, p.ms, p.mu
        g, f0 = force_velocity_gradient, damper_force
        zs, vs, zu, vu = self.x
        zd0 = vs - vu
        for i in range(n):
            t0 = i * sub
            # k1 at (t0, x)
            fs = ks * (zs - zu) + (f0 + g * ((vs - vu) - zd0))
            a1, b1, c1, d1 = vs, -fs / ms, vu, (fs - kt * (zu - (zr + zr_dot * t0))) / mu
            # k2 at (t0 + h/2, x + h/2*k1)
            s1, s2, s3, s4 = zs + half * a1, vs + half * b1, zu + half * c1, vu + half * d1
            fs = ks * (s1 - s3) + (f0 + g * ((s2 - s4) - zd0))
            a2, b2, c2, d2 = s2, -fs / ms, s4, (fs - kt * (s3 - (zr + zr_dot * (t0 + half)))) / mu
            # k3 at (t0 + h/2, x + h/2*k2)
            s1, s2, s3, s4 = zs + half * a2, vs + half * b2, zu + half * c2, vu + half * d2
            fs = ks * (s1 - s3) + (f0 + g * ((s2 - s4) - zd0))
            a3, b3, c3, d3 = s2, -fs / ms, s4, (fs - kt * (s3 - (zr + zr_dot * (t0 + half)))) / mu
            # k4 at (t0 + h, x + h*k3)
            s1, s2, s3, s4 = zs + sub * a3, vs + sub * b3, zu + sub * c3, vu + sub * d3
            fs = ks * (s1 - s3) + (f0 + g * ((s2 - s4) - zd0))
            a4, b4, c4, d4 = s2, -fs / ms, s4, (fs - kt * (s3 - (zr + zr_dot * (t0 + sub)))) / mu
            zs = zs + sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            vs = vs + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            zu = zu + sixth * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
            vu = vu + sixth * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
        self.x = [zs, vs, zu, vu]

    def outputs(self, zr: float, damper_force: float) -> dict[str, float]:
        zs, vs, zu, vu = self.x
        return {
            "body_displacement": zs,
            "body_velocity": vs,
            "body_acceleration": body_acceleration(self.x, self.p, damper_force),
            "wheel_displacement": zu,
            "wheel_velocity": vu,
            "suspension_deflection": zs - zu,
            "suspension_velocity": vs - vu,
            "tyre_deflection": zu - zr,
        }
