"""Parity of the native damper physics (src/mrcosim/native/physics/damper.c) with the Python specification.

The C physics is compiled once per session into a test shared library with the
host compiler (the flags the FMUs use: C99, -Wall -Wextra -Werror,
-ffp-contract=off) and called through ctypes in this process, so both flavours
use the same libm: the expected agreement is bit for bit; the contract is 1e-12
relative (``PARITY``). Every variant and every damper parameter set in models/,
each with and without the coil-current lag, on grids and on seeded random
input sequences over many communication steps (the slave's sub-stepped RK4);
the parameter checks give the Python messages word for word.
"""
from __future__ import annotations

import ctypes
import math
import os
import random
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mrcosim.physics import damper as dm
from mrcosim.physics.limits import MAX_SUBSTEPS_PER_STEP
from mrcosim.physics.params import available_sets, load_parameter_set
from mrcosim.physics.vehicle import rk4_step

PHYSICS = Path(__file__).resolve().parents[1] / "src" / "mrcosim" / "native" / "physics"
SOURCES = ("damper.c", "fuzzy.c", "control.c", "pyrepr.c")
CFLAGS = ("-shared", "-fPIC", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror", "-std=c99", "-pedantic")
PARITY = 1e-12   # relative; the contract (same libm here, so the difference is expected to be 0)

# sizeof of the structs the ctypes mirrors below must match (a layout slip fails here, not silently)
SHIM = """
#include <stddef.h>
#include "damper.h"
#include "control.h"
size_t test_sizeof_damper_params(void) { return sizeof(damper_params); }
size_t test_sizeof_damper_model(void) { return sizeof(damper_model); }
size_t test_sizeof_control_params(void) { return sizeof(control_params); }
size_t test_sizeof_control_model(void) { return sizeof(control_model); }
"""


@pytest.fixture(scope="session")
def native_physics(tmp_path_factory) -> ctypes.CDLL:
    """The native physics (damper, fuzzy, control, pyrepr) as one host shared library."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.fail("no C compiler on this machine: the native physics parity tests need cc")
    out = tmp_path_factory.mktemp("native_physics")
    shim = out / "shim.c"
    shim.write_text(SHIM)
    lib = out / "libmrcosim_physics.so"
    extra = os.environ.get("MRCOSIM_TEST_CFLAGS", "").split()   # e.g. -fsanitize=address,undefined
    cmd = [cc, *CFLAGS, *extra, "-I", str(PHYSICS), "-o", str(lib), str(shim), *(str(PHYSICS / s) for s in SOURCES), "-lm"]
    result = subprocess.run(cmd, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return declare(ctypes.CDLL(str(lib)))


# --------------------------------------------------------------------------- ctypes mirror of damper.h

D = ctypes.c_double


class TanhParams(ctypes.Structure):
    _fields_ = [("c0", D * 3), ("k0", D * 3), ("alpha", D * 3), ("nu", D * 3),
                ("beta", D), ("f0", D), ("sign_smoothing", D)]


class BoucWenParams(ctypes.Structure):
    _fields_ = [(name, D) for name in ("c0a", "c0b", "k0", "c1a", "c1b", "k1", "x0", "alpha_a", "alpha_b",
                                       "gamma", "beta", "A", "n", "eta", "volts_per_amp")]


class BinghamParams(ctypes.Structure):
    _fields_ = [("c0", D * 3), ("fc", D * 3), ("f0", D), ("sign_smoothing", D)]


class LinearParams(ctypes.Structure):
    _fields_ = [("c", D)]


class DamperParams(ctypes.Structure):
    _fields_ = [("variant", ctypes.c_int), ("tanh", TanhParams), ("bouc_wen", BoucWenParams),
                ("bingham", BinghamParams), ("linear", LinearParams), ("lag_time_constant", D)]


class DamperModel(ctypes.Structure):
    _fields_ = [("p", DamperParams), ("inner_states", ctypes.c_int), ("n_states", ctypes.c_int),
                ("lagged", ctypes.c_int)]


DAMPER_VARIANTS = {"tanh": 0, "bouc_wen": 1, "bingham": 2, "linear": 3}
MAX_STATES = 4
MESSAGE = 512


def declare(lib: ctypes.CDLL) -> ctypes.CDLL:
    P, dp = ctypes.POINTER, ctypes.POINTER(D)
    model = P(DamperModel)
    sig = {
        "damper_init": (ctypes.c_int, [model, P(DamperParams), ctypes.c_char_p, ctypes.c_size_t]),
        "damper_variant_from_name": (ctypes.c_int, [ctypes.c_char_p, P(ctypes.c_int), ctypes.c_char_p,
                                                    ctypes.c_size_t]),
        "damper_n_states": (ctypes.c_int, [model]),
        "damper_initial_state": (None, [model, D, D, dp]),
        "damper_force": (D, [model, dp, D, D, D]),
        "damper_derivative": (None, [model, dp, D, D, D, dp]),
        "damper_force_velocity_gradient": (D, [model, dp, D, D, D]),
        "damper_force_displacement_gradient": (D, [model, dp, D, D, D]),
        "damper_effective_current": (D, [model, dp, D]),
        "damper_command_voltage": (D, [model, D]),
        "damper_check_force": (ctypes.c_int, [model, D, D, D, D, ctypes.c_char_p, ctypes.c_size_t]),
        "damper_clamp_current": (D, [D, D]),
        "damper_substeps": (ctypes.c_int, [D, D, ctypes.c_long, P(ctypes.c_long), ctypes.c_char_p,
                                           ctypes.c_size_t]),
        "damper_advance": (None, [model, dp, D, D, D, D, ctypes.c_long]),
        "damper_state_jacobian": (None, [model, dp, D, D, D, dp]),
        "damper_derivative_current_gradient": (None, [model, dp, D, D, D, dp]),
        "damper_max_stable_step": (ctypes.c_int, [model, dp, D, D, D, dp, dp, ctypes.c_char_p, ctypes.c_size_t]),
    }
    for name in ("damper_params", "damper_model", "control_params", "control_model"):
        sig[f"test_sizeof_{name}"] = (ctypes.c_size_t, [])
    for name, (res, args) in sig.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    return lib


def damper_params(variant: str, values: dict) -> DamperParams:
    """The C parameter struct from dotted keys (the keys of other variants are ignored, as in Python)."""
    p = DamperParams()
    p.variant = DAMPER_VARIANTS[variant]
    for key, value in values.items():
        if key == dm.LAG_KEY:
            p.lag_time_constant = value
            continue
        prefix, _, name = key.partition(".")
        group = getattr(p, prefix)
        stem, _, index = name.rpartition("_")
        if stem and index.isdigit() and isinstance(getattr(group, stem, None), ctypes.Array):
            getattr(group, stem)[int(index)] = value
        else:
            assert hasattr(group, name), key
            setattr(group, name, value)
    return p


class Native:
    """A native damper model with the Python model's interface (state as a list)."""

    def __init__(self, lib, variant: str, values: dict):
        self.lib, self.m = lib, DamperModel()
        message = ctypes.create_string_buffer(MESSAGE)
        params = damper_params(variant, values)
        if lib.damper_init(ctypes.byref(self.m), ctypes.byref(params), message, MESSAGE):
            raise ValueError(message.value.decode())
        self.n_states = lib.damper_n_states(ctypes.byref(self.m))

    def _buf(self, state):
        buf = (D * MAX_STATES)(*state)
        return buf

    def initial_state(self, x, current):
        buf = (D * MAX_STATES)()
        self.lib.damper_initial_state(ctypes.byref(self.m), x, current, buf)
        return list(buf[:self.n_states])

    def call(self, name, state, *args):
        return getattr(self.lib, name)(ctypes.byref(self.m), self._buf(state), *args)

    def derivative(self, state, x, v, current):
        out = (D * MAX_STATES)()
        self.lib.damper_derivative(ctypes.byref(self.m), self._buf(state), x, v, current, out)
        return list(out[:self.n_states])

    def state_jacobian(self, state, x, v, current):
        n = self.n_states
        out = (D * (MAX_STATES * MAX_STATES))()
        self.lib.damper_state_jacobian(ctypes.byref(self.m), self._buf(state), x, v, current, out)
        return [list(out[i * n:(i + 1) * n]) for i in range(n)]

    def derivative_current_gradient(self, state, x, v, current):
        out = (D * MAX_STATES)()
        self.lib.damper_derivative_current_gradient(ctypes.byref(self.m), self._buf(state), x, v, current, out)
        return list(out[:self.n_states])

    def max_stable_step(self, state, x, v, current, mass=None):
        step = D()
        message = ctypes.create_string_buffer(MESSAGE)
        if self.lib.damper_max_stable_step(ctypes.byref(self.m), self._buf(state), x, v, current,
                                           None if mass is None else ctypes.byref(D(mass)), ctypes.byref(step),
                                           message, MESSAGE):
            raise ValueError(message.value.decode())
        return step.value

    def advance(self, state, x0, v, current, h, max_internal_step):
        count = ctypes.c_long()
        message = ctypes.create_string_buffer(MESSAGE)
        if self.lib.damper_substeps(h, max_internal_step, MAX_SUBSTEPS_PER_STEP, ctypes.byref(count), message,
                                    MESSAGE):
            raise ValueError(message.value.decode())
        buf = self._buf(state)
        self.lib.damper_advance(ctypes.byref(self.m), buf, x0, v, current, h, count.value)
        return list(buf[:self.n_states])


def python_advance(model, state, x0, v, current, h, max_internal_step):
    """fmus/Damper/slave.py's Damper.advance: RK4 sub-steps with x(t) = x0 + v*t, current held."""
    if not model.n_states:
        return state
    n = max(1, math.ceil(h / max_internal_step - 1e-9))
    sub = h / n
    for i in range(n):
        base = x0 + v * i * sub
        state = rk4_step(state, sub, lambda tl, s, base=base: model.derivative(s, base + v * tl, v, current))
    return state


def relative_difference(native: float, python: float) -> float:
    if native == python:
        return 0.0
    return abs(native - python) / max(abs(python), 1e-300)


# --------------------------------------------------------------------------- the cases

DAMPER_SETS = sorted(available_sets("damper"))
LAGS = {"no-lag": 0.0, "lag-10ms": 0.01}
# exact sign (eps = 0) for the two variants that smooth a sign
EXACT_SIGN = {"damper-tanh-reading-a": "tanh.sign_smoothing", "damper-bingham-reading-a": "bingham.sign_smoothing"}


def case_values(set_name: str, lag: float, exact_sign: bool = False) -> tuple[str, dict]:
    pset = load_parameter_set(set_name)
    values = dict(pset.values, **{dm.LAG_KEY: lag})
    if exact_sign:
        values[EXACT_SIGN[set_name]] = 0.0
    return pset.variant, values


CASES = [(s, lag, False) for s in DAMPER_SETS for lag in LAGS] + \
        [(s, lag, True) for s in EXACT_SIGN for lag in LAGS]
CASE_IDS = [f"{s}-{lag}" + ("-exact-sign" if exact else "") for s, lag, exact in CASES]


def models(lib, set_name, lag, exact):
    variant, values = case_values(set_name, LAGS[lag], exact)
    return dm.make_damper(variant, values), Native(lib, variant, values)


def test_the_ctypes_mirror_has_the_c_layout(native_physics):
    assert native_physics.test_sizeof_damper_params() == ctypes.sizeof(DamperParams)
    assert native_physics.test_sizeof_damper_model() == ctypes.sizeof(DamperModel)


def test_every_damper_set_in_models_is_a_case():
    assert {s for s, _, _ in CASES} == set(available_sets("damper")) and len(DAMPER_SETS) >= 6


GRID_X = [-0.05, -0.004, -1e-4, -1e-6, -0.0, 0.0, 1e-6, 1e-4, 0.004, 0.05]
GRID_V = [-1.5, -0.3, -0.01, -1e-4, 0.0, 1e-4, 0.01, 0.3, 1.5]
GRID_I = [0.0, 0.05, 0.1, 0.15, 0.25, 0.3]


def grid_states(model, rng) -> list[list[float]]:
    """Initial states at a few operating points plus random perturbations (Bouc-Wen z, y, u; lag i_eff)."""
    states = [model.initial_state(x, i) for x in (0.0, 0.004) for i in (0.0, 0.3)]
    for _ in range(4):
        s = list(model.initial_state(rng.uniform(-0.01, 0.01), rng.uniform(0.0, 0.3)))
        if model.n_states >= 3:
            s[0] = rng.uniform(-0.02, 0.02)
            s[2] = rng.uniform(0.0, 1.5)
        states.append(s)
    return states


@pytest.mark.parametrize("set_name, lag, exact", CASES, ids=CASE_IDS)
def test_force_gradients_and_derivative_match_python_on_a_grid(native_physics, set_name, lag, exact):
    py, c = models(native_physics, set_name, lag, exact)
    assert c.n_states == py.n_states
    rng = random.Random(8)
    worst = 0.0
    for state in grid_states(py, rng):
        for x in GRID_X:
            for v in GRID_V:
                for i in GRID_I:
                    pairs = [
                        (c.call("damper_force", state, x, v, i), py.force(state, x, v, i)),
                        (c.call("damper_force_velocity_gradient", state, x, v, i),
                         py.force_velocity_gradient(state, x, v, i)),
                        (c.call("damper_force_displacement_gradient", state, x, v, i),
                         py.force_displacement_gradient(state, x, v, i)),
                        (c.call("damper_effective_current", state, i), py.effective_current(state, i)),
                    ]
                    pairs += list(zip(c.derivative(state, x, v, i), py.derivative(state, x, v, i)))
                    for native, python in pairs:
                        worst = max(worst, relative_difference(native, python))
    assert worst <= PARITY


@pytest.mark.parametrize("set_name, lag, exact", CASES, ids=CASE_IDS)
def test_jacobian_current_gradient_and_stable_step_hint_match_python(native_physics, set_name, lag, exact):
    py, c = models(native_physics, set_name, lag, exact)
    rng = random.Random(9)
    worst = 0.0
    for state in grid_states(py, rng):
        for x in GRID_X[::3]:
            for v in GRID_V:
                for i in GRID_I[::2]:
                    rows_py, rows_c = py.state_jacobian(state, x, v, i), c.state_jacobian(state, x, v, i)
                    assert len(rows_c) == len(rows_py)
                    pairs = [p for rc, rp in zip(rows_c, rows_py) for p in zip(rc, rp)]
                    pairs += list(zip(c.derivative_current_gradient(state, x, v, i),
                                      py.derivative_current_gradient(state, x, v, i)))
                    for mass in (None, 50.7, 1e-3):
                        pairs.append((c.max_stable_step(state, x, v, i, mass), py.max_stable_step(state, x, v, i, mass)))
                    for native, python in pairs:
                        worst = max(worst, relative_difference(native, python))
    assert worst <= PARITY


def test_stable_step_hint_with_complex_eigenvalues_matches_python(native_physics):
    """States where the Bouc-Wen z-y block has complex eigenvalues (cmath.sqrt of a negative number): rare
    with the published set, so a stiffer k0 and a seeded search for them."""
    values = dict(dm.default_parameters("bouc_wen"), **{"bouc_wen.k0": 1e5})
    py, c = dm.make_damper("bouc_wen", values), Native(native_physics, "bouc_wen", values)
    rng = random.Random(1)
    found = 0
    for _ in range(20000):
        state = [rng.uniform(-0.02, 0.02), rng.uniform(-0.01, 0.01), rng.uniform(0.0, 1.5)]
        x, v = rng.uniform(-0.01, 0.01), rng.uniform(-0.3, 0.3)
        j = py.state_jacobian(state, x, v, 0.1)
        tr, det = j[0][0] + j[1][1], j[0][0] * j[1][1] - j[0][1] * j[1][0]
        if tr * tr / 4.0 - det < 0.0:
            found += 1
            assert c.max_stable_step(state, x, v, 0.1) == py.max_stable_step(state, x, v, 0.1)
        if found == 10:
            break
    assert found == 10


@pytest.mark.parametrize("mass", [0.0, -1.0, math.nan, math.inf])
def test_stable_step_hint_refuses_a_bad_mass_with_the_python_message(native_physics, mass):
    values = dm.default_parameters("bouc_wen")
    py, c = dm.make_damper("bouc_wen", values), Native(native_physics, "bouc_wen", values)
    state = py.initial_state(0.0, 0.1)
    with pytest.raises(ValueError) as exc:
        py.max_stable_step(state, 0.0, 0.1, 0.1, mass)
    with pytest.raises(ValueError) as native:
        c.max_stable_step(state, 0.0, 0.1, 0.1, mass)
    assert str(native.value) == str(exc.value)


@pytest.mark.parametrize("set_name, lag, exact", CASES, ids=CASE_IDS)
def test_initial_state_matches_python(native_physics, set_name, lag, exact):
    py, c = models(native_physics, set_name, lag, exact)
    for x in (-0.01, 0.0, 0.02):
        for i in (0.0, 0.12, 0.3):
            assert c.initial_state(x, i) == py.initial_state(x, i)


@pytest.mark.parametrize("set_name, lag, exact", CASES, ids=CASE_IDS)
def test_random_input_sequence_over_many_steps_matches_the_python_slave(native_physics, set_name, lag, exact):
    """300 communication steps of 1 ms (20 RK4 sub-steps each at the default 5e-5 s): the outputs the
    slave publishes (force, dF/dv, applied current, with the clamp) and the internal states."""
    py, c = models(native_physics, set_name, lag, exact)
    rng = random.Random(2019)
    h, max_step, current_max = 1e-3, 5e-5, 0.3
    x = 0.0
    s_py = py.initial_state(x, 0.0)
    s_c = c.initial_state(x, 0.0)
    worst = 0.0
    for _ in range(300):
        v = rng.uniform(-0.4, 0.4)
        command = rng.uniform(-0.05, 0.35)
        current_py = min(max(command, 0.0), current_max)
        current_c = native_physics.damper_clamp_current(command, current_max)
        assert current_c == current_py
        outputs = [(c.call("damper_force", s_c, x, v, current_c), py.force(s_py, x, v, current_py)),
                   (c.call("damper_force_velocity_gradient", s_c, x, v, current_c),
                    py.force_velocity_gradient(s_py, x, v, current_py)),
                   (c.call("damper_effective_current", s_c, current_c), py.effective_current(s_py, current_py))]
        for native, python in outputs:
            assert math.isfinite(python)
            worst = max(worst, relative_difference(native, python))
        s_py = python_advance(py, s_py, x, v, current_py, h, max_step)
        s_c = c.advance(s_c, x, v, current_c, h, max_step)
        for native, python in zip(s_c, s_py):
            worst = max(worst, relative_difference(native, python))
        x = max(-0.05, min(0.05, x + v * h))
    assert worst <= PARITY


@pytest.mark.parametrize("h, max_step", [(1e-3, 5e-5), (1e-3, 3e-4), (2.5e-4, 5e-5), (1e-4, 1.0),
                                         (0.0503, 5e-5), (1e-3, math.inf)],
                         ids=["20", "ceil-4", "exact-5", "one", "1006", "inf-step"])
def test_substep_count_is_the_slave_formula(native_physics, h, max_step):
    count = ctypes.c_long()
    message = ctypes.create_string_buffer(MESSAGE)
    assert native_physics.damper_substeps(h, max_step, MAX_SUBSTEPS_PER_STEP, ctypes.byref(count), message,
                                          MESSAGE) == 0
    assert count.value == max(1, math.ceil(h / max_step - 1e-9))


def test_substep_count_above_the_limit_is_refused_naming_the_bound(native_physics):
    count = ctypes.c_long()
    message = ctypes.create_string_buffer(MESSAGE)
    h = 1.0
    max_step = h / (MAX_SUBSTEPS_PER_STEP + 10)
    assert native_physics.damper_substeps(h, max_step, MAX_SUBSTEPS_PER_STEP, ctypes.byref(count), message,
                                          MESSAGE) != 0
    assert f"MAX_SUBSTEPS_PER_STEP = {MAX_SUBSTEPS_PER_STEP}" in message.value.decode()
    assert native_physics.damper_substeps(1e300, 1e-300, MAX_SUBSTEPS_PER_STEP, ctypes.byref(count), message,
                                          MESSAGE) != 0


@pytest.mark.parametrize("command", [-1.0, -1e-9, -0.0, 0.0, 0.1, 0.3, 0.30000000000000004, 5.0, math.inf,
                                     -math.inf])
def test_current_clamp_is_python_min_max(native_physics, command):
    native = native_physics.damper_clamp_current(command, 0.3)
    python = min(max(command, 0.0), 0.3)
    assert native == python and math.copysign(1.0, native) == math.copysign(1.0, python)


def test_bouc_wen_command_voltage_is_volts_per_amp_times_current(native_physics):
    values = dm.default_parameters("bouc_wen")
    c = Native(native_physics, "bouc_wen", values)
    py = dm.make_damper("bouc_wen", values)
    for i in (0.0, 0.07, 0.3):
        assert native_physics.damper_command_voltage(ctypes.byref(c.m), i) == py.command_voltage(i)


def test_non_finite_force_is_reported_with_the_python_message(native_physics):
    values = dm.default_parameters("linear")
    c = Native(native_physics, "linear", values)
    py = dm.make_damper("linear", values)
    x, v, i = 0.001, 1e306, 0.1
    with pytest.raises(ValueError) as exc:
        py.force([], x, v, i)
    force = c.call("damper_force", [], x, v, i)
    message = ctypes.create_string_buffer(MESSAGE)
    assert native_physics.damper_check_force(ctypes.byref(c.m), force, x, v, i, message, MESSAGE) != 0
    assert message.value.decode() == str(exc.value)
    assert native_physics.damper_check_force(ctypes.byref(c.m), 1.0, x, v, i, message, MESSAGE) == 0


# --------------------------------------------------------------------------- parameter checks

def bad_parameter_cases():
    """(variant, key, value): every constructor check of damper.py broken once, plus non-finite values."""
    cases = []
    for key in ("tanh.c0_0", "tanh.alpha_0", "tanh.beta", "tanh.sign_smoothing"):
        cases.append(("tanh", key, -1.0))
    for key in ("bingham.c0_0", "bingham.fc_0", "bingham.sign_smoothing"):
        cases.append(("bingham", key, -0.5))
    cases.append(("linear", "linear.c", -1500.0))
    for key in ("c0a", "c1a", "eta"):
        cases.append(("bouc_wen", f"bouc_wen.{key}", 0.0))
    for key in ("c0b", "c1b", "alpha_a", "alpha_b", "k0", "k1", "volts_per_amp"):
        cases.append(("bouc_wen", f"bouc_wen.{key}", -1e-3))
    cases.append(("bouc_wen", "bouc_wen.n", 0.5))
    for variant in DAMPER_VARIANTS:
        keys = [k for k in dm.default_parameters(variant) if k != dm.LAG_KEY]
        cases.append((variant, keys[-1], math.nan))
        cases.append((variant, keys[0], math.inf))
        cases.append((variant, dm.LAG_KEY, -0.01))
        cases.append((variant, dm.LAG_KEY, math.nan))
    # first failing check wins, in the Python order (c1a is checked before c0b)
    cases.append(("bouc_wen", "bouc_wen.c0b", -1.0))
    return cases


BAD = bad_parameter_cases()


@pytest.mark.parametrize("variant, key, value", BAD, ids=[f"{v}-{k}={x!r}" for v, k, x in BAD])
def test_bad_parameter_gives_the_python_message(native_physics, variant, key, value):
    values = dict(dm.default_parameters(variant), **{key: value})
    with pytest.raises(ValueError) as exc:
        dm.make_damper(variant, values)
    with pytest.raises(ValueError) as native:
        Native(native_physics, variant, values)
    assert str(native.value) == str(exc.value)


def test_two_failing_checks_report_the_first_in_python_order(native_physics):
    values = dict(dm.default_parameters("bouc_wen"), **{"bouc_wen.c0b": -1.0, "bouc_wen.c1a": 0.0})
    with pytest.raises(ValueError) as exc:
        dm.make_damper("bouc_wen", values)
    with pytest.raises(ValueError) as native:
        Native(native_physics, "bouc_wen", values)
    assert str(native.value) == str(exc.value) and "c1a" in str(exc.value)


@pytest.mark.parametrize("name", ["tanh", "bouc_wen", "bingham", "linear", "spencer", "", "it's"])
def test_variant_names_and_the_unknown_variant_message(native_physics, name):
    variant = ctypes.c_int(-1)
    message = ctypes.create_string_buffer(MESSAGE)
    status = native_physics.damper_variant_from_name(name.encode(), ctypes.byref(variant), message, MESSAGE)
    if name in dm.VARIANTS:
        assert status == 0 and variant.value == DAMPER_VARIANTS[name]
    else:
        with pytest.raises(ValueError) as exc:
            dm.make_damper(name, {})
        assert status != 0 and message.value.decode() == str(exc.value)


def test_worst_parity_figures(native_physics, capsys):
    """Measures (and prints with -s) the worst relative difference per case over the random sequence."""
    rows = []
    for set_name, lag, exact in CASES:
        py, c = models(native_physics, set_name, lag, exact)
        rng = np.random.default_rng(1)
        s_py, s_c = py.initial_state(0.0, 0.0), c.initial_state(0.0, 0.0)
        worst = 0.0
        for _ in range(50):
            x, v, i = rng.uniform(-0.02, 0.02), rng.uniform(-0.4, 0.4), rng.uniform(0.0, 0.3)
            worst = max(worst, relative_difference(c.call("damper_force", s_c, x, v, i), py.force(s_py, x, v, i)))
            s_py = python_advance(py, s_py, x, v, i, 1e-3, 5e-5)
            s_c = c.advance(s_c, x, v, i, 1e-3, 5e-5)
            worst = max([worst] + [relative_difference(a, b) for a, b in zip(s_c, s_py)])
        rows.append((f"{set_name}-{lag}" + ("-exact-sign" if exact else ""), worst))
    with capsys.disabled():
        for name, worst in rows:
            print(f"\n  damper parity {name}: worst relative difference {worst:.3g}", end="")
    assert max(w for _, w in rows) <= PARITY


# --------------------------------------------------------------------------- generated defaults header

DEFAULTS_HEADER = PHYSICS / "damper_defaults.h"


def damper_defaults_header() -> str:
    """``native/physics/damper_defaults.h``: ``damper.default_parameters("tanh")`` as a C initializer.

    The Controller's continuous skyhook inverts this model (control.py ``SkyhookContinuous._setup``), and a
    native FMU carries no models/ folder, so the values are compiled in. Regenerate with
    ``.venv/bin/python tests/test_native_physics_damper.py`` after editing the default tanh set.
    """
    values = dm.default_parameters("tanh")

    def triple(stem):
        return "{" + ", ".join(repr(float(values[f"tanh.{stem}_{k}"])) for k in range(3)) + "}"

    fields = [triple(s) for s in ("c0", "k0", "alpha", "nu")] + \
        [repr(float(values[f"tanh.{k}"])) for k in ("beta", "f0", "sign_smoothing")]
    return "\n".join([
        f"/* damper_defaults.h: damper.default_parameters(\"tanh\") ({dm.DEFAULT_SETS['tanh']}.toml in models/),",
        " * the damper the Controller's continuous skyhook inverts (control.py SkyhookContinuous._setup).",
        " * Generated by tests/test_native_physics_damper.py (run it as a script); a test fails when stale. */",
        "#ifndef MRCOSIM_PHYSICS_DAMPER_DEFAULTS_H",
        "#define MRCOSIM_PHYSICS_DAMPER_DEFAULTS_H",
        "",
        "/* damper_tanh_params: c0, k0, alpha, nu (each p_0, p_1, p_2), beta, f0, sign_smoothing */",
        "#define DAMPER_TANH_DEFAULT_PARAMS {" + ", ".join(fields) + "}",
        f"#define DAMPER_TANH_DEFAULT_LAG_TIME_CONSTANT {float(values.get(dm.LAG_KEY, 0.0))!r}",
        "",
        "#endif",
        "",
    ])


def test_damper_defaults_header_is_generated_from_the_default_tanh_set():
    assert DEFAULTS_HEADER.read_text(encoding="utf-8") == damper_defaults_header(), \
        "native/physics/damper_defaults.h is stale: run .venv/bin/python tests/test_native_physics_damper.py"


if __name__ == "__main__":
    DEFAULTS_HEADER.write_text(damper_defaults_header(), encoding="utf-8")
    print(f"wrote {DEFAULTS_HEADER}")
