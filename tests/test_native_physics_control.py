"""Parity of the native control laws and fuzzy engine (native/physics/control.c, fuzzy.c) with the Python
specification (src/mrcosim/physics/control.py, fuzzy.py).

Same test library as tests/test_native_physics_damper.py (one session build,
same flags, called through ctypes in this process, so the same libm: agreement
is expected bit for bit; the contract is 1e-12 relative). Every one of the nine
laws with the defaults, the tuned fuzzy sets of models/, the three readings of
Table 2's cell printed "L", constant and separately quantised Kc, current
ranges other than the default; on grids through every membership breakpoint
and beyond the universes, and on seeded random inputs. The parameter checks
give the Python messages word for word.
"""
from __future__ import annotations

import ctypes
import math
import random

import pytest

from mrcosim.physics import control as ctl
from mrcosim.physics import damper as dm
from mrcosim.physics.params import load_parameter_set
from test_native_physics_damper import (MESSAGE, PARITY, DamperParams, damper_params,  # noqa: F401
                                        native_physics, relative_difference)

D = ctypes.c_double
CONTROL_VARIANTS = list(ctl.VARIANTS)   # the C enum follows this order


class ControlParams(ctypes.Structure):
    _fields_ = [("variant", ctypes.c_int), ("i_min", D), ("i_max", D), ("passive_current", D),
                ("fuzzy_k_velocity", D), ("fuzzy_k_acceleration", D), ("fuzzy_rule_pb_pb", ctypes.c_char_p),
                ("fuzzy_output_gain", D), ("improved_fuzzy_k_velocity", D), ("improved_fuzzy_k_acceleration", D),
                ("improved_fuzzy_kc_min", D), ("improved_fuzzy_kc_max", D), ("skyhook_c_sky", D),
                ("skyhook_tolerance", D), ("hybrid_weight", D), ("sh_add_alpha", D), ("inverse", DamperParams)]


class ControlInputs(ctypes.Structure):
    _fields_ = [(name, D) for name in ("body_acceleration", "body_velocity", "wheel_velocity",
                                       "suspension_deflection", "suspension_velocity")]


@pytest.fixture(scope="module")
def lib(native_physics):
    P, model = ctypes.POINTER, ctypes.c_void_p
    sig = {
        "control_init": (ctypes.c_int, [model, P(ControlParams), ctypes.c_char_p, ctypes.c_size_t]),
        "control_current": (ctypes.c_int, [model, P(ControlInputs), P(D), ctypes.c_char_p, ctypes.c_size_t]),
        "control_fuzzy_level": (ctypes.c_int, [model, P(ControlInputs), P(D), ctypes.c_char_p, ctypes.c_size_t]),
        "control_kc": (ctypes.c_int, [model, P(ControlInputs), P(D), ctypes.c_char_p, ctypes.c_size_t]),
        "control_check_inputs": (ctypes.c_int, [P(ControlInputs), ctypes.c_char_p, ctypes.c_size_t]),
        "control_variant_from_name": (ctypes.c_int, [ctypes.c_char_p, P(ctypes.c_int), ctypes.c_char_p,
                                                     ctypes.c_size_t]),
    }
    for name, (res, args) in sig.items():
        fn = getattr(native_physics, name)
        fn.restype, fn.argtypes = res, args
    return native_physics


