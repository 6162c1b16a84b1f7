"""The Road does not care how the host counts time (issue 14 item 4).

Hosts compute the communication time t_k differently in the last bits: fmpy and most masters as
k*h (or t0 + k*h), OMSimulator and hand-written loops as t0 plus a running sum of h, libcosim as
integer nanoseconds converted to seconds. The piecewise-linear profiles (``iso8608``, ``csv``) have a
slope jump at every node, so before the fix a last-bit difference at a node of 50 km/h changed the road
velocity by up to 98 %. Here every time representation must give every Road output within 1e-12 of
that output's range over the run, at every sample of 10 s, at 50 km/h and at speeds whose samples land
on nodes, for both profiles, in the Python physics, in the native physics (parity 0 with Python) and
through both built FMUs. (mrcosim.physics.road, "Nodes and the host's clock", says how.)
"""
from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from _native_physics import compile_library
from fmu_harness import Instance
from mrcosim.physics import road
from mrcosim.physics.road import host_time, make_road

STOP = 10.0
AGREEMENT = 1e-12          # of each output's range over the run
DS = 0.02                  # iso.spatial_step default (m)
CSV_SPACING = 0.5          # m between the samples of the test profile


# ------------------------------------------------------------------ how hosts count time

def times_k_h(t0: float, h: float, n: int) -> list[float]:
    return [t0 + k * h for k in range(n + 1)]


def times_running_sum(t0: float, h: float, n: int) -> list[float]:
    out, t = [t0], t0
    for _ in range(n):
        t += h
        out.append(t)
    return out


def times_nanoseconds(t0: float, h: float, n: int) -> list[float]:
    # libcosim: time points are integer nanoseconds; to_double_time_point divides by 1e9
    t0_ns, h_ns = round(t0 * 1e9), round(h * 1e9)
    return [(t0_ns + k * h_ns) / 1e9 for k in range(n + 1)]


CLOCKS = {"k*h": times_k_h, "running sum": times_running_sum, "nanoseconds": times_nanoseconds}


def node_speed(nodes: int, steps: int, spacing: float, h: float) -> float:
    """A speed at which every ``steps`` samples of step h the wheel passes exactly ``nodes`` nodes."""
    return nodes * spacing / (steps * h)


# ------------------------------------------------------------------ the outputs, as the FMU computes them

def road_outputs(profile, times) -> np.ndarray:
    """Rows (road_height, road_velocity, distance) at the host times, through the Road FMU's clock."""
    rows = []
    for t in times:
        tc = host_time(t)
        rows.append((profile.height_at(tc), profile.velocity_at(tc), profile.distance(tc)))
    return np.array(rows)


def worst_disagreement(outputs: dict[str, np.ndarray]) -> float:
    """Largest difference between any two clocks, per output as a fraction of its range; the worst."""
    ref = outputs["k*h"]
    span = np.ptp(ref, axis=0)
    span[span == 0.0] = 1.0
    return max(float(np.max(np.abs(out - ref) / span)) for out in outputs.values())


@pytest.fixture(scope="module")
def csv_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("road-clock") / "profile.csv"
    rows = ["distance,height"] + [f"{CSV_SPACING * k!r},{0.01 * math.sin(0.37 * k) + 0.002 * (k % 3)!r}"
                                  for k in range(800)]
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return path


def _params(profile: str, speed: float, csv_file) -> dict:
    params = {"profile": profile, "speed": speed}
    if profile == "csv":
        params["csv.file"] = str(csv_file)
    return params


SPEEDS = {
    "50 km/h": 50.0 / 3.6,                               # a node every 36 samples of 1 ms
    "72 km/h": 20.0,                                     # a node at every sample of 1 ms
    "56 km/h": node_speed(7, 9, DS, 1e-3),               # 7 nodes every 9 samples
    "csv nodes": node_speed(3, 100, CSV_SPACING, 1e-3),  # a CSV sample every 33.3 ms: every 100th on one
}


