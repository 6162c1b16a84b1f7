"""Road profiles: spectra against ISO 8608, exact values, determinism, input checks.

Oracles: ISO 8608 Gd(n) = Gq(n0)*(n/n0)^-2 and the exact filter PSD
Gq*n0^2/(n^2 + n00^2) written out here, Welch estimates from scipy, an
independent numpy Euler integration of the filter SDE, and closed forms.
"""
from __future__ import annotations

import math
import random
from functools import lru_cache

import numpy as np
import pytest
from scipy import signal

from mrcosim.physics import road
from mrcosim.physics.params import load_parameter_set
from mrcosim.physics.road import N0, N00, ROUGHNESS_CLASSES, make_road

DS = 0.02                    # m, default grid step
N_POINTS = 2**20             # 21 km of road: ~0.4 s to generate in pure Python
BAND_EDGES = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0)   # cycle/m: >> n00, << Nyquist 25 cycle/m
BAND_TOL = 0.25              # each band-averaged PSD within 25 %
LOGMEAN_TOL = 0.10           # geometric-mean ratio over the whole band within 10 %
WARMUP = 200.0               # m excluded: the filter starts at rest (1/(2a) = 7.2 m)


def exact_filter_psd(n, gq, n00=N00):
    return gq * N0**2 / (n**2 + n00**2)


def iso_psd(n, gq):
    return gq * (n / N0) ** -2


def analytic_variance(gq, n00=N00):
    # integral_0^inf Gq*n0^2/(n^2+n00^2) dn = Gq*n0^2*pi/(2*n00)
    return gq * N0**2 * math.pi / (2.0 * n00)


@lru_cache(maxsize=None)
def grid_heights(roughness_class: str, seed: int) -> np.ndarray:
    r = make_road("iso8608", {"roughness_class": roughness_class, "seed": seed})
    return np.asarray(r.grid_heights(N_POINTS))


def band_comparison(freq, measured, target):
    """Per-band mean ratio and the geometric-mean ratio over all bins of BAND_EDGES."""
    ratios = []
    for lo, hi in zip(BAND_EDGES[:-1], BAND_EDGES[1:]):
        m = (freq >= lo) & (freq < hi)
        assert m.sum() >= 5, f"band {lo}-{hi} has only {m.sum()} bins"
        ratios.append(measured[m].mean() / target[m].mean())
    m = (freq >= BAND_EDGES[0]) & (freq < BAND_EDGES[-1])
    logmean = float(np.exp(np.mean(np.log(measured[m] / target[m]))))
    return np.array(ratios), logmean


# ----------------------------------------------------------------- ISO 8608 filtered noise

def test_roughness_classes_are_iso8608_geometric_means():
    expected = {"A": 16e-6, "B": 64e-6, "C": 256e-6, "D": 1024e-6, "E": 4096e-6,
                "F": 16384e-6, "G": 65536e-6, "H": 262144e-6}
    assert ROUGHNESS_CLASSES.keys() == expected.keys()
    for k, v in expected.items():
        assert ROUGHNESS_CLASSES[k] == pytest.approx(v, rel=1e-12), k


@pytest.mark.parametrize("cls,seed", [("A", 11), ("C", 12), ("E", 13)], ids=["A", "C", "E"])
def test_spatial_psd_matches_exact_filter_psd(cls, seed):
    h = grid_heights(cls, seed)
    n, pxx = signal.welch(h, fs=1.0 / DS, nperseg=2**13)
    ratios, logmean = band_comparison(n, pxx, exact_filter_psd(n, ROUGHNESS_CLASSES[cls]))
    assert abs(logmean - 1.0) < LOGMEAN_TOL, (logmean, ratios)
    assert np.all(np.abs(ratios - 1.0) < BAND_TOL), ratios


