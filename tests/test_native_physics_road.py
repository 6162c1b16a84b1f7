"""Native road physics (src/mrcosim/native/physics/road.c, rng.c, support.c) against the Python
specification mrcosim.physics.road, through ctypes on a host build (tests/_native_physics.py).

The generator must be CPython's random.Random bit for bit (one seed, one road in both flavours);
the profiles must give the Python values to 1e-12 relative (bit-identical is what the shared
arithmetic and libm give here); validation must give the Python messages.
"""
from __future__ import annotations

import ctypes
import math
import os
import random
import struct
from pathlib import Path

import pytest

from _native_physics import Allocator, RoadParameters, compile_library, relative_difference
from mrcosim.physics import limits, road
from mrcosim.physics.road import make_road

PARITY = 1e-12


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    return compile_library(tmp_path_factory.mktemp("native_road"))


@pytest.fixture()
def no_leak(lib):
    before = lib.harness_live_blocks()
    yield
    assert lib.harness_live_blocks() == before, "native road leaked memory blocks"


class NativeRoad:
    """An MrcRoad built from Road FMU parameters (road.PARAMETERS keys)."""

    def __init__(self, lib, params: dict):
        self.lib = lib
        p = RoadParameters()
        lib.mrc_road_default_parameters(ctypes.byref(p))
        self._keep = []
        for key, value in params.items():
            field = key.replace(".", "_")
            if isinstance(value, str):
                value = value.encode("utf-8")
                self._keep.append(value)
            setattr(p, field, value)
        self.allocator = Allocator()
        lib.harness_allocator(ctypes.byref(self.allocator))
        self.buf = ctypes.create_string_buffer(lib.harness_road_size())
        self.msg = ctypes.create_string_buffer(1024)
        self.live = False
        if lib.mrc_road_init(self.buf, ctypes.byref(p), ctypes.byref(self.allocator), self.msg, 1024) != 0:
            raise ValueError(self.msg.value.decode())
        self.live = True

    @classmethod
    def adopt(cls, lib, buf):
        self = cls.__new__(cls)
        self.lib, self.buf, self.live = lib, buf, True
        self.msg = ctypes.create_string_buffer(1024)
        self.allocator = Allocator()
        lib.harness_allocator(ctypes.byref(self.allocator))
        return self

    def _call(self, fn, x):
        out = ctypes.c_double()
        if fn(self.buf, x, ctypes.byref(out), self.msg, 1024) != 0:
            raise ValueError(self.msg.value.decode())
        return out.value

    def height(self, s):
        return self._call(self.lib.mrc_road_height, s)

    def slope(self, s):
        return self._call(self.lib.mrc_road_slope, s)

    def height_at(self, t):
        return self._call(self.lib.mrc_road_height_at, t)

    def velocity_at(self, t):
        return self._call(self.lib.mrc_road_velocity_at, t)

    def distance(self, t):
        return self.lib.mrc_road_distance(self.buf, t)

    def grid_heights(self, count):
        out = (ctypes.c_double * count)()
        if self.lib.mrc_road_grid_heights(self.buf, count, out, self.msg, 1024) != 0:
            raise ValueError(self.msg.value.decode())
        return list(out)

    def copy(self):
        buf = ctypes.create_string_buffer(self.lib.harness_road_size())
        assert self.lib.mrc_road_copy(buf, self.buf, self.msg, 1024) == 0, self.msg.value
        return NativeRoad.adopt(self.lib, buf)

    def serialize(self) -> bytes:
        size = self.lib.mrc_road_serialized_size(self.buf)
        out = ctypes.create_string_buffer(size)
        assert self.lib.mrc_road_serialize(self.buf, out, size) == 0
        return out.raw

    @classmethod
    def deserialize(cls, lib, data: bytes):
        buf = ctypes.create_string_buffer(lib.harness_road_size())
        self = cls.adopt(lib, buf)
        self.live = False
        if lib.mrc_road_deserialize(buf, data, len(data), ctypes.byref(self.allocator), self.msg, 1024) != 0:
            raise ValueError(self.msg.value.decode())
        self.live = True
        return self

    def free(self):
        if self.live:
            self.lib.mrc_road_free(self.buf)
            self.live = False


# ------------------------------------------------------------------ generator: CPython's random.Random