@pytest.mark.parametrize("speed", sorted(SPEEDS))
@pytest.mark.parametrize("profile", ["iso8608", "csv"])
def test_every_clock_gives_the_same_road_over_10_s(profile, speed, csv_file):
    h = 1e-3
    n = round(STOP / h)
    r = make_road(None, _params(profile, SPEEDS[speed], csv_file))
    outputs = {name: road_outputs(r, clock(0.0, h, n)) for name, clock in CLOCKS.items()}
    worst = worst_disagreement(outputs)
    print(f"{profile} at {speed}: worst disagreement between clocks {worst:.3g} of range")
    assert worst <= AGREEMENT


def _on_nodes(r, times, spacing) -> list[int]:
    """Indices of the samples whose distance is a node (exactly, in rational arithmetic of the inputs)."""
    v, s0 = Fraction(r.speed), Fraction(r.start_distance)
    out = []
    for k, t in enumerate(times):
        x = (s0 + v * Fraction(host_time(t))) / Fraction(spacing)
        if abs(x - round(x)) < Fraction(1, 10**9):
            out.append(k)
    return out


@pytest.mark.parametrize("profile", ["iso8608", "csv"])
def test_at_a_node_the_velocity_is_the_right_hand_slope(profile, csv_file):
    """At every sample that lands on a node the velocity is the slope of the segment that starts there,
    never the one that ends there (which is what int(s/ds) gave for about half of them)."""
    spacing = DS if profile == "iso8608" else CSV_SPACING
    speed = SPEEDS["50 km/h"] if profile == "iso8608" else SPEEDS["csv nodes"]
    r = make_road(None, _params(profile, speed, csv_file))
    times = times_running_sum(0.0, 1e-3, 2000)
    nodes = _on_nodes(r, times, spacing)
    assert len(nodes) >= 20
    for k in nodes:
        s_node = round(r.distance(host_time(times[k])) / spacing) * spacing
        right = (r.height(s_node + 0.5 * spacing) - r.height(s_node)) / (0.5 * spacing)
        assert r.velocity_at(host_time(times[k])) == pytest.approx(right * r.speed, rel=1e-9, abs=1e-12), k


def test_host_time_is_libcosims_nanosecond_clock():
    ns = [k * 1_000_000 for k in range(10_001)]
    assert all(host_time(t) == n / 1e9 for t, n in zip(times_running_sum(0.0, 1e-3, 10_000), ns))
    assert all(host_time(t) == n / 1e9 for t, n in zip(times_k_h(0.0, 1e-3, 10_000), ns))
    assert host_time(0.1 + 0.2) == 0.3
    assert math.isnan(host_time(math.nan)) and host_time(math.inf) == math.inf


@settings(max_examples=12, deadline=None, derandomize=True, database=None)
@given(profile=st.sampled_from(["iso8608", "csv"]),
       nodes=st.integers(1, 40), steps=st.integers(1, 60),
       h=st.sampled_from([1e-3, 5e-4, 2e-3, 1e-4]),
       t0=st.sampled_from([0.0, 0.25, 1.0]),
       off_node=st.booleans())
def test_property_clocks_agree_at_any_speed(profile, nodes, steps, h, t0, off_node, tmp_path_factory):
    """Speeds that land on nodes (nodes per steps samples) and speeds just off them, any step size and
    start time: every clock gives every output within 1e-12 of its range, at every sample of 10 s
    (2 s at the 0.1 ms step, to keep the default run short)."""
    spacing = DS if profile == "iso8608" else CSV_SPACING
    speed = node_speed(nodes, steps, spacing, h) * (1.0 + 1e-7 if off_node else 1.0)
    if speed > 60.0:   # past 216 km/h: not a road vehicle
        speed = speed / math.ceil(speed / 60.0)
    csv = None
    if profile == "csv":
        csv = tmp_path_factory.getbasetemp() / "road-clock-property.csv"
        if not csv.exists():
            rows = ["distance,height"] + [f"{CSV_SPACING * k!r},{0.01 * math.sin(0.37 * k)!r}" for k in range(1300)]
            csv.write_text("\n".join(rows) + "\n", encoding="utf-8")
    r = make_road(None, _params(profile, speed, csv))
    stop = 2.0 if h < 5e-4 else STOP
    n = round(stop / h)
    outputs = {name: road_outputs(r, clock(t0, h, n)) for name, clock in CLOCKS.items()}
    assert worst_disagreement(outputs) <= AGREEMENT