def test_spatial_psd_follows_iso8608_inverse_square_law():
    gq = ROUGHNESS_CLASSES["C"]
    h = grid_heights("C", 12)
    n, pxx = signal.welch(h, fs=1.0 / DS, nperseg=2**13)
    band = (n >= 0.1) & (n < 2.0)
    # waviness from a log-log fit; the exact filter gives -1.99 here (n00/n <= 0.11)
    waviness = np.polyfit(np.log(n[band]), np.log(pxx[band]), 1)[0]
    assert waviness == pytest.approx(-2.0, abs=0.05)
    logmean = np.exp(np.mean(np.log(pxx[band] / iso_psd(n[band], gq))))
    assert abs(logmean - 1.0) < LOGMEAN_TOL


@pytest.mark.parametrize("speed_kmh", [20.0, 50.0], ids=["20kmh", "50kmh"])
def test_time_domain_psd_is_spatial_psd_over_speed(speed_kmh):
    v = speed_kmh / 3.6
    dt = 0.002               # s: top of band 2 cycle/m * 13.9 m/s = 28 Hz << 250 Hz Nyquist
    r = make_road("iso8608", {"roughness_class": "C", "seed": 21, "speed": v})
    zr = np.array([r.height_at(k * dt) for k in range(2**19)])
    f, pxx = signal.welch(zr, fs=1.0 / dt, nperseg=2**14)
    # G(f) = Gd(n)/v with n = f/v; compare in spatial frequency bands
    target = exact_filter_psd(f / v, ROUGHNESS_CLASSES["C"]) / v
    ratios, logmean = band_comparison(f / v, pxx, target)
    assert abs(logmean - 1.0) < LOGMEAN_TOL, (logmean, ratios)
    assert np.all(np.abs(ratios - 1.0) < BAND_TOL), ratios


def rms_tolerance(length, n00=N00):
    # Var(sample variance)/var^2 ~ 2*integral(rho^2) / L = 2/(a*L) for an OU
    # process, so the RMS has relative std 1/sqrt(2*a*L); allow 4 sigma.
    a = 2.0 * math.pi * n00
    return 4.0 / math.sqrt(2.0 * a * length)


@pytest.mark.parametrize("cls,seed", [("A", 11), ("C", 12), ("E", 13)], ids=["A", "C", "E"])
def test_rms_equals_analytic_stationary_rms(cls, seed):
    h = grid_heights(cls, seed)[int(WARMUP / DS):]
    expected = math.sqrt(analytic_variance(ROUGHNESS_CLASSES[cls]))
    tol = rms_tolerance(h.size * DS)                       # 7.7 % for 21 km
    assert np.sqrt(np.mean(h**2)) == pytest.approx(expected, rel=tol)
    assert math.sqrt(road.filtered_noise_variance(ROUGHNESS_CLASSES[cls])) == pytest.approx(
        expected, rel=1e-12)


def test_class_c_rms_is_19_mm():
    assert math.sqrt(road.filtered_noise_variance(256e-6)) == pytest.approx(0.01912, abs=1e-5)


def euler_filter(gq, n_steps, ds, noise_var, seed):
    """Independent Euler integration of dh/ds = -a h + b w with w_k ~ N(0, noise_var)."""
    a, b = 2 * math.pi * N00, 2 * math.pi * N0 * math.sqrt(gq)
    w = np.random.default_rng(seed).normal(0.0, math.sqrt(noise_var), n_steps)
    return signal.lfilter([ds * b], [1.0, -(1.0 - a * ds)], w)


def test_sqrt2_trap_one_sided_scaling_would_be_caught():
    gq = ROUGHNESS_CLASSES["C"]
    skip = int(WARMUP / DS)
    ours = grid_heights("C", 12)[skip:]
    right = euler_filter(gq, N_POINTS, DS, 1.0 / (2.0 * DS), seed=5)[skip:]   # unit one-sided
    wrong = euler_filter(gq, N_POINTS, DS, 1.0 / DS, seed=5)[skip:]           # N(0, 1/dt)
    expected = math.sqrt(analytic_variance(gq))
    tol = rms_tolerance(ours.size * DS)
    rms = lambda x: float(np.sqrt(np.mean(x**2)))
    assert rms(ours) == pytest.approx(expected, rel=tol)
    assert rms(right) == pytest.approx(expected, rel=tol)
    # The wrong scaling is sqrt(2) too large -- far outside the tolerance, so
    # the RMS test above would fail for an implementation that fell into it.
    assert rms(wrong) / rms(right) == pytest.approx(math.sqrt(2.0), rel=1e-9)
    assert abs(rms(wrong) / expected - 1.0) > 3 * tol
    # and the module's variance is the one-sided one, half the N(0, 1/dt) value
    a, b = 2 * math.pi * N00, 2 * math.pi * N0 * math.sqrt(gq)
    assert road.filtered_noise_variance(gq) == pytest.approx(0.5 * b * b / (2 * a), rel=1e-12)