SEEDS = [0, 1, 2, 12345, 2**31 - 1, -1, -(2**31), 2**32 - 1, 2**32, 2**40 + 7, -(2**63), 2**63 - 1]


def native_rng(lib, seed):
    state = ctypes.create_string_buffer(lib.harness_rng_size())
    lib.mrc_random_seed(state, seed)
    return state


@pytest.mark.parametrize("seed", SEEDS)
def test_uint32_stream_is_cpythons(lib, seed):
    state, ref = native_rng(lib, seed), random.Random(seed)
    native = [lib.mrc_random_uint32(state) for _ in range(2000)]   # > 3 regenerations of the 624 words
    assert native == [ref.getrandbits(32) for _ in range(2000)]


@pytest.mark.parametrize("seed", SEEDS)
def test_random_gauss_uniform_are_cpythons_bit_for_bit(lib, seed):
    state, ref = native_rng(lib, seed), random.Random(seed)
    draws = random.Random(seed ^ 0x5eed)   # which call comes next: gauss pairs interleaved with the rest
    for k in range(3001):
        kind = draws.randrange(4)
        if kind == 0:
            a, b = lib.mrc_random_random(state), ref.random()
        elif kind == 1:
            a, b = lib.mrc_random_uniform(state, -2.5, 7.0), ref.uniform(-2.5, 7.0)
        else:
            a, b = lib.mrc_random_gauss(state, 0.0, 1.0), ref.gauss(0.0, 1.0)
        assert struct.pack("<d", a) == struct.pack("<d", b), f"draw {k} (kind {kind}): {a!r} != {b!r}"


def test_rng_state_is_plain_data(lib):
    """Copying the struct saves the generator (the Road's FMU state relies on it)."""
    state = native_rng(lib, 7)
    for _ in range(5):
        lib.mrc_random_gauss(state, 0.0, 1.0)   # leaves a cached gauss_next
    saved = ctypes.create_string_buffer(state.raw, len(state.raw))
    first = [lib.mrc_random_gauss(state, 0.0, 1.0) for _ in range(700)]
    assert [lib.mrc_random_gauss(saved, 0.0, 1.0) for _ in range(700)] == first


# ------------------------------------------------------------------ helpers: repr and fsum

def _repr_cases():
    rng = random.Random(3)
    values = [0.0, -0.0, 1.0, -1.5, 0.1, 1e16, 1e15, 9999999999999998.0, 1e-4, 1.5e-5, 1e-5, 123456789.125,
              5e-324, 1.7976931348623157e308, 2.2250738585072014e-308, math.inf, -math.inf, math.nan,
              50.0 / 3.6, 0.02, 2.83, 0.011, 1e22, 1e21, 1e-7, 0.3]
    values += [struct.unpack("<d", struct.pack("<Q", rng.getrandbits(64)))[0] for _ in range(300)]
    values += [rng.uniform(-1e3, 1e3) for _ in range(100)] + [float(rng.randrange(10**18)) for _ in range(50)]
    return values


def test_repr_double_is_pythons(lib):
    buf = ctypes.create_string_buffer(64)
    for v in _repr_cases():
        lib.mrc_repr_double(buf, 64, v)
        assert buf.value.decode() == repr(v), f"bits {struct.pack('<d', v).hex()}"


@pytest.mark.parametrize("text", ["", "abc", "it's", 'say "x"', "both ' and \"", "tab\tnew\nline\r",
                                  "back\\slash", "ctrl\x01\x1f\x7f", "C ", "Ä ü"])
def test_repr_string_is_pythons(lib, text):
    buf = ctypes.create_string_buffer(256)
    lib.mrc_repr_string(buf, 256, text.encode())
    assert buf.value.decode() == repr(text)


