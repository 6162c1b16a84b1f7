"""Monolithic reference solution of the closed quarter-car loop (road, vehicle, damper, controller).

This is the yardstick the co-simulation master is verified against: the same
physics objects the FMUs wrap (``mrcosim.physics.road``, ``vehicle``,
``damper``, ``control``), coupled in ONE ODE and integrated with a stiff
solver at tight tolerances, so that every difference between a co-simulation
and this reference is coupling error (value exchange every communication
step, held or extrapolated inputs), not physics. Not part of the pure core:
it uses numpy and scipy.

Equations (SI)
--------------
State ``y = [zs, vs, zu, vu] + damper states`` (m, m/s, m, m/s, then the
damper model's own states: Bouc-Wen ``[z, y, u]``, the effective current of a
current lag last)::

    ms*zs_dd = -ks*(zs - zu) - Fd
    mu*zu_dd = -kt*(zu - zr(t)) + ks*(zs - zu) + Fd
    Fd       = damper.force(s, zs - zu, vs - vu, I)
    s_d      = damper.derivative(s, zs - zu, vs - vu, I)

``zr(t) = road.height_at(t)`` of the SAME road object ``make_road`` builds for
the Road FMU, so one seed gives the same road here and in a co-simulation.
The road velocity is not an input of the continuous model: the vehicle sees
the height only (the road rate input of the Vehicle FMU serves the FMU's
first-order hold, an approximation this reference does not make).

Sampled controller (a hybrid system)
------------------------------------
The controller is sampled with period ``LoopConfig.controller_period`` (s)
and has one sample of computation delay, as an ECU has: at ``t_k = k*period``
it samples the state and computes ``I_{k+1} = controller.current(u_k)``,
which is applied (zero-order hold) on ``[t_{k+1}, t_{k+2})``; on ``[t_k,
t_{k+1})`` the current ``I_k`` computed at the previous sample is held.
Before the first sample, ``I_0`` is the law at rest (every controller input
0; ``initial_current`` overrides it). This is exactly what a co-simulation
does whose Controller FMU steps every ``period``: its doStep computes the
current from the inputs of the communication point, and its output holds it
from the end of the step on (no direct feedthrough). The controller inputs
at ``t_k`` are

* ``body_velocity = vs(t_k)``, ``wheel_velocity = vu(t_k)``,
  ``suspension_deflection = zs - zu``, ``suspension_velocity = vs - vu``;
* ``body_acceleration = zs_dd(t_k)`` with the damper force at the current
  ``I_k`` applied at ``t_k``, which is known before the sample: unambiguous
  even for an algebraic damper, whose force jumps with the current.

Why the delay (issue 14): without it the controller's current depends
directly on the body acceleration, which depends directly on the damper
force, which depends directly on the current: an algebraic loop. Our master
broke it by giving the controller the acceleration with the previous
current, but an importer that sees the loop in the FMUs' ModelStructure
solves it iteratively at every step (OMSimulator's default KINSOL solver
failed 2364 times on the fuzzy loop and diverged). With the delay no output
of the loop feeds through to it, and every host runs the same equations.
Its cost on the KPIs is measured in docs/convergence.md.

The integrator is restarted at every sample instant (the right-hand side
jumps there), i.e. one ``scipy.integrate.solve_ivp`` call per smooth piece.

Road kinks
----------
The ``iso8608`` road is piecewise linear in distance (grid step
``iso.spatial_step``, default 0.02 m = 1.44 ms at 50 km/h) and a ``csv`` road
is piecewise linear between its samples: ``zr`` has a slope discontinuity at
every grid point. Instead of a ``max_step`` (which would still step across a
kink and make the local error estimate lie there), every kink time inside
the run is added as a break point: the integrator is restarted at it, so it
only ever integrates a right-hand side that is smooth (C-infinity for the
piecewise-linear roads; the bump's two ends are break points too, its height
is only C1 there). The ``sine`` and ``iso8608_sines`` roads are smooth: no
break points. This removes the kink error entirely instead of bounding it.

Accuracy
--------
Radau IIA (order 5, L-stable; default ``method="Radau"``, BDF allowed) with
``rtol = 1e-8``, ``atol = 1e-10`` (m, m/s and the damper states' units;
displacements are ~1e-2 m, velocities ~1e-1 m/s). The system is stiff at
high current: the tanh damper's small-velocity slope c0 + alpha*beta is about
75 kN*s/m at 0.3 A (rate ~1500 1/s on the 50.7 kg wheel) and its smoothed
sgn(x) adds a local stiffness alpha*beta*nu/eps ~ 2.3e6 N/m near x = 0; an
explicit method would be step-limited, an implicit one is not. For algebraic
dampers (tanh, Bingham, linear) the Jacobian is analytic (from
``force_velocity_gradient`` and ``force_displacement_gradient``); for
stateful ones scipy's finite differences are used. Every output time is a
break point, so outputs are integrator step end points, never dense-output
interpolants. Measured in tests/test_reference.py (asserted bounds in
brackets): steady-state sine response amplitude within 2e-11 of the analytic
transfer function (1e-4); class C road with the linear damper within 1e-11 of
``scipy.signal.lsim`` when lsim's grid contains the road kinks (1e-8);
undamped energy drift 3e-10 (1e-8); tanh damper energy balance 3e-9 (1e-6);
RMS KPIs change by ~1e-10 when ``rtol`` is halved (1e-5). A damper with an EXACT sign
(``tanh.sign_smoothing = 0`` or ``bingham.sign_smoothing = 0``) has a force
discontinuity at x = 0 (v = 0) that is not a break point; the solver then
crosses it by step rejection and the accuracy there is only that of the step
size control.

Constant current shortcut
-------------------------
When the controller variant is ``"passive"`` its output does not depend on
the state, so every sample gives the same current and the sampled loop is a
plain ODE. With ``merge_constant_current=True`` (default) the integrator is
then restarted only at output times and road kinks, not at every sample:
mathematically identical, and faster when ``output_interval`` is longer than
``controller_period``.

Cost
----
One ``solve_ivp`` call per smooth piece; the time goes into scipy's Radau
overhead, not the physics. Measured on the project machine (2 shared cores),
10 s of the class C road at 50 km/h (10,000 samples + 6,944 road kinks),
tanh damper, 1 ms outputs: passive 0 A 10 s wall, fuzzy 15 s, improved fuzzy
13 s, passive 0.3 A 17 s; passive 0 A with 10 ms outputs 7.6 s with the
shortcut, 10.4 s without.

Outputs
-------
On the grid ``t = k*output_interval``, ``k = 0..stop_time/output_interval``:
``time`` (s), ``road_height`` (m), ``body_displacement`` (m),
``body_velocity`` (m/s), ``body_acceleration`` (m/s^2),
``wheel_displacement`` (m), ``wheel_velocity`` (m/s),
``suspension_deflection`` (m), ``suspension_velocity`` (m/s),
``tyre_deflection`` (m, zu - zr), ``damper_force`` (N) and ``current`` (A).
``current[k]`` is the controller's output at ``t_k`` (the current held on
``[t_k, t_k + period)``, computed at the previous sample) and
``damper_force`` and ``body_acceleration`` are computed from the state at
``t_k`` with that current.

Configuration dictionaries take the FMU parameter names; keys left out take
the defaults (vehicle ``PARAMETERS``, the damper variant's default set, the
controller and road defaults). Bad arguments raise ValueError naming them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from .physics import control, damper as damper_module, road as road_module, vehicle

__all__ = ["LoopConfig", "OUTPUTS", "build_loop", "simulate_reference"]

OUTPUTS = (
    "time", "road_height", "body_displacement", "body_velocity", "body_acceleration",
    "wheel_displacement", "wheel_velocity", "suspension_deflection", "suspension_velocity",
    "tyre_deflection", "damper_force", "current",
)
"""Keys of the dictionary returned by :func:`simulate_reference`."""

_GRID_TOL = 1e-9
"""Relative tolerance for 'is a multiple of' checks of the time grid."""

_MIN_PIECE = 1e-12
"""s: break points closer than this to a sample instant are merged into it."""


@dataclass
class LoopConfig:
    """The closed loop, component by component, in FMU parameter names (SI).

    road: Road FMU parameters (keys of ``road.PARAMETERS``, incl. ``"profile"``).
    vehicle: ``ms`` (kg), ``mu`` (kg), ``ks`` (N/m), ``kt`` (N/m); other keys ignored.
    damper: damper parameters incl. ``"variant"`` (``damper.VARIANTS``).
    controller: controller parameters incl. ``"variant"`` (``control.VARIANTS``).
    controller_period: s, sampling period of the controller (zero-order hold).
    """

    road: dict = field(default_factory=dict)
    vehicle: dict = field(default_factory=dict)
    damper: dict = field(default_factory=lambda: {"variant": "tanh"})
    controller: dict = field(default_factory=lambda: {"variant": "passive"})
    controller_period: float = 1e-3


@dataclass
class _Loop:
    road: road_module.RoadProfile
    car: vehicle.QuarterCarParameters
    damper: damper_module.DamperModel
    controller: control.Controller
    controller_variant: str


def _positive(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a positive number (s), got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be a positive finite number (s), got {value!r}")
    return value


def _multiple(name: str, value: float, unit_name: str, unit: float) -> int:
    """value / unit as an integer, or ValueError naming ``name``."""
    ratio = value / unit
    n = round(ratio)
    if n < 1 or abs(ratio - n) > _GRID_TOL * max(1.0, ratio):
        raise ValueError(f"{name} = {value!r} s must be a whole multiple of {unit_name} = {unit!r} s")
    return int(n)


def _variant(section: str, params, key: str) -> tuple[str, dict]:
    if not isinstance(params, dict):
        raise ValueError(f"LoopConfig.{section} must be a dict of parameters, got {params!r}")
    rest = dict(params)
    if key not in rest:
        raise ValueError(f"LoopConfig.{section} needs a '{key}' key")
    return rest.pop(key), rest


def build_loop(config: LoopConfig) -> _Loop:
    """Build the physics objects of ``config`` (road, vehicle parameters, damper, controller)."""
    if not isinstance(config, LoopConfig):
        raise ValueError(f"config must be a LoopConfig, got {config!r}")
    if not isinstance(config.road, dict):
        raise ValueError(f"LoopConfig.road must be a dict of parameters, got {config.road!r}")
    road = road_module.make_road(None, config.road)
    if not isinstance(config.vehicle, dict):
        raise ValueError(f"LoopConfig.vehicle must be a dict of parameters, got {config.vehicle!r}")
    car_params = {k: v[0] for k, v in vehicle.PARAMETERS.items()}
    car_params.update(config.vehicle)
    car = vehicle.QuarterCarParameters.from_dict(car_params)
    damper_variant, damper_params = _variant("damper", config.damper, "variant")
    if damper_variant not in damper_module.VARIANTS:
        raise ValueError(f"LoopConfig.damper['variant'] = {damper_variant!r} is not one of "
                         f"{', '.join(damper_module.VARIANTS)}")
    merged = damper_module.default_parameters(damper_variant)
    merged.update(damper_params)
    damper = damper_module.make_damper(damper_variant, merged)
    controller_variant, controller_params = _variant("controller", config.controller, "variant")
    controller = control.make_controller(controller_variant, controller_params)
    return _Loop(road, car, damper, controller, controller_variant)


def _road_kinks(road: road_module.RoadProfile, t0: float, t1: float) -> np.ndarray:
    """Times in (t0, t1) (s) where zr(t) is not smooth (see the module docstring)."""
    v = road.speed
    if v <= 0.0:
        return np.empty(0)
    s0, s1 = road.distance(t0), road.distance(t1)
    if isinstance(road, road_module.Iso8608FilteredNoiseRoad):
        ds = road.spatial_step
        j0 = max(0, math.floor(s0 / ds))
        j1 = math.ceil(s1 / ds)
        s = np.arange(j0, j1 + 1) * ds
    elif isinstance(road, road_module.CsvRoad):
        s = np.asarray(road.distances)
    elif isinstance(road, road_module.BumpRoad):
        s = np.array([road.position, road.position + road.length])
    else:
        return np.empty(0)
    t = (s - road.start_distance) / v
    return t[(t > t0) & (t < t1)]


class _Rhs:
    """Right-hand side and Jacobian of the loop for one held current (A)."""

    def __init__(self, loop: _Loop):
        self.p = loop.car
        self.d = loop.damper
        self.height_at = loop.road.height_at
        self.current = 0.0
        self.algebraic = loop.damper.n_states == 0

    def __call__(self, t, y):
        p, d, i = self.p, self.d, self.current
        zs, vs, zu, vu, *s = y.tolist()
        x, v = zs - zu, vs - vu
        fs = p.ks * x + d.force(s, x, v, i)
        dy = [vs, -fs / p.ms, vu, (fs - p.kt * (zu - self.height_at(t))) / p.mu]
        if s:
            dy.extend(d.derivative(s, x, v, i))
        return dy

    def jacobian(self, t, y):
        p, d, i = self.p, self.d, self.current
        zs, vs, zu, vu = y.tolist()
        x, v = zs - zu, vs - vu
        k = p.ks + d.force_displacement_gradient([], x, v, i)
        c = d.force_velocity_gradient([], x, v, i)
        return np.array([
            [0.0, 1.0, 0.0, 0.0],
            [-k / p.ms, -c / p.ms, k / p.ms, c / p.ms],
            [0.0, 0.0, 0.0, 1.0],
            [k / p.mu, c / p.mu, -(k + p.kt) / p.mu, -c / p.mu],
        ])


def _controller_inputs(loop: _Loop, y, current: float) -> control.ControllerInputs:
    zs, vs, zu, vu = (float(a) for a in y[:4])
    x, v = zs - zu, vs - vu
    force = loop.damper.force(list(y[4:]), x, v, current)
    return control.ControllerInputs(
        body_acceleration=vehicle.body_acceleration([zs, vs, zu, vu], loop.car, force),
        body_velocity=vs, wheel_velocity=vu, suspension_deflection=x, suspension_velocity=v)


def _initial_state(loop: _Loop, initial_state, initial_current: float) -> np.ndarray:
    n = 4 + loop.damper.n_states
    if initial_state is None:
        y0 = [0.0, 0.0, 0.0, 0.0]
    else:
        try:
            y0 = [float(a) for a in initial_state]
        except (TypeError, ValueError):
            raise ValueError(f"initial_state must be a sequence of numbers, got {initial_state!r}") from None
        if len(y0) not in (4, n) or not all(math.isfinite(a) for a in y0):
            raise ValueError(f"initial_state must hold 4 finite values [zs (m), vs (m/s), zu (m), vu (m/s)]"
                             f"{'' if n == 4 else f' or {n} (plus the damper states)'}, got {initial_state!r}")
    if len(y0) == 4:
        y0 = y0 + list(loop.damper.initial_state(y0[0] - y0[2], initial_current))
    return np.array(y0, dtype=float)


def simulate_reference(config: LoopConfig, stop_time: float, output_interval: float, *,
                       rtol: float = 1e-8, atol: float = 1e-10, method: str = "Radau",
                       initial_state=None, initial_current: float | None = None,
                       merge_constant_current: bool = True) -> dict[str, np.ndarray]:
    """Integrate the closed loop of ``config`` from t = 0 to ``stop_time`` (s).

    output_interval: s, spacing of the returned samples; a whole multiple of
        ``config.controller_period``; ``stop_time`` must be a whole multiple of it.
    rtol, atol: solver tolerances (atol in the state's units, m and m/s).
    method: "Radau" or "BDF" (implicit; the loop is stiff at high current).
    initial_state: [zs, vs, zu, vu] (m, m/s, m, m/s), optionally followed by the
        damper states; default rest at 0. Damper states not given come from
        ``damper.initial_state(zs - zu, initial_current)``.
    initial_current: A, the current held on [0, period) (I_0 in the module
        docstring) and the damper's initial state; default None: the law at
        rest, what the Controller FMU outputs before its first step.
    merge_constant_current: restart the integrator only at output times and
        road kinks when the controller is "passive" (see the module docstring).

    Returns a dict of 1-D arrays keyed by ``OUTPUTS`` on the grid k*output_interval.
    Raises ValueError naming a bad argument; RuntimeError if the solver fails.
    """
    loop = build_loop(config)
    period = _positive("controller_period", config.controller_period)
    stop_time = _positive("stop_time", stop_time)
    output_interval = _positive("output_interval", output_interval)
    samples_per_output = _multiple("output_interval", output_interval, "controller_period", period)
    n_out = _multiple("stop_time", stop_time, "output_interval", output_interval)
    for name, tol in (("rtol", rtol), ("atol", atol)):
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (math.isfinite(tol) and tol > 0.0):
            raise ValueError(f"{name} must be a positive finite number, got {tol!r}")
    if method not in ("Radau", "BDF"):
        raise ValueError(f"method must be 'Radau' or 'BDF' (an implicit method: the loop is stiff), "
                         f"got {method!r}")
    if initial_current is None:
        initial_current = loop.controller.current(control.ControllerInputs(0.0, 0.0, 0.0, 0.0, 0.0))
    if isinstance(initial_current, bool) or not isinstance(initial_current, (int, float)) or not (
            math.isfinite(initial_current) and initial_current >= 0.0):
        raise ValueError(f"initial_current must be a finite number >= 0 A, got {initial_current!r}")

    y = _initial_state(loop, initial_state, float(initial_current))
    rhs = _Rhs(loop)
    jac = rhs.jacobian if rhs.algebraic else None
    n_samples = n_out * samples_per_output
    constant = merge_constant_current and loop.controller_variant == "passive"
    # samples at which the integrator restarts (and the controller is evaluated)
    stride = samples_per_output if constant else 1

    out = {key: np.empty(n_out + 1) for key in OUTPUTS}
    first_step = None
    held = float(initial_current)

    def record(j: int, t: float, current: float) -> None:
        zs, vs, zu, vu = (float(a) for a in y[:4])
        x, v = zs - zu, vs - vu
        force = loop.damper.force(list(y[4:]), x, v, current)
        zr = loop.road.height_at(t)
        row = (t, zr, zs, vs, vehicle.body_acceleration([zs, vs, zu, vu], loop.car, force),
               zu, vu, x, v, zu - zr, force, current)
        for key, value in zip(OUTPUTS, row):
            out[key][j] = value

    for k in range(0, n_samples + 1, stride):
        t = k * period
        if k % samples_per_output == 0:
            record(k // samples_per_output, t, held)
        if k == n_samples:
            break
        sampled = loop.controller.current(_controller_inputs(loop, y, held))
        t_next = (k + stride) * period
        rhs.current = held
        kinks = _road_kinks(loop.road, t + _MIN_PIECE, t_next - _MIN_PIECE)
        for a, b in zip(np.concatenate(([t], kinks)), np.concatenate((kinks, [t_next]))):
            sol = solve_ivp(rhs, (float(a), float(b)), y, method=method, rtol=rtol, atol=atol,
                            jac=jac, first_step=None if first_step is None else min(first_step, b - a))
            if sol.status != 0:
                raise RuntimeError(f"reference solver failed on [{a!r}, {b!r}] s with current "
                                   f"{held!r} A: {sol.message}")
            y = sol.y[:, -1]
            if len(sol.t) > 1:
                first_step = float(sol.t[-1] - sol.t[-2])
        held = sampled
    return out