class NativeController:
    """A native controller built from the same dotted keys as ``make_controller`` (defaults merged)."""

    def __init__(self, lib, variant: str, overrides: dict | None = None):
        values = dict(ctl.default_parameters(), **(overrides or {}))
        p = ControlParams()
        p.variant = CONTROL_VARIANTS.index(variant)
        for key, value in values.items():
            if key == "fuzzy.rule_pb_pb":
                self._rule = str(value).encode()   # kept alive for the init call
                p.fuzzy_rule_pb_pb = self._rule
            else:
                setattr(p, key.replace(".", "_"), value)
        # the continuous skyhook inverts the 'tanh' defaults (control.py SkyhookContinuous._setup)
        inverse = dict(dm.default_parameters("tanh"))
        for key, value in values.items():
            if key.startswith(ctl.INVERSE_PREFIX):
                inverse[key[len(ctl.INVERSE_PREFIX):]] = value
        p.inverse = damper_params("tanh", inverse)
        self.lib = lib
        size = lib.test_sizeof_control_model()
        self.m = (D * (size // 8 + 1))()
        message = ctypes.create_string_buffer(MESSAGE)
        if lib.control_init(self.m, ctypes.byref(p), message, MESSAGE):
            raise ValueError(message.value.decode())

    def _call(self, name, u: ctl.ControllerInputs) -> float:
        out = D()
        message = ctypes.create_string_buffer(MESSAGE)
        inputs = ControlInputs(u.body_acceleration, u.body_velocity, u.wheel_velocity, u.suspension_deflection,
                               u.suspension_velocity)
        if getattr(self.lib, name)(self.m, ctypes.byref(inputs), ctypes.byref(out), message, MESSAGE):
            raise ValueError(message.value.decode())
        return out.value

    def current(self, u):
        return self._call("control_current", u)

    def level(self, u):
        return self._call("control_fuzzy_level", u)

    def kc(self, u):
        return self._call("control_kc", u)


def tuned(name: str) -> dict:
    return dict(load_parameter_set(name).values)


# (case id, variant, overrides)
CASES = [(v, v, {}) for v in CONTROL_VARIANTS] + [
    ("fuzzy-tuned", "fuzzy", tuned("controller-fuzzy-tuned")),
    ("improved_fuzzy-tuned", "improved_fuzzy", tuned("controller-improved-fuzzy-tuned")),
    ("fuzzy-L-as-S", "fuzzy", {"fuzzy.rule_pb_pb": "S"}),
    ("fuzzy-L-as-M", "fuzzy", {"fuzzy.rule_pb_pb": "M"}),
    ("fuzzy-gain-1.7-range-0.05-0.25", "fuzzy", {"fuzzy.output_gain": 1.7, "i_min": 0.05, "i_max": 0.25}),
    ("improved_fuzzy-constant-kc", "improved_fuzzy", {"improved_fuzzy.kc_min": 1.3, "improved_fuzzy.kc_max": 1.3}),
    ("improved_fuzzy-own-factors", "improved_fuzzy", {"improved_fuzzy.k_acceleration": -0.9,
                                                      "improved_fuzzy.k_velocity": 5.0,
                                                      "improved_fuzzy.kc_min": 0.3}),
    ("passive-0.2A", "passive", {"passive.current": 0.2}),
    ("passive-above-i_max", "passive", {"passive.current": 0.5}),
    ("hybrid-0.8", "hybrid", {"hybrid.weight": 0.8, "i_min": 0.02}),
    ("sh_add-alpha-0", "sh_add", {"sh_add.alpha": 0.0}),
    ("skyhook_continuous-c1500-tol1e-9", "skyhook_continuous", {"skyhook.c_sky": 1500.0, "skyhook.tolerance": 1e-9}),
    ("skyhook_continuous-reading-b", "skyhook_continuous",
     {ctl.INVERSE_PREFIX + k: v for k, v in load_parameter_set("damper-tanh-reading-b").values.items()}),
    ("skyhook_continuous-range-0.05-0.25", "skyhook_continuous", {"i_min": 0.05, "i_max": 0.25}),
]
CASE_IDS = [c[0] for c in CASES]


def test_every_law_is_a_case():
    assert {variant for _, variant, _ in CASES} == set(ctl.VARIANTS) and len(ctl.VARIANTS) == 9


def input_grid(k_acc: float, k_vel: float) -> list[ctl.ControllerInputs]:
    """Every membership breakpoint of both scaled inputs (and beyond the universe) crossed with signs of the
    body and wheel velocities and a few deflections."""
    scaled = [-1.7, -1.0, -0.75, -0.5, -0.3, -0.0, 0.0, 0.1, 0.25, 0.5, 0.6, 1.0, 3.0]
    accs = [s / k_acc for s in scaled]
    vels = [s / k_vel for s in scaled]
    out = []
    for acc in accs:
        for zd in vels:
            for zs_d in (-0.3, -0.02, 0.0, 0.05, 0.4):
                for x in (-0.01, 0.0, 0.003):
                    out.append(ctl.ControllerInputs(acc, zs_d, zs_d - zd, x, zd))
    return out


def random_inputs(seed: int, n: int) -> list[ctl.ControllerInputs]:
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        zs_d, zu_d = rng.gauss(0.0, 0.15), rng.gauss(0.0, 0.4)
        out.append(ctl.ControllerInputs(rng.gauss(0.0, 1.5), zs_d, zu_d, rng.gauss(0.0, 0.01), zs_d - zu_d))
    return out


def scale_factors(variant: str, overrides: dict) -> tuple[float, float]:
    p = dict(ctl.default_parameters(), **overrides)
    return p["fuzzy.k_acceleration"], p["fuzzy.k_velocity"]


@pytest.mark.parametrize("case, variant, overrides", CASES, ids=CASE_IDS)
def test_current_matches_python_on_a_breakpoint_grid_and_random_inputs(lib, case, variant, overrides):
    py = ctl.make_controller(variant, overrides)
    c = NativeController(lib, variant, overrides)
    inputs = input_grid(*scale_factors(variant, overrides)) + random_inputs(8, 1000)
    worst = 0.0
    for u in inputs:
        native, python = c.current(u), py.current(u)
        assert py.i_min <= native <= py.i_max
        worst = max(worst, relative_difference(native, python))
    assert worst <= PARITY


@pytest.mark.parametrize("case, variant, overrides",
                         [c for c in CASES if c[1] in ("fuzzy", "improved_fuzzy")],
                         ids=[c[0] for c in CASES if c[1] in ("fuzzy", "improved_fuzzy")])
def test_fuzzy_level_and_kc_match_python(lib, case, variant, overrides):
    py = ctl.make_controller(variant, overrides)
    c = NativeController(lib, variant, overrides)
    worst = 0.0
    for u in input_grid(*scale_factors(variant, overrides)) + random_inputs(9, 1000):
        worst = max(worst, relative_difference(c.level(u), py.level(u)))
        if variant == "improved_fuzzy":
            worst = max(worst, relative_difference(c.kc(u), py.kc(u)))
    assert worst <= PARITY


def test_random_sequence_over_many_steps_every_law_bit_identical(lib, capsys):
    """One seeded sequence of 2000 samples through every case; prints the worst difference per case (-s)."""
    inputs = random_inputs(2019, 2000)
    rows = []
    for case, variant, overrides in CASES:
        py = ctl.make_controller(variant, overrides)
        c = NativeController(lib, variant, overrides)
        rows.append((case, max(relative_difference(c.current(u), py.current(u)) for u in inputs)))
    with capsys.disabled():
        for case, worst in rows:
            print(f"\n  control parity {case}: worst relative difference {worst:.3g}", end="")
    assert max(w for _, w in rows) <= PARITY


# --------------------------------------------------------------------------- parameter checks

BAD = [
    ("passive", {"i_min": math.nan}),
    ("passive", {"i_max": math.inf}),
    ("passive", {"i_min": -0.1}),
    ("add", {"i_max": 0.0}),
    ("groundhook", {"i_min": 0.2, "i_max": 0.2}),
    ("passive", {"passive.current": math.nan}),
    ("fuzzy", {"fuzzy.k_acceleration": 0.0}),
    ("fuzzy", {"fuzzy.k_velocity": 0.0}),
    ("fuzzy", {"fuzzy.k_velocity": math.nan}),
    ("fuzzy", {"fuzzy.output_gain": -1.0}),
    ("fuzzy", {"fuzzy.output_gain": math.inf}),
    ("fuzzy", {"fuzzy.rule_pb_pb": "L"}),
    ("fuzzy", {"fuzzy.rule_pb_pb": ""}),
    ("fuzzy", {"fuzzy.rule_pb_pb": "it's"}),
    ("improved_fuzzy", {"fuzzy.rule_pb_pb": "X"}),
    ("improved_fuzzy", {"improved_fuzzy.k_acceleration": 0.0}),
    ("improved_fuzzy", {"improved_fuzzy.k_velocity": 0.0}),
    ("improved_fuzzy", {"improved_fuzzy.kc_min": -0.5}),
    ("improved_fuzzy", {"improved_fuzzy.kc_max": -0.5}),
    ("improved_fuzzy", {"improved_fuzzy.kc_min": 1.5, "improved_fuzzy.kc_max": 1.0}),
    ("improved_fuzzy", {"improved_fuzzy.kc_min": -1.0, "improved_fuzzy.kc_max": math.nan}),
    ("skyhook_continuous", {"skyhook.c_sky": -1.0}),
    ("skyhook_continuous", {"skyhook.tolerance": 0.0}),
    ("skyhook_continuous", {"skyhook.tolerance": math.nan}),
    ("skyhook_continuous", {ctl.INVERSE_PREFIX + "lag.time_constant": 0.01}),
    ("skyhook_continuous", {ctl.INVERSE_PREFIX + "tanh.beta": -1.0}),
    ("skyhook_continuous", {ctl.INVERSE_PREFIX + "tanh.f0": math.nan}),
    ("hybrid", {"hybrid.weight": 1.5}),
    ("hybrid", {"hybrid.weight": -0.0001}),
    ("sh_add", {"sh_add.alpha": -1.0}),
    ("sh_add", {"sh_add.alpha": math.inf}),
]


@pytest.mark.parametrize("variant, overrides", BAD, ids=[f"{v}-{o!r}" for v, o in BAD])
def test_bad_parameter_gives_the_python_message(lib, variant, overrides):
    with pytest.raises(ValueError) as exc:
        ctl.make_controller(variant, overrides)
    with pytest.raises(ValueError) as native:
        NativeController(lib, variant, overrides)
    assert str(native.value) == str(exc.value)


def test_parameters_a_variant_does_not_read_are_not_checked(lib):
    """As in Python: the skyhook on-off law ignores a broken fuzzy factor."""
    overrides = {"fuzzy.k_velocity": 0.0, "hybrid.weight": 7.0}
    assert ctl.make_controller("skyhook_onoff", overrides) is not None
    assert NativeController(lib, "skyhook_onoff", overrides) is not None


@pytest.mark.parametrize("name", CONTROL_VARIANTS + ["skyhook", "Fuzzy"])
def test_variant_names_and_the_unknown_variant_message(lib, name):
    variant = ctypes.c_int(-1)
    message = ctypes.create_string_buffer(MESSAGE)
    status = lib.control_variant_from_name(name.encode(), ctypes.byref(variant), message, MESSAGE)
    if name in ctl.VARIANTS:
        assert status == 0 and variant.value == CONTROL_VARIANTS.index(name)
    else:
        with pytest.raises(ValueError) as exc:
            ctl.make_controller(name)
        assert status != 0 and message.value.decode() == str(exc.value)


@pytest.mark.parametrize("field", [f[0] for f in ControlInputs._fields_])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
def test_non_finite_input_gives_the_python_message(lib, field, bad):
    values = dict(body_acceleration=0.1, body_velocity=0.2, wheel_velocity=0.0, suspension_deflection=0.0,
                  suspension_velocity=0.2)
    values[field] = bad
    with pytest.raises(ValueError) as exc:
        ctl.ControllerInputs(**values)
    message = ctypes.create_string_buffer(MESSAGE)
    assert lib.control_check_inputs(ctypes.byref(ControlInputs(**values)), message, MESSAGE) != 0
    assert message.value.decode() == str(exc.value)


def test_skyhook_inversion_with_a_non_finite_force_fails_like_python(lib):
    u = ctl.ControllerInputs(0.0, 1e306, 0.0, 0.0, 1e306)
    py = ctl.make_controller("skyhook_continuous")
    with pytest.raises(ValueError) as exc:
        py.current(u)
    with pytest.raises(ValueError) as native:
        NativeController(lib, "skyhook_continuous").current(u)
    assert str(native.value) == str(exc.value)


def test_tolerance_too_small_for_a_finite_bisection_is_refused_naming_it(lib):
    """(i_max - i_min)/tolerance overflows: Python's math.ceil raises OverflowError (not ValueError, so the
    Python FMU reports fmi2Fatal: a spec defect, reported); the native flavour refuses the parameter."""
    overrides = {"skyhook.tolerance": 1e-310}
    with pytest.raises(OverflowError):
        ctl.make_controller("skyhook_continuous", overrides)
    with pytest.raises(ValueError, match=r"^controller parameter 'skyhook.tolerance' must be large enough .* "
                                         r"got 1e-310$"):
        NativeController(lib, "skyhook_continuous", overrides)
