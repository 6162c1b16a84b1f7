"""Native quarter car (src/mrcosim/native/physics/vehicle.c) against the Python specification
mrcosim.physics.vehicle, through ctypes on a host build (tests/_native_physics.py).

Same RK4 arithmetic operation by operation, so the states must agree to 1e-12 relative (bit for
bit is what they give here) over long randomized input sequences; validation gives the Python
messages; the sub-step bound of mrcosim.physics.limits is refused with a message.
"""
from __future__ import annotations

import ctypes
import math
import random

import pytest

from _native_physics import VehicleParameters, compile_library, relative_difference
from mrcosim.physics import limits
from mrcosim.physics.vehicle import PARAMETERS, QuarterCar, QuarterCarParameters

PARITY = 1e-12
DEFAULTS = {k: v[0] for k, v in PARAMETERS.items()}
OUTPUTS = ("body_displacement", "body_velocity", "body_acceleration", "wheel_displacement", "wheel_velocity",
           "suspension_deflection", "suspension_velocity", "tyre_deflection")


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    return compile_library(tmp_path_factory.mktemp("native_vehicle"))


def native_parameters(params: dict) -> VehicleParameters:
    return VehicleParameters(**{k: float(params[k]) for k in ("ms", "mu", "ks", "kt", "max_internal_step")})


class NativeCar:
    def __init__(self, lib, params: dict):
        self.lib, self.p = lib, native_parameters(params)
        self.msg = ctypes.create_string_buffer(1024)
        if lib.mrc_vehicle_check_parameters(ctypes.byref(self.p), self.msg, 1024) != 0:
            raise ValueError(self.msg.value.decode())
        self.x = (ctypes.c_double * 4)()

    def step(self, h, zr, zr_dot, force, gradient):
        if self.lib.mrc_vehicle_step(self.x, ctypes.byref(self.p), h, zr, zr_dot, force, gradient,
                                     self.msg, 1024) != 0:
            raise ValueError(self.msg.value.decode())

    def outputs(self, zr, force):
        out = (ctypes.c_double * len(OUTPUTS))()
        self.lib.mrc_vehicle_outputs(self.x, ctypes.byref(self.p), zr, force, out)
        return dict(zip(OUTPUTS, out))


def python_car(params: dict) -> QuarterCar:
    return QuarterCar(QuarterCarParameters.from_dict(params), params["max_internal_step"])


# ------------------------------------------------------------------ randomized input sequences

SEQUENCES = {
    # name: (parameter overrides, step sizes, damper force scale N, gradient range N.s/m)
    "paper-1ms-implicit": ({}, [1e-3], 2000.0, (0.0, 75000.0)),
    "paper-0.25ms": ({}, [2.5e-4], 1500.0, (500.0, 20000.0)),
    "zero-order-hold": ({}, [5e-4], 1000.0, (0.0, 0.0)),
    "uneven-steps": ({}, [1e-5, 3.3e-4, 1e-4, 7.77e-4, 2e-3, 1.0001e-4], 3000.0, (0.0, 40000.0)),
    "one-substep-each": ({"max_internal_step": 1e-2}, [1e-3, 5e-3, 9.99e-3], 500.0, (0.0, 1000.0)),
    "light-stiff-car": ({"ms": 250.0, "mu": 35.0, "ks": 25000.0, "kt": 250000.0, "max_internal_step": 5e-5},
                        [1e-3, 2.5e-4], 2500.0, (0.0, 30000.0)),
    "ill-scaled": ({"ms": 1e3, "mu": 1e-2, "ks": 1e2, "kt": 1e6, "max_internal_step": 1e-6},
                   [1e-5, 3e-5], 1.0, (0.0, 0.01)),
}


