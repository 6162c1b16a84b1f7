"""Monolithic reference solution: oracles independent of the module.

Oracles: the linear 2-DOF quarter car written out here with numpy (transfer
function, eigenvalues, mode shapes, state space), ``scipy.signal.lsim``,
energy conservation/balance, the damper model evaluated at the recorded
states, the controller re-evaluated at the recorded samples, and the
solution's own tolerance convergence.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, signal

from mrcosim.physics import control, damper, road
from mrcosim.reference import OUTPUTS, LoopConfig, simulate_reference

MS, MU, KS, KT = 391.0, 50.7, 60000.0, 181000.0     # kg, kg, N/m, N/m (paper's car)
C_LINEAR = 1500.0                                    # N*s/m
SPEED = 50.0 / 3.6                                   # m/s
FLAT = {"profile": "sine", "sine.amplitude": 0.0}    # zr = 0 for all t
LINEAR = {"variant": "linear", "linear.c": C_LINEAR}
UNDAMPED = {"variant": "linear", "linear.c": 0.0}
PASSIVE = {"variant": "passive"}


def mass_damping_stiffness(c):
    m = np.diag([MS, MU])
    cm = c * np.array([[1.0, -1.0], [-1.0, 1.0]])
    k = np.array([[KS, -KS], [-KS, KS + KT]])
    return m, cm, k


def state_matrices(c):
    """x = [zs, vs, zu, vu], input zr: x_dot = A x + B zr, from M q'' + C q' + K q = [0, kt] zr."""
    m, cm, k = mass_damping_stiffness(c)
    minv = np.linalg.inv(m)
    a = np.zeros((4, 4))
    a[0, 1] = a[2, 3] = 1.0
    a[np.ix_([1, 3], [0, 2])] = -minv @ k
    a[np.ix_([1, 3], [1, 3])] = -minv @ cm
    b = np.zeros((4, 1))
    b[[1, 3], 0] = minv @ np.array([0.0, KT])
    return a, b


def body_transfer(c, omega):
    """zs/zr at j*omega."""
    m, cm, k = mass_damping_stiffness(c)
    return np.linalg.solve(-omega**2 * m + 1j * omega * cm + k, np.array([0.0, KT]))[0]


def undamped_modes():
    """Natural frequencies (Hz) and mode shapes [zs, zu] of K v = w^2 M v, ascending."""
    m, _, k = mass_damping_stiffness(0.0)
    w2, vecs = np.linalg.eig(np.linalg.solve(m, k))
    order = np.argsort(w2)
    return np.sqrt(w2[order]) / (2.0 * math.pi), vecs[:, order]


def rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def config(road_params, damper_params, controller_params=PASSIVE, period=1e-3):
    return LoopConfig(road=dict(road_params), vehicle={"ms": MS, "mu": MU, "ks": KS, "kt": KT},
                      damper=dict(damper_params), controller=dict(controller_params),
                      controller_period=period)


def total_energy(r):
    """J: kinetic + spring + tyre energy (flat road)."""
    return (0.5 * MS * r["body_velocity"]**2 + 0.5 * MU * r["wheel_velocity"]**2
            + 0.5 * KS * r["suspension_deflection"]**2 + 0.5 * KT * r["wheel_displacement"]**2)


# ---------------------------------------------------------------- linear oracles

@pytest.mark.parametrize("frequency", [1.0, 1.9, 5.0, 11.0],
                         ids=["1Hz", "body-resonance-1.9Hz", "5Hz", "wheel-hop-11Hz"])