@pytest.mark.parametrize("case", range(8))
def test_fsum_is_cpythons(lib, case):
    rng = random.Random(case)
    n = rng.choice([1, 2, 10, 200, 1000])
    values = [rng.uniform(-1, 1) * 10.0 ** rng.randint(-20, 20) for _ in range(n)]
    if case % 2:
        values += [-v for v in values[: n // 2]] + [1e-16, 1.0, 1e16]   # cancellations, half-even ties
    arr = (ctypes.c_double * len(values))(*values)
    out = ctypes.c_double()
    assert lib.mrc_fsum(arr, len(values), ctypes.byref(out)) == 0
    assert out.value == math.fsum(values)


# ------------------------------------------------------------------ profiles: values

CASES = {
    "iso8608-default": {"profile": "iso8608"},
    "iso8608-classA-seed0": {"profile": "iso8608", "roughness_class": "A", "seed": 0},
    "iso8608-classH-fine": {"profile": "iso8608", "roughness_class": " h ", "seed": 12345,
                            "iso.spatial_step": 0.005, "iso.cutoff": 0.05, "speed": 30.0,
                            "start_distance": -3.0},
    "iso8608-int32-max-seed": {"profile": "iso8608", "seed": 2**31 - 1, "iso.spatial_step": 0.1},
    "iso8608-int32-min-seed": {"profile": "iso8608", "seed": -(2**31), "speed": 0.0, "start_distance": 5.0},
    "sines-default": {"profile": "iso8608_sines"},
    "sines-count1": {"profile": "iso8608_sines", "sines.count": 1, "seed": 2},
    "sines-classD": {"profile": "iso8608_sines", "roughness_class": "D", "seed": -7, "sines.count": 57,
                     "sines.n_min": 0.05, "sines.n_max": 10.0, "start_distance": 100.0},
    "bump-default": {"profile": "bump"},
    "bump-pothole": {"profile": "bump", "bump.height": -0.08, "bump.length": 0.3, "bump.position": -1.0,
                     "speed": 3.0},
    "sine-default": {"profile": "sine"},
    "sine-short": {"profile": "sine", "sine.amplitude": -0.003, "sine.wavelength": 0.7, "start_distance": 2.0},
}


def _queries(seed: int) -> list[float]:
    """Distances: negative, zero, exact grid points, random, repeated and going back."""
    rng = random.Random(seed)
    qs = [-5.0, -0.0, 0.0, 0.02, 0.04, 1.0, 9.999999, 10.0, 10.5, 11.0, 123.456]
    qs += [j * 0.02 for j in range(0, 400, 7)]
    qs += [rng.uniform(-10.0, 400.0) for _ in range(600)]
    qs += [rng.uniform(0.0, 50.0) for _ in range(100)]      # back over an earlier stretch
    return qs


def assert_same_refusal(python_call, native_call, wording=str):
    """Both flavours refuse; the native message is the Python one (as ``wording`` turns it)."""
    with pytest.raises((ValueError, ArithmeticError)) as py_error:
        python_call()
    with pytest.raises(ValueError) as c_error:
        native_call()
    assert str(c_error.value) == wording(str(py_error.value))
    assert "\n" not in str(c_error.value)


def _worst(pairs):
    return max((relative_difference(a, b) for a, b in pairs), default=0.0)


@pytest.mark.parametrize("case", sorted(CASES))
def test_profile_values_match_python(lib, no_leak, case):
    params = CASES[case]
    py, c = make_road(None, params), NativeRoad(lib, params)
    try:
        qs = _queries(len(case))
        heights = [(c.height(s), py.height(s)) for s in qs]
        slopes = [(c.slope(s), py.slope(s)) for s in qs]
        ts = [k * 0.001 for k in range(0, 3000, 13)] + [random.Random(1).uniform(0, 20) for _ in range(100)]
        at = [(c.height_at(t), py.height_at(t)) for t in ts] + [(c.velocity_at(t), py.velocity_at(t)) for t in ts]
        dist = [(c.distance(t), py.distance(t)) for t in ts]
        worst = max(_worst(heights), _worst(slopes), _worst(at), _worst(dist))
        print(f"{case}: worst relative difference {worst:.3g}")
        assert worst <= PARITY
    finally:
        c.free()


@pytest.mark.parametrize("seed", [0, 1, 2, 12345, 2**31 - 1])
def test_iso8608_grid_is_bit_identical(lib, no_leak, seed):
    params = {"profile": "iso8608", "seed": seed, "roughness_class": "C"}
    c = NativeRoad(lib, params)
    try:
        count = 20000   # crosses the 4097-point chunks and several capacity doublings
        assert c.grid_heights(count) == make_road(None, params).grid_heights(count)
    finally:
        c.free()


def test_sines_tables_are_pythons(lib):
    params = CASES["sines-classD"]
    py, c = make_road(None, params), NativeRoad(lib, params)
    try:
        # the struct is opaque here; the tables show through height at chosen s: a sum over one term
        one = {"profile": "iso8608_sines", "sines.count": 1, "seed": 5}
        p1, c1 = make_road(None, one), NativeRoad(lib, one)
        try:
            (k, a, p), = p1._terms
            s = (math.pi / 2 - p) / k          # sin(k*s + p) = 1: the height is the amplitude
            assert c1.height(s) == p1.height(s)
        finally:
            c1.free()
        assert [c.height(s) for s in (0.0, 1.0, -1.0)] == [py.height(s) for s in (0.0, 1.0, -1.0)]
    finally:
        c.free()


# ------------------------------------------------------------------ validation: the Python messages

BAD = {
    "profile": {"profile": "gravel"},
    "profile-empty": {"profile": ""},
    "speed-negative": {"speed": -1.0},
    "speed-nan": {"speed": math.nan},
    "start-inf": {"start_distance": -math.inf},
    "class": {"roughness_class": "Z"},
    "class-two-letters": {"roughness_class": "AB"},
    "class-quote": {"roughness_class": "it's"},
    "ds-zero": {"iso.spatial_step": 0.0},
    "ds-negative": {"iso.spatial_step": -0.02},
    "cutoff-inf": {"iso.cutoff": math.inf},
    "sines-nmin": {"profile": "iso8608_sines", "sines.n_min": 0.0},
    "sines-order": {"profile": "iso8608_sines", "sines.n_min": 2.0, "sines.n_max": 1.0},
    "sines-equal": {"profile": "iso8608_sines", "sines.n_min": 1.0, "sines.n_max": 1.0},
    "sines-count0": {"profile": "iso8608_sines", "sines.count": 0},
    "sines-count-negative": {"profile": "iso8608_sines", "sines.count": -(2**31)},
    "sines-class": {"profile": "iso8608_sines", "roughness_class": ""},
    "bump-length": {"profile": "bump", "bump.length": 0.0},
    "bump-height-nan": {"profile": "bump", "bump.height": math.nan},
    "bump-position-inf": {"profile": "bump", "bump.position": math.inf},
    "sine-wavelength": {"profile": "sine", "sine.wavelength": -10.0},
    "sine-amplitude": {"profile": "sine", "sine.amplitude": math.inf},
    "csv-empty-name": {"profile": "csv", "csv.file": ""},
    "csv-blank-name": {"profile": "csv", "csv.file": "  \t"},
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_parameters_give_the_python_message(lib, no_leak, case):
    params = BAD[case]
    assert_same_refusal(lambda: make_road(None, params), lambda: NativeRoad(lib, params))


@pytest.mark.parametrize("query", ["height", "slope"])
@pytest.mark.parametrize("s", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("profile", road.PROFILES[:4])
def test_non_finite_distance_gives_the_python_message(lib, no_leak, profile, s, query):
    py, c = make_road(profile, {}), NativeRoad(lib, {"profile": profile})
    try:
        assert_same_refusal(lambda: getattr(py, query)(s), lambda: getattr(c, query)(s))
    finally:
        c.free()


@pytest.mark.parametrize("s", [1e7, 4e5 + 0.01, 1e300])
def test_grid_bound_refuses_naming_the_distance(lib, no_leak, monkeypatch, s):
    """ROAD_MAX_POINTS: refused before any point is generated, with road.py's message at that bound."""
    monkeypatch.setattr(road, "_MAX_GRID_POINTS", limits.ROAD_MAX_POINTS)
    params = {"profile": "iso8608", "iso.spatial_step": 0.02 if s < 1e299 else 1.0}
    py, c = make_road(None, params), NativeRoad(lib, params)
    try:
        assert_same_refusal(lambda: py.height(s), lambda: c.height(s))
        assert c.height(1.0) == py.height(1.0)      # still usable after the refusal
    finally:
        c.free()


def test_grid_distance_overflow_is_refused_like_python(lib, no_leak):
    params = {"profile": "iso8608", "iso.spatial_step": 1e-300}
    py, c = make_road(None, params), NativeRoad(lib, params)
    try:
        assert_same_refusal(lambda: py.slope(1e300), lambda: c.slope(1e300))
    finally:
        c.free()


# ------------------------------------------------------------------ state: copy and serialization

@pytest.mark.parametrize("case", ["iso8608-default", "iso8608-classH-fine", "sines-classD", "bump-default",
                                  "sine-short"])
@pytest.mark.parametrize("how", ["copy", "serialize"])
def test_restored_road_continues_bit_for_bit(lib, no_leak, case, how):
    params = CASES[case]
    c = NativeRoad(lib, params)
    restored = None
    try:
        rng = random.Random(11)
        for _ in range(50):
            c.height(rng.uniform(0, 150))
        restored = c.copy() if how == "copy" else NativeRoad.deserialize(lib, c.serialize())
        further = [rng.uniform(-5, 1500) for _ in range(300)]   # beyond the grid generated so far
        assert [restored.height(s) for s in further] == [c.height(s) for s in further]
        assert [restored.slope(s) for s in further] == [c.slope(s) for s in further]
    finally:
        c.free()
        if restored is not None:
            restored.free()


def test_serialized_state_bytes_are_reproducible(lib, no_leak):
    """Same history, same bytes; and a restored road serializes to the bytes it came from."""
    roads = [NativeRoad(lib, CASES["iso8608-default"]) for _ in range(2)]
    restored = None
    try:
        for r in roads:
            r.height(300.0)     # several capacity doublings
        data = roads[0].serialize()
        assert roads[1].serialize() == data
        restored = NativeRoad.deserialize(lib, data)
        assert restored.serialize() == data
    finally:
        for r in roads:
            r.free()
        if restored is not None:
            restored.free()


def test_deserialize_refuses_damaged_state(lib, no_leak):
    c = NativeRoad(lib, CASES["iso8608-default"])
    try:
        c.height(30.0)
        data = c.serialize()
    finally:
        c.free()
    # the generator's word index (after MrcRandom's 624 words; the blob starts with 8 + 8 header bytes)
    bad_index = bytearray(data)
    at = 16 + lib.harness_road_rng_offset() + 4 * 624
    bad_index[at:at + 4] = struct.pack("=i", -5)
    for bad in (b"", data[:-8], data + b"\0" * 8, b"x" + data[1:], bytes(bad_index)):
        with pytest.raises(ValueError, match="^road state: "):
            NativeRoad.deserialize(lib, bad)


# ------------------------------------------------------------------ bounds are limits.py's

def test_support_h_limits_are_limits_py(lib):
    out = (ctypes.c_longlong * 4)()
    lib.harness_limits(out)
    assert list(out) == [limits.MAX_SUBSTEPS_PER_STEP, limits.ROAD_MAX_POINTS, limits.CSV_MAX_BYTES,
                         limits.CSV_MAX_LINE]


# ------------------------------------------------------------------ CSV playback

GOOD_CSV = {
    "plain": "distance,height\n0,0\n1,0.01\n2.5,-0.02\n4,0.0\n",
    "crlf-extra-columns": "time,Distance , HEIGHT ,note\r\n0,0.0,0.0,a\r\n0.1,1.0,0.005,b\r\n0.2,3.0,0.001,\r\n",
    "reordered-no-final-newline": "height,distance\n0.01,-2\n0.02,0.5\n-0.01,1e1",
    "blank-and-space-rows": "\n  \n distance , height \n\n0,1\n , \n1,2\n\n2,3\n",
    "lone-cr": "distance,height\r0,0\r2,0.1\r3,0.2\r",
    "quoted": 'distance,"he""ight",height\n"0","x",0\n"1\n",y,"0.5"\n2,"multi\nline",1\n',
    "python-float-forms": "distance,height\n-1_000.5,+.5\n-1e2,5.\n0,1E-3\n\t7 ,\u00a02_0\u2003\n",
    "header-later": "\n\n,\ndistance,height\n0,0\n1,1\n",
    "nul-in-other-column": "distance,height,x\n0,0,a\x00b\n1,1,\x00\n",
    "unterminated-quote-at-end": 'distance,height\n0,0\n1,"2',
    "long-cells": "distance,height\n0." + "0" * 300 + "1,1\n" + "1" * 200 + ",-" + "9" * 50 + "e-60\n",
}

BAD_CSV = {
    "empty": "",
    "only-blank": "\n \n,\n",
    "no-height": "distance,h\n0,0\n1,1\n",
    "no-columns": "a,b\n0,0\n",
    "bom": "\ufeffdistance,height\n0,0\n1,1\n",
    "not-a-number": "distance,height\n0,0\n1,abc\n",
    "empty-cell": "distance,height\n0,0\n1\n",
    "double-underscore": "distance,height\n0,0\n1__0,1\n",
    "hex": "distance,height\n0,0\n0x10,1\n",
    "exponent-missing": "distance,height\n0,0\n1e,1\n",
    "nan": "distance,height\n0,0\nnan,1\n",
    "minus-inf-height": "distance,height\n0,0\n1,-Infinity\n",
    "not-increasing": "distance,height\n0,0\n2,1\n1.5,1\n",
    "equal": "distance,height\n0,0\n0.0,1\n",
    "one-row": "distance,height\n0,0\n",
    "header-only": "distance,height\n",
    "row-after-quoted-newline": 'distance,height\n"0\n",0\n"1\n\n",1\nbad,2\n',
}


def _write(tmp_path, text: str, raw: bytes | None = None):
    path = tmp_path / "road.csv"
    path.write_bytes(raw if raw is not None else text.encode("utf-8"))
    return str(path)


@pytest.mark.parametrize("case", sorted(GOOD_CSV))
def test_csv_profile_matches_python(lib, no_leak, tmp_path, case):
    params = {"profile": "csv", "csv.file": _write(tmp_path, GOOD_CSV[case]), "speed": 2.0,
              "start_distance": -1.0}
    py, c = make_road(None, params), NativeRoad(lib, params)
    try:
        d = py.distances
        qs = [x for x in d] + [d[0] - 1.0, d[-1] + 1.0] + [random.Random(4).uniform(d[0] - 2, d[-1] + 2)
                                                          for _ in range(300)]
        assert [c.height(s) for s in qs] == [py.height(s) for s in qs]
        assert [c.slope(s) for s in qs] == [py.slope(s) for s in qs]
        ts = [k * 0.01 for k in range(500)]
        assert [c.velocity_at(t) for t in ts] == [py.velocity_at(t) for t in ts]
    finally:
        c.free()


@pytest.mark.parametrize("case", sorted(BAD_CSV))
def test_bad_csv_gives_the_python_message_without_file_text(lib, no_leak, tmp_path, case):
    params = {"profile": "csv", "csv.file": _write(tmp_path, BAD_CSV[case])}
    assert_same_refusal(lambda: make_road(None, params), lambda: NativeRoad(lib, params))


def test_csv_field_limit_is_pythons(lib, no_leak, tmp_path):
    line = "x" * 4000
    text = 'distance,height\n0,"' + "\n".join([line] * 34) + '"\n1,1\n'
    params = {"profile": "csv", "csv.file": _write(tmp_path, text)}
    assert_same_refusal(lambda: make_road(None, params), lambda: NativeRoad(lib, params))


@pytest.mark.parametrize("kind", ["missing", "directory"])
def test_unreadable_csv_gives_the_python_message(lib, no_leak, tmp_path, kind):
    path = tmp_path / "nothere.csv"
    if kind == "directory":
        path.mkdir()
    params = {"profile": "csv", "csv.file": str(path)}
    assert_same_refusal(lambda: make_road(None, params), lambda: NativeRoad(lib, params))


@pytest.mark.parametrize("raw, expected", [
    (b"distance,height\n0,0\n1,\xff\n", "cannot read: line 3 is not valid UTF-8"),
    (b"distance,height\n0,0\n\xed\xa0\x80,1\n", "cannot read: line 3 is not valid UTF-8"),   # a surrogate
    (b"distance,height\r\n0,0\r\n1,1\xc0\x80\r\n", "cannot read: line 3 is not valid UTF-8"),  # overlong
])
def test_csv_that_is_not_utf8_is_refused_without_its_bytes(lib, no_leak, tmp_path, raw, expected):
    params = {"profile": "csv", "csv.file": _write(tmp_path, "", raw)}
    assert_same_refusal(lambda: make_road(None, params), lambda: NativeRoad(lib, params))
    with pytest.raises(ValueError) as c_error:
        NativeRoad(lib, params)
    assert str(c_error.value) == f"csv.file '{params['csv.file']}': {expected}"


def test_csv_line_bound(lib, no_leak, tmp_path):
    ok = "distance,height,pad\n0,0," + "p" * (limits.CSV_MAX_LINE - 4) + "\n1,1,\n"
    c = NativeRoad(lib, {"profile": "csv", "csv.file": _write(tmp_path, ok)})
    c.free()
    long_line = "distance,height,pad\n0,0," + "p" * (limits.CSV_MAX_LINE - 3) + "\n1,1,\n"
    path = _write(tmp_path, long_line)
    assert_same_refusal(lambda: make_road(None, {"profile": "csv", "csv.file": path}),
                        lambda: NativeRoad(lib, {"profile": "csv", "csv.file": path}))
    with pytest.raises(ValueError) as c_error:
        NativeRoad(lib, {"profile": "csv", "csv.file": path})
    assert str(c_error.value) == (f"csv.file '{path}': cannot read: line 2 is longer than CSV_MAX_LINE = "
                                  f"{limits.CSV_MAX_LINE} bytes")


def test_csv_size_bound(lib, no_leak, tmp_path):
    path = tmp_path / "huge.csv"
    with open(path, "wb") as fh:
        fh.truncate(limits.CSV_MAX_BYTES + 1)
    assert_same_refusal(lambda: make_road(None, {"profile": "csv", "csv.file": str(path)}),
                        lambda: NativeRoad(lib, {"profile": "csv", "csv.file": str(path)}))
    with pytest.raises(ValueError) as c_error:
        NativeRoad(lib, {"profile": "csv", "csv.file": str(path)})
    assert str(c_error.value) == (f"csv.file '{path}': cannot read: larger than CSV_MAX_BYTES = "
                                  f"{limits.CSV_MAX_BYTES} bytes")


def test_csv_non_ascii_digits_are_not_numbers_natively(lib, no_leak, tmp_path):
    """The one reading that differs on purpose (road.h): Python's float() takes Arabic-Indic digits."""
    path = _write(tmp_path, "distance,height\n0,0\n\u0661,1\n")
    assert make_road("csv", {"csv.file": path}).distances == (0.0, 1.0)
    with pytest.raises(ValueError) as c_error:
        NativeRoad(lib, {"profile": "csv", "csv.file": path})
    assert str(c_error.value) == f"csv.file '{path}': row 3: distance is not a number (expected a decimal number, m)"


def _within(seconds: float, call, unblock) -> BaseException | None:
    """What call() raised (None: nothing), run in a thread; a call still running after seconds is
    unblocked (unblock()) and fails the test, so a regression fails instead of hanging the suite."""
    import threading
    outcome: list = []

    def target():
        try:
            call()
            outcome.append(None)
        except BaseException as exc:   # noqa: BLE001 - handed to the test
            outcome.append(exc)
    worker = threading.Thread(target=target, daemon=True)
    worker.start()
    worker.join(seconds)
    if worker.is_alive():
        unblock()
        worker.join(seconds)
        pytest.fail(f"still reading after {seconds} s: the CSV check blocks on a file that is not regular")
    return outcome[0]


@pytest.mark.parametrize("flavour", ["python", "native"])
@pytest.mark.parametrize("kind", ["fifo", "dev-zero"])
def test_csv_file_that_is_not_a_regular_file_is_refused_at_once(lib, no_leak, tmp_path, kind, flavour):
    if kind == "fifo":
        path = tmp_path / "profile.csv"
        os.mkfifo(path)
    else:
        path = Path("/dev/zero")
        if not path.exists():
            pytest.skip("no /dev/zero here")
    params = {"profile": "csv", "csv.file": str(path)}

    def unblock():   # a writer that comes and goes: the blocked open returns, the read sees the end
        if kind == "fifo":
            os.close(os.open(path, os.O_WRONLY | os.O_NONBLOCK))

    call = (lambda: make_road(None, params)) if flavour == "python" else (lambda: NativeRoad(lib, params))
    error = _within(10.0, call, unblock)
    assert isinstance(error, ValueError), error
    assert str(error) == f"csv.file '{path}': cannot read: not a regular file"