@pytest.mark.parametrize("case", sorted(SEQUENCES))
def test_randomized_sequences_match_python(lib, case):
    overrides, steps, force_scale, (g_lo, g_hi) = SEQUENCES[case]
    params = dict(DEFAULTS, **overrides)
    py, c = python_car(params), NativeCar(lib, params)
    rng = random.Random(case)
    worst, t = 0.0, 0.0
    zr = 0.0
    for k in range(1500):
        h = rng.choice(steps)
        zr_dot = rng.gauss(0.0, 0.3)
        zr = zr + rng.gauss(0.0, 1e-4)
        force = rng.gauss(0.0, force_scale)
        gradient = rng.uniform(g_lo, g_hi)
        py.step(h, zr, zr_dot, force, gradient)
        c.step(h, zr, zr_dot, force, gradient)
        out_py, out_c = py.outputs(zr, force), c.outputs(zr, force)
        for name in OUTPUTS:
            worst = max(worst, relative_difference(out_c[name], out_py[name]))
        t += h
        assert worst <= PARITY, f"step {k} (t = {t:.6g} s): worst relative difference {worst:.3g}"
    print(f"{case}: worst relative difference over 1500 steps {worst:.3g}")
    assert list(c.x) == py.x    # bit for bit, not only within PARITY


def test_nonzero_initial_state_and_sinusoidal_road(lib):
    """The FMU starts from exact initial outputs (body/wheel displacement and velocity) too."""
    params = dict(DEFAULTS)
    py, c = python_car(params), NativeCar(lib, params)
    py.x = [0.01, -0.2, 0.003, 0.5]
    for i, v in enumerate(py.x):
        c.x[i] = v
    h, v, k = 1e-3, 13.9, 2 * math.pi / 5.0
    for n in range(2000):
        s = v * n * h
        zr, zr_dot = 0.02 * math.sin(k * s), 0.02 * k * v * math.cos(k * s)
        force = 1500.0 * (py.x[1] - py.x[3])
        py.step(h, zr, zr_dot, force, 1500.0)
        c.step(h, zr, zr_dot, force, 1500.0)
    assert list(c.x) == py.x
    assert c.outputs(0.001, 12.5) == py.outputs(0.001, 12.5)


# ------------------------------------------------------------------ validation and bounds

BAD = {
    "ms-zero": {"ms": 0.0},
    "mu-negative": {"mu": -50.7},
    "ks-nan": {"ks": math.nan},
    "kt-inf": {"kt": math.inf},
    "max-step-zero": {"max_internal_step": 0.0},
    "max-step-negative": {"max_internal_step": -1e-4},
    "max-step-inf": {"max_internal_step": math.inf},
    "max-step-nan": {"max_internal_step": math.nan},
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_parameters_give_the_python_message(lib, case):
    params = dict(DEFAULTS, **BAD[case])
    with pytest.raises(ValueError) as py_error:
        python_car(params)
    with pytest.raises(ValueError) as c_error:
        NativeCar(lib, params)
    assert str(c_error.value) == str(py_error.value)


@pytest.mark.parametrize("h, max_step, expected", [
    (1e-3, 1e-4, 10), (1e-4, 1e-4, 1), (1e-4 * (1 + 1e-10), 1e-4, 1), (1e-4 * (1 + 1e-8), 1e-4, 2),
    (1e-9, 1e-4, 1), (0.1, 1e-7, limits.MAX_SUBSTEPS_PER_STEP),
])
def test_substep_count_is_pythons(lib, h, max_step, expected):
    p = native_parameters(dict(DEFAULTS, max_internal_step=max_step))
    msg = ctypes.create_string_buffer(1024)
    n = lib.mrc_vehicle_substeps(ctypes.byref(p), h, msg, 1024)
    assert n == max(1, math.ceil(h / max_step - 1e-9)) == expected


@pytest.mark.parametrize("h", [0.1 + 1e-6, 1e6, 1e300])
def test_too_many_substeps_are_refused_and_the_state_kept(lib, h):
    params = dict(DEFAULTS, max_internal_step=1e-7)
    c = NativeCar(lib, params)
    c.step(1e-3, 0.01, 0.0, 0.0, 0.0)
    before = list(c.x)
    with pytest.raises(ValueError) as error:
        c.step(h, 0.01, 0.0, 0.0, 0.0)
    assert str(error.value) == (f"communication step h = {h!r} s needs more than MAX_SUBSTEPS_PER_STEP = "
                                f"{limits.MAX_SUBSTEPS_PER_STEP} RK4 sub-steps of max_internal_step = 1e-07 s")
    assert list(c.x) == before