def test_sine_road_amplitude_matches_linear_transfer_function(frequency):
    amplitude = 0.01
    omega = 2.0 * math.pi * frequency
    r = simulate_reference(config({"profile": "sine", "sine.amplitude": amplitude, "speed": SPEED,
                                   "sine.wavelength": SPEED / frequency}, LINEAR), 1.0, 1e-3)
    t = r["time"]
    # The exact solution from rest is the forced response plus the free modes
    # e^{lambda t}: fitting all of them at once gives the steady-state amplitude
    # without waiting for the ~0.5 s body-mode transient to die out.
    a, _ = state_matrices(C_LINEAR)
    columns = [np.cos(omega * t), np.sin(omega * t)]
    for lam in np.linalg.eigvals(a):
        if lam.imag > 0.0:
            decay = np.exp(lam.real * t)
            columns += [decay * np.cos(lam.imag * t), decay * np.sin(lam.imag * t)]
    basis = np.array(columns).T
    coef, *_ = np.linalg.lstsq(basis, r["body_displacement"], rcond=None)
    measured = math.hypot(coef[0], coef[1]) / amplitude
    assert measured == pytest.approx(abs(body_transfer(C_LINEAR, omega)), rel=1e-4)
    # and the model of the fit is the whole truth, not an approximation
    assert np.max(np.abs(r["body_displacement"] - basis @ coef)) < 1e-8 * amplitude


def _lsim_states(road_params, dt, stop_time):
    profile = road.make_road(None, road_params)
    t = np.arange(round(stop_time / dt) + 1) * dt
    zr = np.array([profile.height_at(x) for x in t])
    a, b = state_matrices(C_LINEAR)
    _, _, x = signal.lsim(signal.StateSpace(a, b, np.eye(4), np.zeros((4, 1))), zr, t)
    return x


# lsim holds the input first-order between its samples. The ISO road is
# piecewise linear with a kink every 0.02 m; at 50 km/h that is every 1.44 ms.
# On a 10 us grid every kink is a sample, lsim's linear interpolation IS the
# road, and lsim is exact (matrix exponential) up to rounding. On a 0.1 ms grid
# the kinks fall between samples and the interpolation cuts each corner: an
# O(dt * slope jump) input error, a few 1e-5 of the RMS response, which is
# lsim's error, not the reference's.
@pytest.mark.parametrize("dt, tolerance", [(1e-5, 1e-8), (1e-4, 1e-3)],
                         ids=["kinks-on-lsim-grid", "kinks-between-lsim-samples"])
def test_class_c_road_linear_damper_matches_lsim(dt, tolerance):
    road_params = {"profile": "iso8608", "roughness_class": "C", "speed": SPEED, "seed": 3}
    stop = 1.0
    r = simulate_reference(config(road_params, LINEAR), stop, 1e-3)
    x = _lsim_states(road_params, dt, stop)[::round(1e-3 / dt)]
    for i, key in enumerate(["body_displacement", "body_velocity", "wheel_displacement", "wheel_velocity"]):
        error = np.max(np.abs(r[key] - x[:, i])) / rms(x[:, i])
        assert error < tolerance, key


# Sanity of the oracle against the textbook decoupled estimates: the body on
# ks in series with kt, sqrt(ks*kt/(ks + kt)/ms) = 1.71 Hz, and the wheel on
# ks + kt, sqrt((ks + kt)/mu) = 10.97 Hz. (REFERENCE's "about 1.9 Hz" is
# sqrt(ks/ms)/(2*pi) = 1.97 Hz, the body on a rigid tyre; the coupled
# undamped body mode of this car is 1.70 Hz.)
@pytest.mark.parametrize("mode, estimate_hz, stop_time", [
    (0, math.sqrt(KS * KT / (KS + KT) / MS) / (2.0 * math.pi), 2.0),
    (1, math.sqrt((KS + KT) / MU) / (2.0 * math.pi), 0.5),
], ids=["body-mode-1.7Hz", "wheel-hop-mode-11Hz"])
def test_free_vibration_in_a_mode_shape_oscillates_at_its_eigenfrequency(mode, estimate_hz, stop_time):
    frequencies, shapes = undamped_modes()
    assert frequencies[mode] == pytest.approx(estimate_hz, rel=0.03)
    zs0, zu0 = 0.01 * shapes[:, mode] / shapes[0, mode]
    r = simulate_reference(config(FLAT, UNDAMPED), stop_time, 1e-3, initial_state=[zs0, 0.0, zu0, 0.0])
    z, t = r["body_displacement"], r["time"]
    i = np.nonzero(np.sign(z[:-1]) != np.sign(z[1:]))[0]
    crossings = t[i] - z[i] * (t[i + 1] - t[i]) / (z[i + 1] - z[i])
    period = 2.0 * (crossings[-1] - crossings[0]) / (len(crossings) - 1)
    assert 1.0 / period == pytest.approx(frequencies[mode], rel=1e-5)