# ------------------------------------------------------------------ native physics: parity 0

@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    return compile_library(tmp_path_factory.mktemp("native_road_clock"))


def test_native_host_time_is_pythons_bit_for_bit(lib):
    times = [t for clock in CLOCKS.values() for t in clock(0.25, 1e-3, 3000)]
    times += [0.0, -0.0, 1e-10, 4.9999e-10, 5e-10, 1.5e-9, 2.0**53 / 1e9, 1e300, -3.7e-4, math.inf, -math.inf]
    for t in times:
        c, py = lib.mrc_road_host_time(t), host_time(t)
        assert c == py or (math.isnan(c) and math.isnan(py)), t


@pytest.mark.parametrize("speed", sorted(SPEEDS))
@pytest.mark.parametrize("profile", ["iso8608", "csv"])
def test_native_road_at_nodes_is_pythons_bit_for_bit(lib, profile, speed, csv_file):
    from test_native_physics_road import NativeRoad
    params = _params(profile, SPEEDS[speed], csv_file)
    py, c = make_road(None, params), NativeRoad(lib, params)
    try:
        for name, clock in CLOCKS.items():
            for t in clock(0.0, 1e-3, 3000):
                tc = lib.mrc_road_host_time(t)
                assert (c.height_at(tc), c.velocity_at(tc), c.distance(tc)) == \
                       (py.height_at(tc), py.velocity_at(tc), py.distance(tc)), (name, t)
    finally:
        c.free()


def test_snap_is_a_few_ulps_only():
    """Only rounding is snapped: a point 1e-9 of a grid step before a node stays in its segment."""
    eps = 2.220446049250313e-16
    assert road.snap_node(7000.0 * (1 - eps)) == 7000.0
    assert road.snap_node(7000.0 - 1e-9) == 7000.0 - 1e-9
    assert road.snap_node(0.5) == 0.5


# ------------------------------------------------------------------ the built Road FMUs, both flavours

@pytest.fixture(scope="module")
def road_fmus(fmu_dirs, tmp_path_factory):
    from fmpy import extract, read_model_description
    root = tmp_path_factory.mktemp("road-clock-fmus")
    out = {}
    for kind, folder in fmu_dirs.items():
        path = folder / "Road.fmu"
        out[kind] = (read_model_description(str(path)), extract(str(path), unzipdir=str(root / kind)))
    return out


def _fmu_run(road_fmus, kind, params, times) -> np.ndarray:
    md, directory = road_fmus[kind]
    inst = Instance(md, directory, label=f"{kind}_clock")
    try:
        inst.initialize(params, start_time=times[0])
        rows = [inst.read()]
        for t, t_next in zip(times[:-1], times[1:]):
            inst.fmu.doStep(t, t_next - t)
            rows.append(inst.read())
        return np.array(rows)
    finally:
        inst.close()


@pytest.mark.parametrize("profile", ["iso8608", "csv"])
def test_road_fmus_give_one_road_for_every_clock(road_fmus, profile, csv_file):
    """2 s at 50 km/h (28 samples on nodes; before: road_velocity off by up to 98 % at them between
    clocks): both flavours, every clock, the same outputs within 1e-12 of range, and native == Python."""
    speed = SPEEDS["50 km/h"] if profile == "iso8608" else SPEEDS["csv nodes"]
    params = _params(profile, speed, csv_file)
    runs = {(kind, name): _fmu_run(road_fmus, kind, params, clock(0.0, 1e-3, 2000))
            for kind in road_fmus for name, clock in CLOCKS.items()}
    for kind in road_fmus:
        assert worst_disagreement({name: runs[kind, name] for name in CLOCKS}) <= AGREEMENT, kind
    for name in CLOCKS:
        assert np.array_equal(runs["native", name], runs["python", name]), name