def test_autocorrelation_decays_as_exp_minus_a_lag():
    h = grid_heights("C", 12)[int(WARMUP / DS):]
    a = 2 * math.pi * N00
    lag = round(1.0 / (a * DS))                              # one correlation length
    rho = np.mean(h[:-lag] * h[lag:]) / np.mean(h * h)
    assert rho == pytest.approx(math.exp(-a * lag * DS), abs=0.06)


def test_grid_is_the_exact_ou_recurrence_of_random_gauss():
    gq, seed, n = ROUGHNESS_CLASSES["D"], 7, 500
    a = 2 * math.pi * N00
    phi = math.exp(-a * DS)
    sigma = math.sqrt(analytic_variance(gq) * (1 - phi * phi))
    rng = random.Random(seed)
    expected = [0.0]
    for _ in range(n - 1):
        expected.append(phi * expected[-1] + sigma * rng.gauss(0.0, 1.0))
    r = make_road("iso8608", {"roughness_class": "D", "seed": seed})
    got = [r.height(j * DS) for j in range(n)]
    assert got == pytest.approx(expected, rel=1e-12, abs=1e-15)
    assert r.grid_heights(n) == expected                     # bit-identical


# ----------------------------------------------------------------- determinism and interpolation

def test_same_seed_gives_identical_road():
    a = make_road("iso8608", {"seed": 3})
    b = make_road("iso8608", {"seed": 3})
    s = [0.0137 * k for k in range(20000)]
    assert [a.height(x) for x in s] == [b.height(x) for x in s]
    assert [a.slope(x) for x in s] == [b.slope(x) for x in s]


def test_different_seed_gives_different_road():
    a = make_road("iso8608", {"seed": 3})
    b = make_road("iso8608", {"seed": 4})
    s = [0.5 * k for k in range(1, 200)]
    assert all(a.height(x) != b.height(x) for x in s)


def test_value_at_s_is_independent_of_query_pattern():
    dense = make_road("iso8608", {"seed": 9})
    sparse = make_road("iso8608", {"seed": 9})
    points = [3000.123, 7.5, 0.011, 2999.98, 1500.0]         # far first, then backwards
    sparse_values = [sparse.height(x) for x in points]
    for k in range(int(3001 / 0.007)):
        dense.height(k * 0.007)                              # steps finer than the grid
    dense_values = [dense.height(x) for x in points]
    assert sparse_values == dense_values


def test_linear_interpolation_and_segment_slope_between_grid_points():
    r = make_road("iso8608", {"seed": 2, "iso.spatial_step": 0.05})
    h = r.grid_heights(200)
    j, frac = 123, 0.3
    s = (j + frac) * 0.05
    assert r.height(s) == pytest.approx(h[j] + frac * (h[j + 1] - h[j]), rel=1e-9)
    assert r.slope(s) == pytest.approx((h[j + 1] - h[j]) / 0.05, rel=1e-9)


@pytest.mark.parametrize("s", [-100.0, -0.001, 0.0], ids=["far-lead-in", "just-before", "origin"])
def test_lead_in_is_flat_at_zero(s):
    r = make_road("iso8608", {"seed": 2})
    assert r.height(s) == 0.0
    if s < 0:
        assert r.slope(s) == 0.0