def test_free_vibration_from_an_offset_is_the_sum_of_the_two_modes_and_conserves_energy():
    frequencies, _ = undamped_modes()
    r = simulate_reference(config(FLAT, UNDAMPED), 1.0, 1e-3, initial_state=[0.01, 0.0, 0.0, 0.0])
    t = r["time"]
    omega = 2.0 * math.pi * frequencies
    # released from rest: zs(t) = a1 cos(w1 t) + a2 cos(w2 t), nothing else
    basis = np.array([np.cos(omega[0] * t), np.cos(omega[1] * t)]).T
    coef, *_ = np.linalg.lstsq(basis, r["body_displacement"], rcond=None)
    assert np.max(np.abs(r["body_displacement"] - basis @ coef)) < 1e-8 * 0.01
    assert coef.sum() == pytest.approx(0.01, rel=1e-9)
    energy = total_energy(r)
    assert energy[0] == pytest.approx(0.5 * KS * 0.01**2, rel=1e-12)
    assert np.max(np.abs(energy / energy[0] - 1.0)) < 1e-8


# ---------------------------------------------------------------- MR damper

@pytest.fixture(scope="module")
def tanh_03A_free_response():
    """Tanh damper (reading A) at a constant 0.3 A released from a 10 mm body offset, flat road."""
    cfg = config(FLAT, {"variant": "tanh"}, {"variant": "passive", "passive.current": 0.3})
    return cfg, simulate_reference(cfg, 0.5, 1e-3, initial_state=[0.01, 0.0, 0.0, 0.0], initial_current=0.3)


