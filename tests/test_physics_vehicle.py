"""The quarter car of the physics core (the Vehicle FMU's integrator), against linear algebra."""
import numpy as np
import pytest
from scipy.linalg import expm

from mrcosim.physics.vehicle import PARAMETERS, QuarterCar, QuarterCarParameters, linear_system_matrix

P = QuarterCarParameters.from_dict({k: v[0] for k, v in PARAMETERS.items()})
H = 1e-3


def eigen(c=0.0):
    """Undamped (c = 0) natural frequencies (Hz) and mode shapes [zs, zu] of the 2-DOF system."""
    m = np.diag([P.ms, P.mu])
    k = np.array([[P.ks, -P.ks], [-P.ks, P.ks + P.kt]])
    w2, shapes = np.linalg.eig(np.linalg.solve(m, k))
    order = np.argsort(w2)
    return np.sqrt(w2[order]) / (2 * np.pi), shapes[:, order]


def zero_crossing_frequency(t, x):
    s = np.signbit(x)
    idx = np.nonzero(s[1:] != s[:-1])[0]
    # linear interpolation of each crossing time
    tc = t[idx] - x[idx] * (t[idx + 1] - t[idx]) / (x[idx + 1] - x[idx])
    return 1.0 / (2 * np.mean(np.diff(tc)))


@pytest.mark.parametrize("mode", [0, 1], ids=["body-mode", "wheel-hop-mode"])
def test_free_vibration_in_a_mode_shape_runs_at_the_eigenfrequency(mode):
    freqs, shapes = eigen()
    car = QuarterCar(P, max_internal_step=1e-4)
    zs0, zu0 = 0.01 * shapes[:, mode] / np.max(np.abs(shapes[:, mode]))
    car.x = [zs0, 0.0, zu0, 0.0]
    n = int(round(3.0 / H))
    zs = np.empty(n)
    for k in range(n):
        car.step(H, 0.0, 0.0, 0.0)
        zs[k] = car.x[0]
    t = H * np.arange(1, n + 1)
    assert zero_crossing_frequency(t, zs) == pytest.approx(freqs[mode], rel=1e-4)


def test_the_modes_are_the_expected_body_and_wheel_hop_frequencies():
    freqs, _ = eigen()
    # About 1.7 Hz (not the 1.97 Hz of the body on a rigid tyre) and about 11 Hz.
    assert freqs[0] == pytest.approx(1.70, abs=0.01)
    assert freqs[1] == pytest.approx(11.0, abs=0.1)


@pytest.mark.parametrize("c", [1500.0, 75000.0], ids=["c=1500", "c=75000-stiff"])
def test_linearised_damper_coupling_is_exact_for_a_linear_damper(c):
    # With F_k = c*zd_k and gradient g = c, the force inside the step is exactly c*zd(t): one
    # communication step must equal the matrix exponential of the damped system (to RK4 accuracy).
    a = np.array(linear_system_matrix(P, c))
    x0 = np.array([0.01, 0.2, -0.005, -0.3])
    car = QuarterCar(P, max_internal_step=1e-5)
    car.x = list(x0)
    car.step(H, 0.0, 0.0, c * (x0[1] - x0[3]), c)
    np.testing.assert_allclose(car.x, expm(a * H) @ x0, rtol=1e-8, atol=1e-12)   # RK4, h*lambda <= 0.015


def test_holding_the_force_constant_is_what_goes_unstable_at_high_damping():
    # The reason for the gradient input (REFERENCE.md section 3): at 75 kN.s/m a force held over
    # 2 ms steps diverges, while the linearised coupling stays bounded.
    c, h = 75000.0, 2e-3
    runs = {}
    for g in (0.0, c):
        car = QuarterCar(P)
        car.x = [0.0, 0.1, 0.0, -0.1]
        for _ in range(200):
            car.step(h, 0.0, 0.0, c * (car.x[1] - car.x[3]), g)
        runs[g] = max(abs(v) for v in car.x)
    assert runs[0.0] > 1e3
    assert runs[c] < 1.0


def test_road_first_order_hold_follows_the_road_velocity():
    # A road ramp zr = v_r * t seen through (zr_k, zr_dot_k) in one step equals the exact
    # response of the linear system to that ramp input (augmented state with zr).
    vr, c = 0.05, 1500.0
    a = np.array(linear_system_matrix(P, c))
    b = np.array([0.0, 0.0, 0.0, P.kt / P.mu])
    aug = np.zeros((6, 6))
    aug[:4, :4], aug[:4, 4], aug[4, 5] = a, b, 1.0
    car = QuarterCar(P, max_internal_step=1e-5)
    car.step(H, 0.0, vr, 0.0, c)
    exact = expm(aug * H) @ np.array([0, 0, 0, 0, 0.0, vr])
    np.testing.assert_allclose(car.x, exact[:4], rtol=1e-8, atol=1e-14)


def test_negative_mass_is_refused_with_its_name():
    with pytest.raises(ValueError, match="'ms'"):
        QuarterCarParameters.from_dict({"ms": -1.0, "mu": 50.7, "ks": 6e4, "kt": 1.81e5})


def _step_by_composition(car, h, zr, zr_dot, force, gradient):
    """The Vehicle's step written as rk4_step over derivative (the form before the scalar RK4)."""
    from mrcosim.physics.vehicle import derivative, rk4_step
    import math
    n = max(1, math.ceil(h / car.max_internal_step - 1e-9))
    sub = h / n
    zd0 = car.x[1] - car.x[3]
    x = car.x
    for i in range(n):
        def f(t_local, y, t_offset=i * sub):
            return derivative(y, car.p, zr + zr_dot * (t_offset + t_local),
                              force + gradient * ((y[1] - y[3]) - zd0))
        x = rk4_step(x, sub, f)
    return x


@pytest.mark.parametrize("h, max_step", [(1e-3, 1e-4), (2.5e-4, 1e-4), (1e-3, 1.0), (3e-3, 7e-4)],
                         ids=["10-substeps", "3-substeps", "1-substep", "5-uneven-substeps"])
def test_scalar_rk4_gives_the_same_bits_as_rk4_step_over_derivative(h, max_step):
    rng = np.random.default_rng(7)
    car = QuarterCar(P, max_internal_step=max_step)
    twin = QuarterCar(P, max_internal_step=max_step)
    car.x = twin.x = list(rng.normal(0.0, [0.02, 0.3, 0.01, 0.5]))
    for _ in range(200):
        zr, zr_dot, force, gradient = rng.normal(0.0, [0.01, 0.2, 800.0, 3000.0])
        want = _step_by_composition(twin, h, zr, zr_dot, force, gradient)
        twin.x = want
        car.step(h, zr, zr_dot, force, gradient)
        assert np.array_equal(np.array(car.x).view(np.int64), np.array(want).view(np.int64))   # the bits