def test_time_helpers_follow_distance_and_speed():
    v, s0 = 20.0 / 3.6, 12.5
    r = make_road("iso8608", {"seed": 2, "speed": v, "start_distance": s0})
    t = 3.21
    assert r.distance(t) == pytest.approx(s0 + v * t)
    assert r.height_at(t) == r.height(s0 + v * t)
    assert r.velocity_at(t) == pytest.approx(r.slope(s0 + v * t) * v, rel=1e-15)


@pytest.mark.parametrize("bad", [math.nan, math.inf, "1.0"], ids=["nan", "inf", "str"])
def test_non_finite_distance_raises(bad):
    r = make_road("iso8608", {})
    with pytest.raises(ValueError, match="distance s"):
        r.height(bad)


def test_absurd_distance_raises_instead_of_exhausting_memory():
    with pytest.raises(ValueError, match="grid points"):
        make_road("iso8608", {}).height(1e12)


# ----------------------------------------------------------------- sum of sinusoids

def sines_road(**extra):
    return make_road("iso8608_sines", {"roughness_class": "C", "seed": 4, **extra})


def evaluate_sines(r, s):
    out = np.zeros_like(s)
    for n, amp, ph in zip(r.frequencies, r.amplitudes, r.phases):
        out += amp * np.sin(2 * np.pi * n * s + ph)
    return out


def test_sines_height_and_slope_are_the_sum_of_components():
    r = sines_road()
    s = np.random.default_rng(0).uniform(-50.0, 5000.0, 300)
    assert np.allclose([r.height(x) for x in s], evaluate_sines(r, s), rtol=1e-10, atol=1e-14)
    eps = 1e-5
    fd = (evaluate_sines(r, s + eps) - evaluate_sines(r, s - eps)) / (2 * eps)
    assert np.allclose([r.slope(x) for x in s], fd, rtol=1e-5, atol=1e-8)


def test_sines_amplitudes_integrate_iso_psd_over_the_band():
    r = sines_road()
    gq = ROUGHNESS_CLASSES["C"]
    # integral of Gq*(n0/n)^2 from n_min to n_max
    target = gq * N0**2 * (1 / 0.011 - 1 / 2.83)
    assert r.variance == pytest.approx(target, rel=1e-9)
    assert len(r.frequencies) == 200
    assert all(0.011 < n < 2.83 for n in r.frequencies)
    ratios = np.diff(np.log(r.frequencies))
    assert np.allclose(ratios, ratios[0])                    # log-spaced


def test_sines_profile_psd_and_variance_match_iso_target():
    r = sines_road()
    gq = ROUGHNESS_CLASSES["C"]
    ds = 0.1                                                 # Nyquist 5 cycle/m > n_max
    s = np.arange(2**18) * ds
    h = evaluate_sines(r, s)
    assert np.var(h) == pytest.approx(gq * N0**2 * (1 / 0.011 - 1 / 2.83), rel=0.03)
    n, pxx = signal.welch(h, fs=1 / ds, nperseg=2**12)
    dn = n[1] - n[0]
    for lo, hi in zip(BAND_EDGES[:-1], BAND_EDGES[1:]):
        m = (n >= lo) & (n < hi)
        power = pxx[m].sum() * dn
        expected = gq * N0**2 * (1 / lo - 1 / hi)
        assert power == pytest.approx(expected, rel=0.10), (lo, hi)


def test_sines_phases_come_from_the_seed():
    assert sines_road().phases == sines_road().phases
    assert sines_road().phases != sines_road(seed=5).phases
    assert all(0.0 <= p < 2 * math.pi for p in sines_road().phases)


# ----------------------------------------------------------------- bump, sine

BUMP = {"bump.height": 0.08, "bump.length": 2.0, "bump.position": 10.0}


@pytest.mark.parametrize("s,expected", [
    (9.0, 0.0), (10.0, 0.0), (10.5, 0.04), (11.0, 0.08), (11.5, 0.04), (12.0, 0.0), (30.0, 0.0),
], ids=["before", "start", "quarter", "crest", "three-quarter", "end", "after"])
def test_bump_half_cosine_values(s, expected):
    assert make_road("bump", BUMP).height(s) == pytest.approx(expected, abs=1e-15)