def test_tanh_damper_force_and_acceleration_are_those_of_the_recorded_states(tanh_03A_free_response):
    _, r = tanh_03A_free_response
    model = damper.make_damper("tanh", damper.default_parameters("tanh"))
    expected = [model.force([], x, v, 0.3) for x, v in zip(r["suspension_deflection"], r["suspension_velocity"])]
    assert np.all(r["current"] == 0.3)
    np.testing.assert_allclose(r["damper_force"], expected, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(r["body_acceleration"],
                               -(KS * r["suspension_deflection"] + r["damper_force"]) / MS, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(r["suspension_deflection"], r["body_displacement"] - r["wheel_displacement"],
                               rtol=0, atol=1e-15)
    assert np.all(np.isfinite(np.column_stack([r[k] for k in OUTPUTS])))


def test_tanh_damper_dissipates_exactly_the_energy_lost(tanh_03A_free_response):
    cfg, r = tanh_03A_free_response
    energy = total_energy(r)
    # The damper is the only dissipation: E(0) - E(t) = integral of F*v dt.
    # The 1 ms samples are too coarse for the 1 ms-scale transients at 0.3 A, so
    # integrate F*v on a finer grid: a 0.1 ms run of the same loop.
    cfg_fine = LoopConfig(cfg.road, cfg.vehicle, cfg.damper, cfg.controller, controller_period=1e-4)
    fine = simulate_reference(cfg_fine, 0.5, 1e-4, initial_state=[0.01, 0.0, 0.0, 0.0], initial_current=0.3)
    dissipated = integrate.simpson(fine["damper_force"] * fine["suspension_velocity"], x=fine["time"])
    assert energy[0] - energy[-1] == pytest.approx(dissipated, rel=1e-6)
    assert energy[-1] < 0.5 * energy[0]       # a non-trivial check: most of the energy went into the damper


def test_halving_rtol_changes_the_kpis_by_less_than_1e_5():
    cfg = config({"profile": "iso8608", "roughness_class": "C", "seed": 1}, {"variant": "tanh"},
                 {"variant": "fuzzy"})
    coarse = simulate_reference(cfg, 0.5, 1e-3, rtol=1e-8)
    fine = simulate_reference(cfg, 0.5, 1e-3, rtol=5e-9)
    for key in ("body_acceleration", "suspension_deflection", "tyre_deflection"):
        assert rms(fine[key]) == pytest.approx(rms(coarse[key]), rel=1e-5), key
    assert np.max(np.abs(fine["current"] - coarse["current"])) < 1e-5


# ---------------------------------------------------------------- sampled controller

def test_controller_is_sampled_from_the_state_with_one_sample_of_delay():
    """current[k+1] = controller(state at t_k, acceleration with the current applied at t_k); current[0] is
    the law at rest (one sample of computation delay: reference module docstring)."""
    cfg = config({"profile": "iso8608", "roughness_class": "C", "seed": 2}, {"variant": "tanh"},
                 {"variant": "skyhook_onoff"})
    r = simulate_reference(cfg, 0.5, 1e-3)
    model = damper.make_damper("tanh", damper.default_parameters("tanh"))
    controller = control.make_controller("skyhook_onoff", {})
    recomputed = [controller.current(control.ControllerInputs(0.0, 0.0, 0.0, 0.0, 0.0))]
    for k in range(len(r["time"]) - 1):
        x, v = r["suspension_deflection"][k], r["suspension_velocity"][k]
        acc = -(KS * x + model.force([], x, v, r["current"][k])) / MS
        recomputed.append(controller.current(control.ControllerInputs(
            body_acceleration=acc, body_velocity=r["body_velocity"][k], wheel_velocity=r["wheel_velocity"][k],
            suspension_deflection=x, suspension_velocity=v)))
    np.testing.assert_array_equal(r["current"], recomputed)
    np.testing.assert_allclose(r["body_acceleration"],
                               [-(KS * x + model.force([], x, v, i)) / MS for x, v, i in
                                zip(r["suspension_deflection"], r["suspension_velocity"], r["current"])],
                               rtol=1e-12, atol=1e-12)
    assert 0.2 < np.mean(r["current"] == 0.3) < 0.8        # the controller really switches


def test_constant_current_shortcut_matches_sampling_every_period():
    cfg = config({"profile": "iso8608", "roughness_class": "C"}, {"variant": "tanh"},
                 {"variant": "passive", "passive.current": 0.1})
    merged = simulate_reference(cfg, 0.5, 1e-2)
    sampled = simulate_reference(cfg, 0.5, 1e-2, merge_constant_current=False)
    for key in ("body_displacement", "wheel_velocity", "body_acceleration"):
        np.testing.assert_allclose(merged[key], sampled[key], rtol=0, atol=1e-7 * rms(sampled[key]))


@pytest.mark.parametrize("damper_params", [
    {"variant": "bouc_wen"},
    {"variant": "tanh", "lag.time_constant": 0.01},
], ids=["bouc-wen", "tanh-with-current-lag"])
def test_stateful_dampers_run_the_closed_loop_and_converge(damper_params):
    cfg = config({"profile": "iso8608", "roughness_class": "C"}, damper_params, {"variant": "fuzzy"})
    coarse = simulate_reference(cfg, 0.3, 1e-3, rtol=1e-7, atol=1e-9)
    fine = simulate_reference(cfg, 0.3, 1e-3)
    assert np.all(np.isfinite(fine["damper_force"]))
    assert rms(coarse["body_acceleration"]) == pytest.approx(rms(fine["body_acceleration"]), rel=1e-4)


def test_road_is_the_road_fmus_road_and_the_run_is_deterministic():
    road_params = {"profile": "iso8608", "roughness_class": "C", "seed": 7, "speed": 10.0}
    cfg = config(road_params, LINEAR)
    first = simulate_reference(cfg, 0.2, 1e-3)
    second = simulate_reference(cfg, 0.2, 1e-3)
    profile = road.make_road(None, road_params)
    np.testing.assert_array_equal(first["road_height"], [profile.height_at(t) for t in first["time"]])
    np.testing.assert_allclose(first["time"], np.arange(201) * 1e-3, rtol=0, atol=1e-15)
    for key in OUTPUTS:
        np.testing.assert_array_equal(first[key], second[key])
    np.testing.assert_allclose(first["tyre_deflection"], first["wheel_displacement"] - first["road_height"],
                               rtol=0, atol=1e-15)


# ---------------------------------------------------------------- bad arguments

@pytest.mark.parametrize("kwargs, period, name", [
    ({"stop_time": 0.0}, 1e-3, "stop_time"),
    ({"stop_time": -1.0}, 1e-3, "stop_time"),
    ({"stop_time": math.nan}, 1e-3, "stop_time"),
    ({"stop_time": 0.0105}, 1e-3, "stop_time"),
    ({"output_interval": 0.0}, 1e-3, "output_interval"),
    ({"output_interval": 1.5e-3}, 1e-3, "output_interval"),
    ({"output_interval": 5e-4}, 1e-3, "output_interval"),
    ({}, 0.0, "controller_period"),
    ({}, math.inf, "controller_period"),
    ({"rtol": 0.0}, 1e-3, "rtol"),
    ({"atol": -1e-9}, 1e-3, "atol"),
    ({"method": "RK45"}, 1e-3, "method"),
    ({"initial_state": [0.0, 0.0]}, 1e-3, "initial_state"),
    ({"initial_state": [0.0, math.nan, 0.0, 0.0]}, 1e-3, "initial_state"),
    ({"initial_current": -0.1}, 1e-3, "initial_current"),
], ids=lambda v: repr(v) if not isinstance(v, dict) else ",".join(f"{k}={v[k]!r}" for k in v) or "defaults")
def test_bad_arguments_raise_value_error_naming_them(kwargs, period, name):
    args = {"stop_time": 0.01, "output_interval": 1e-3, **kwargs}
    cfg = config(FLAT, LINEAR, period=period)
    with pytest.raises(ValueError, match=name):
        simulate_reference(cfg, args.pop("stop_time"), args.pop("output_interval"), **args)


@pytest.mark.parametrize("section, value, name", [
    ("damper", {"linear.c": 1500.0}, "variant"),
    ("damper", {"variant": "magic"}, "magic"),
    ("damper", {"variant": "linear", "linear.c": -1.0}, "linear.c"),
    ("controller", {"variant": "passive", "passive.curent": 0.1}, "passive.curent"),
    ("vehicle", {"ms": -391.0}, "ms"),
    ("road", {"profile": "sine", "sine.wavelength": 0.0}, "sine.wavelength"),
], ids=["damper-without-variant", "unknown-damper", "negative-damping", "misspelt-controller-key",
        "negative-mass", "zero-wavelength"])
def test_bad_configurations_raise_value_error_naming_them(section, value, name):
    cfg = config(FLAT, LINEAR)
    setattr(cfg, section, value)
    with pytest.raises(ValueError, match=name):
        simulate_reference(cfg, 0.01, 1e-3)


# ---------------------------------------------------------------- long runs

@pytest.mark.slow
@pytest.mark.parametrize("controller_params", [{"variant": "passive"}, {"variant": "fuzzy"}],
                         ids=["passive-0A", "fuzzy"])
def test_ten_seconds_of_class_c_road_converge(controller_params):
    cfg = config({"profile": "iso8608", "roughness_class": "C"}, {"variant": "tanh"}, controller_params)
    coarse = simulate_reference(cfg, 10.0, 1e-3)
    fine = simulate_reference(cfg, 10.0, 1e-3, rtol=5e-9)
    for key in ("body_acceleration", "suspension_deflection", "tyre_deflection"):
        assert rms(fine[key]) == pytest.approx(rms(coarse[key]), rel=1e-5), key