def test_pothole_is_negative_bump():
    pot = make_road("bump", {**BUMP, "bump.height": -0.08})
    assert pot.height(11.0) == pytest.approx(-0.08)
    assert pot.slope(10.5) == pytest.approx(-make_road("bump", BUMP).slope(10.5))


@pytest.mark.parametrize("s,expected", [
    (9.0, 0.0), (10.5, 0.08 / 2 * math.pi), (11.0, 0.0), (11.5, -0.08 / 2 * math.pi),
], ids=["flat", "max-up", "crest", "max-down"])
def test_bump_slope_values(s, expected):
    # dh/ds = H/2 * 2*pi/L * sin(2*pi*x/L), L = 2 m
    assert make_road("bump", BUMP).slope(s) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("s,expected_h,expected_slope", [
    (0.0, 0.0, 0.02 * 2 * math.pi / 4.0),
    (1.0, 0.02, 0.0),
    (3.0, -0.02, 0.0),
    (4.5, 0.02 * math.sin(2 * math.pi * 4.5 / 4.0), 0.02 * 2 * math.pi / 4.0 * math.cos(2 * math.pi * 4.5 / 4.0)),
], ids=["zero", "peak", "trough", "generic"])
def test_sine_values(s, expected_h, expected_slope):
    r = make_road("sine", {"sine.amplitude": 0.02, "sine.wavelength": 4.0})
    assert r.height(s) == pytest.approx(expected_h, abs=1e-15)
    assert r.slope(s) == pytest.approx(expected_slope, abs=1e-15)


# ----------------------------------------------------------------- csv playback

def write_csv(tmp_path, text, name="profile.csv"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_csv_playback_interpolates_and_holds_ends(tmp_path):
    path = write_csv(tmp_path, "distance,height,comment\n0,0,a\n1.0,0.01,b\n3.0,-0.01,c\n")
    r = make_road("csv", {"csv.file": str(path)})
    assert r.height(0.5) == pytest.approx(0.005)
    assert r.height(2.0) == pytest.approx(0.0, abs=1e-15)
    assert r.slope(2.0) == pytest.approx(-0.01)
    assert r.height(1.0) == pytest.approx(0.01)
    assert r.height(-2.0) == 0.0 and r.slope(-2.0) == 0.0     # before the first sample
    assert r.height(100.0) == -0.01 and r.slope(100.0) == 0.0  # hold the last height


def test_csv_header_is_case_insensitive_and_columns_may_be_reordered(tmp_path):
    path = write_csv(tmp_path, " Height , Distance\n0.0,0\n0.02,2\n")
    assert make_road("csv", {"csv.file": str(path)}).height(1.0) == pytest.approx(0.01)


@pytest.mark.parametrize("text,fragment", [
    ("dist,height\n0,0\n1,0\n", "lacks column(s) distance"),
    ("distance,height\n0,0\n2,0\n1,0\n", "row 4: distance 1.0 m is not greater"),
    ("distance,height\n0,0\n1,nan\n", "row 3: height is not finite"),
    ("distance,height\n0,0\n1,abc\n", "row 3: height is not a number"),
    ("distance,height\n0,0\n1\n", "row 3: height is not a number"),
    ("distance,height\n0,0\n", "at least 2 data rows"),
    ("", "empty file"),
], ids=["missing-column", "non-monotonic", "nan", "non-number", "short-row", "one-row", "empty"])
def test_csv_bad_input_names_file_and_row(tmp_path, text, fragment):
    path = write_csv(tmp_path, text, name="bad_profile.csv")
    with pytest.raises(ValueError) as info:
        make_road("csv", {"csv.file": str(path)})
    assert "bad_profile.csv" in str(info.value)
    assert fragment in str(info.value)


def test_csv_unreadable_file_names_it(tmp_path):
    missing = tmp_path / "no_such_road.csv"
    with pytest.raises(ValueError, match="no_such_road.csv.*cannot read"):
        make_road("csv", {"csv.file": str(missing)})


def test_csv_without_file_parameter_raises():
    with pytest.raises(ValueError, match="csv.file"):
        make_road("csv", {})


# ----------------------------------------------------------------- factory and parameter sets

@pytest.mark.parametrize("profile,params,fragment", [
    ("gravel", {}, "unknown road profile 'gravel'"),
    ("iso8608", {"roughness_class": "Z"}, "'roughness_class'.*'Z'"),
    ("iso8608", {"roughness_class": 3}, "'roughness_class'.*3"),
    ("iso8608", {"bump.hieght": 0.1}, "unknown road parameter.*'bump.hieght'"),
    ("iso8608", {"iso.spatial_step": -0.01}, "'iso.spatial_step' must be > 0"),
    ("iso8608", {"iso.cutoff": 0.0}, "'iso.cutoff' must be > 0"),
    ("iso8608", {"seed": 1.5}, "'seed' must be an integer"),
    ("iso8608", {"seed": True}, "'seed' must be an integer"),
    ("iso8608", {"speed": -1.0}, "'speed' must be >= 0"),
    ("iso8608", {"speed": math.nan}, "'speed' must be finite"),
    ("iso8608", {"profile": "bump"}, "contradicts"),
    ("sine", {"sine.wavelength": 0.0}, "'sine.wavelength' must be > 0"),
    ("bump", {"bump.length": -1.0}, "'bump.length' must be > 0"),
    ("bump", {"bump.height": "5cm"}, "'bump.height' must be a number"),
    ("iso8608_sines", {"sines.n_min": 2.0, "sines.n_max": 1.0}, "'sines.n_max'"),
    ("iso8608_sines", {"sines.count": 0}, "'sines.count' must be >= 1"),
], ids=["profile", "class-letter", "class-type", "typo-key", "step", "cutoff", "seed-frac",
        "seed-bool", "speed-neg", "speed-nan", "profile-clash", "wavelength", "bump-length",
        "bump-height-str", "sines-band", "sines-count"])
def test_bad_parameters_raise_value_error_naming_them(profile, params, fragment):
    with pytest.raises(ValueError, match=fragment):
        make_road(profile, params)


def test_other_variants_keys_are_accepted_and_ignored():
    everything = {k: default for k, (default, _, _) in road.PARAMETERS.items()}
    everything["profile"] = "sine"
    r = make_road(None, everything)
    assert isinstance(r, road.SineRoad)


def test_lowercase_class_and_integral_float_seed_accepted():
    a = make_road("iso8608", {"roughness_class": "c", "seed": 5.0})
    b = make_road("iso8608", {"roughness_class": "C", "seed": 5})
    assert a.gd_n0 == 256e-6 and a.grid_heights(100) == b.grid_heights(100)


def test_defaults_are_class_c_at_50_kmh():
    r = make_road(None, {})
    assert isinstance(r, road.Iso8608FilteredNoiseRoad)
    assert r.gd_n0 == 256e-6 and r.speed == pytest.approx(13.8889, rel=1e-4)
    assert r.spatial_step == 0.02 and r.cutoff == 0.011


@pytest.mark.parametrize("name,kind", [
    ("road-iso8608-class-c", road.Iso8608FilteredNoiseRoad),
    ("road-iso8608-sines-class-c", road.Iso8608SinesRoad),
    ("road-bump-50mm", road.BumpRoad),
    ("road-sine-10mm-10m", road.SineRoad),
], ids=["iso8608", "sines", "bump", "sine"])
def test_parameter_sets_build_their_road(name, kind):
    pset = load_parameter_set(name)
    assert pset.component == "road"
    r = make_road(pset.variant, pset.values)
    assert isinstance(r, kind)
    assert r.speed == pytest.approx(50 / 3.6, rel=1e-12)
    for key, unit in pset.units.items():
        assert unit == road.PARAMETERS[key][1], key


def test_class_c_set_is_the_papers_road():
    r = make_road("iso8608", load_parameter_set("road-iso8608-class-c").values)
    assert r.gd_n0 == pytest.approx(256e-6, rel=1e-12)
    assert r.cutoff == pytest.approx(0.011)
