"""Ride-comfort and road-holding metrics (KPIs) of a quarter-car time history.

Not part of the pure physics core: this module runs in the master, after a
simulation, and uses numpy and scipy.

ISO 2631-1 frequency weighting
------------------------------
The weightings are the products of the four analogue filters of ISO 2631-1:1997
Annex A (project domain reference, section 6), with s = j*2*pi*f and w_i = 2*pi*f_i:

* band-limiting high-pass, 2nd order Butterworth, f1 = 0.4 Hz, Q1 = 1/sqrt(2):
  s^2 / (s^2 + w1/Q1*s + w1^2)
* band-limiting low-pass, 2nd order Butterworth, f2 = 100 Hz, Q2 = 1/sqrt(2):
  w2^2 / (s^2 + w2/Q2*s + w2^2)
* acceleration-velocity transition: (1 + s/w3) / (1 + s/(Q4*w4) + s^2/w4^2)
* upward step: (w5/w6)^2 * (1 + s/(Q5*w5) + s^2/w5^2) / (1 + s/(Q6*w6) + s^2/w6^2)

========  =====  =====  ====  =====  ====  =====  ====
weighting  f3     f4     Q4    f5     Q5    f6     Q6
========  =====  =====  ====  =====  ====  =====  ====
Wk (z)    12.5   12.5   0.63  2.37   0.91  3.35   0.91
Wd (x,y)  2      2      0.63  inf    -     inf    -
========  =====  =====  ====  =====  ====  =====  ====

(frequencies in Hz; an infinite f5 = f6 removes the upward step.)
At the nominal one-third-octave centre frequencies 0.1 .. 400 Hz this
reproduces the standard's Table 3 factors to within their printed rounding
(largest deviation 0.28 %, Wk at 80 Hz), see tests/test_metrics.py.

How the weighting is applied: in the frequency domain, not by a bilinear filter
-------------------------------------------------------------------------------
The signal's DFT is multiplied by the exact analogue response H(j*2*pi*f_k) at
the DFT bin frequencies f_k.  A bilinear (Tustin) discretisation maps the
analogue frequency axis onto [0, fs/2) through tan(); at the fs ~ 1 kHz of the
co-simulation that squeezes the 100 Hz low-pass region: at 400 Hz the
bilinear filter's gain is the analogue gain at about 980 Hz, i.e. 93 % too
small (7 % at 100 Hz).  Pre-warping fixes one frequency per section only.  The FFT route has
no warping at all, up to the Nyquist frequency; content above Nyquist is
absent from a sampled signal anyway.

Two ways of treating the record's ends (``method=``):

``"causal"`` (default)
    The record is zero-padded by ``30 / sigma_min`` seconds (sigma_min: the
    slowest pole decay rate of the weighting, 1.78 1/s for Wk and Wd, so
    about 17 s) before the FFT, so the circular convolution equals the linear
    one: the output is the analogue filter (magnitude AND phase) driven by the
    record, starting at rest at the first sample.  This is what an instrument
    riding in the car measures, and it is right for a simulation that starts
    at static equilibrium.  Starting from rest has a transient (0.4 Hz
    high-pass: time constant about 0.56 s); ``discard`` (s) drops the first
    part of the weighted signal from the RMS.  ``kpis`` weights the whole
    record, warm-up included, so the warm-up also settles this transient.
``"periodic"``
    Parseval's theorem on the record's own DFT with |H|: the record is taken
    as one period of a periodic signal.  Exact for periodic records (a sine
    with a whole number of cycles).  For a non-periodic record, the jump
    between its last and first samples leaks broadband energy; on 10 s windows
    of quarter-car body acceleration this biased the RMS by +0.35 % on
    average and up to +2.6 % (the causal method: 0.05 % and 0.6 %, against the
    steady-state weighted signal of a long record).

KPIs
----
``kpis`` returns SI values computed on the samples with time >= warmup.  RMS
is the root mean square about zero (not the standard deviation): the signals
must be deviations from static equilibrium (for the tyre deflection this is
what makes kt * tyre_deflection the dynamic tyre load).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

__all__ = [
    "WEIGHTINGS",
    "frequency_response",
    "wk_weighting",
    "wd_weighting",
    "weighted_signal",
    "weighted_rms",
    "rms",
    "peak",
    "kpis",
    "KPI_SIGNALS",
]

_Q_BUTTERWORTH = 1.0 / math.sqrt(2.0)

#: ISO 2631-1:1997 Annex A weighting parameters (frequencies in Hz, Q dimensionless).
WEIGHTINGS: dict[str, dict[str, float]] = {
    "Wk": {"f1": 0.4, "f2": 100.0, "f3": 12.5, "f4": 12.5, "q4": 0.63,
           "f5": 2.37, "q5": 0.91, "f6": 3.35, "q6": 0.91},
    "Wd": {"f1": 0.4, "f2": 100.0, "f3": 2.0, "f4": 2.0, "q4": 0.63,
           "f5": math.inf, "q5": 1.0, "f6": math.inf, "q6": 1.0},
}

#: Signal names ``kpis`` requires.
KPI_SIGNALS = ("body_acceleration", "suspension_deflection", "tyre_deflection")

_METHODS = ("causal", "periodic")

# Padding of the causal method, in slowest-pole time constants: exp(-30) ~ 1e-13
# of the impulse response is left to wrap around.
_PAD_TIME_CONSTANTS = 30.0


def _weighting_parameters(weighting: str) -> dict[str, float]:
    try:
        return WEIGHTINGS[weighting]
    except (KeyError, TypeError):
        raise ValueError(
            f"weighting={weighting!r} is not supported; choose one of {sorted(WEIGHTINGS)}"
        ) from None


def _sections(weighting: str) -> list[tuple[list[float], list[float]]]:
    """Analogue sections of a weighting as (numerator, denominator) in s, highest power first."""
    p = _weighting_parameters(weighting)
    w1, w2, w3, w4 = (2.0 * math.pi * p[k] for k in ("f1", "f2", "f3", "f4"))
    q = _Q_BUTTERWORTH
    sections = [
        ([1.0, 0.0, 0.0], [1.0, w1 / q, w1 * w1]),
        ([w2 * w2], [1.0, w2 / q, w2 * w2]),
        ([1.0 / w3, 1.0], [1.0 / (w4 * w4), 1.0 / (p["q4"] * w4), 1.0]),
    ]
    if math.isfinite(p["f5"]):
        w5, w6 = 2.0 * math.pi * p["f5"], 2.0 * math.pi * p["f6"]
        g = (w5 / w6) ** 2
        sections.append(
            ([g / (w5 * w5), g / (p["q5"] * w5), g],
             [1.0 / (w6 * w6), 1.0 / (p["q6"] * w6), 1.0])
        )
    return sections


def _slowest_decay_rate(weighting: str) -> float:
    """Smallest |Re(pole)| of the weighting, 1/s."""
    return min(float(np.min(-np.roots(den).real)) for _, den in _sections(weighting))


def _frequencies(f, name: str = "f") -> np.ndarray:
    try:
        arr = np.asarray(f, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numeric frequencies in Hz, got {f!r}") from None
    bad = ~np.isfinite(arr) | (arr < 0.0)
    if np.any(bad):
        value = arr[bad].flat[0]
        raise ValueError(f"{name} must be finite frequencies >= 0 Hz, got {value!r}")
    return arr


def frequency_response(f, weighting: str = "Wk"):
    """Complex analogue response H(j*2*pi*f) of an ISO 2631-1 weighting.

    f: frequency or array of frequencies, Hz, finite and >= 0.
    weighting: "Wk" (vertical) or "Wd" (horizontal).
    Returns a complex (dimensionless) of the same shape as f.
    """
    freq = _frequencies(f)
    s = 2j * math.pi * freq
    h = np.ones_like(s)
    for num, den in _sections(weighting):
        h = h * np.polyval(num, s) / np.polyval(den, s)
    return complex(h) if h.ndim == 0 else h


def wk_weighting(f):
    """|Wk(f)|: ISO 2631-1 vertical weighting factor (dimensionless) at f (Hz, >= 0)."""
    return np.abs(frequency_response(f, "Wk"))


def wd_weighting(f):
    """|Wd(f)|: ISO 2631-1 horizontal weighting factor (dimensionless) at f (Hz, >= 0)."""
    return np.abs(frequency_response(f, "Wd"))


def _as_signal(x, name: str, min_length: int = 1) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"signal {name!r} must be a 1-D numeric array") from None
    if arr.ndim != 1:
        raise ValueError(f"signal {name!r} must be 1-D, got shape {arr.shape}")
    if arr.size < min_length:
        raise ValueError(
            f"signal {name!r} needs at least {min_length} samples, got {arr.size}"
        )
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ValueError(
            f"signal {name!r} is not finite at index {bad[0]} (value {arr[bad[0]]!r}); "
            f"{bad.size} non-finite samples"
        )
    return arr


def _positive(value, name: str, unit: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number in {unit}, got {value!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be finite and > 0 {unit}, got {value!r}")
    return v


def weighted_signal(signal, fs: float, weighting: str = "Wk") -> np.ndarray:
    """Frequency-weighted time history (method "causal", see module docstring).

    signal: acceleration samples, m/s^2, uniformly sampled, at least 2.
    fs: sampling frequency, Hz.
    weighting: "Wk" or "Wd".
    Returns the weighted acceleration, m/s^2, same length: the output of the
    analogue weighting filter driven by the signal, starting at rest.
    """
    x = _as_signal(signal, "signal", min_length=2)
    fs = _positive(fs, "fs", "Hz")
    _weighting_parameters(weighting)
    pad = int(math.ceil(_PAD_TIME_CONSTANTS / _slowest_decay_rate(weighting) * fs))
    m = next_fast_len(x.size + pad)
    spectrum = np.fft.rfft(x, m)
    response = frequency_response(np.fft.rfftfreq(m, 1.0 / fs), weighting)
    return np.fft.irfft(spectrum * response, m)[: x.size]


def next_fast_len(n: int) -> int:
    """The smallest 5-smooth number (2^a 3^b 5^c) >= n: a length numpy's pocketfft transforms fastest, and
    the one scipy.fft.next_fast_len(n, real=True) gives. numpy.fft, not scipy.fft, because importing
    scipy.fft costs about 0.25 s, as much as the simulation of a 10 s run (issue 17); for these lengths both
    run the same pocketfft code and give the same bits (tests/test_metrics_fft.py)."""
    if n <= 6:
        return max(int(n), 1)
    best = 1 << (int(n) - 1).bit_length()   # a power of two >= n
    p5 = 1
    while p5 < best:
        p35 = p5
        while p35 < best:
            p2 = p35 << max(0, (int(n) - 1) // p35).bit_length()   # p35 * 2^k >= n, k smallest
            while p2 // 2 >= n:
                p2 //= 2
            best = min(best, p2)
            p35 *= 3
        p5 *= 5
    return best


def _periodic_weighted_rms(x: np.ndarray, fs: float, weighting: str) -> float:
    n = x.size
    spectrum = np.fft.rfft(x)
    gain = np.abs(frequency_response(np.fft.rfftfreq(n, 1.0 / fs), weighting))
    # One-sided Parseval: every bin but DC (and Nyquist, for even n) stands for two.
    fold = np.full(spectrum.size, 2.0)
    fold[0] = 1.0
    if n % 2 == 0:
        fold[-1] = 1.0
    return math.sqrt(float(np.sum(fold * np.abs(gain * spectrum) ** 2)) / n**2)


def weighted_rms(signal, fs: float, weighting: str = "Wk", *,
                 method: str = "causal", discard: float = 0.0) -> float:
    """ISO 2631-1 frequency-weighted RMS acceleration, m/s^2.

    signal: acceleration samples, m/s^2, uniformly sampled, at least 2.
    fs: sampling frequency, Hz.
    weighting: "Wk" (vertical, default) or "Wd" (horizontal).
    method: "causal" (analogue filter from rest, default) or "periodic"
        (record taken as one period); see the module docstring.
    discard: s, initial part of the weighted signal left out of the RMS
        (filter start-up transient); "causal" only.
    """
    x = _as_signal(signal, "signal", min_length=2)
    fs = _positive(fs, "fs", "Hz")
    _weighting_parameters(weighting)
    if method not in _METHODS:
        raise ValueError(f"method={method!r} is not supported; choose one of {_METHODS}")
    try:
        discard = float(discard)
    except (TypeError, ValueError):
        raise ValueError(f"discard must be a duration in s, got {discard!r}") from None
    if not (math.isfinite(discard) and discard >= 0.0):
        raise ValueError(f"discard must be finite and >= 0 s, got {discard!r}")
    if method == "periodic":
        if discard:
            raise ValueError(f"discard={discard!r} s applies to method 'causal' only")
        return _periodic_weighted_rms(x, fs, weighting)
    first = int(math.ceil(discard * fs - 1e-9))
    if first >= x.size:
        raise ValueError(
            f"discard={discard!r} s leaves no samples of a {x.size / fs!r} s signal"
        )
    return rms(weighted_signal(x, fs, weighting)[first:], name="weighted signal")


def rms(x, name: str = "x") -> float:
    """Root mean square about zero of the samples x (same unit as x)."""
    a = _as_signal(x, name)
    return math.sqrt(float(np.mean(a * a)))


def peak(x, name: str = "x") -> float:
    """Largest absolute sample of x (same unit as x)."""
    a = _as_signal(x, name)
    return float(np.max(np.abs(a)))


KPI_NAMES = ("rms_body_acceleration", "rms_body_acceleration_wk", "peak_body_acceleration",
             "rms_suspension_deflection", "peak_suspension_deflection", "rms_tyre_deflection",
             "peak_tyre_deflection", "rms_dynamic_tyre_load", "rms_dynamic_tyre_load_relative",
             "peak_dynamic_tyre_load")
_TYRE_LOAD = ("rms_dynamic_tyre_load", "peak_dynamic_tyre_load", "rms_dynamic_tyre_load_relative")


def kpis(time, signals: Mapping[str, object], *, warmup: float, kt: float,
         static_load: float, dt_rtol: float = 1e-6) -> dict[str, float]:
    """Comfort and road-holding KPIs of a quarter-car run, SI units.

    time: sample times, s, strictly increasing with a uniform step (relative
        spread of the steps <= dt_rtol), at least 2 samples.
    signals: mapping with (at least) the 1-D arrays, same length as time:
        "body_acceleration" (m/s^2), "suspension_deflection" (m),
        "tyre_deflection" (m), each a deviation from static equilibrium.
        Other keys are ignored.
    warmup: s; samples with time < warmup are left out of every KPI.  The Wk
        filter still runs over them (from rest at time[0]), so the warm-up
        settles its transient too.
    kt: tyre stiffness, N/m, > 0.
    static_load: static wheel load (ms + mu) * g, N, > 0.

    Returns a dict with rms_body_acceleration, rms_body_acceleration_wk,
    peak_body_acceleration (m/s^2); rms_suspension_deflection,
    peak_suspension_deflection, rms_tyre_deflection, peak_tyre_deflection (m);
    rms_dynamic_tyre_load, peak_dynamic_tyre_load (N, kt * tyre deflection);
    rms_dynamic_tyre_load_relative (rms_dynamic_tyre_load / static_load, 1).
    ValueError (the first reason of ``kpi_values``) if any of them cannot be
    computed or is not finite.
    """
    values, failures = kpi_values(time, signals, warmup=warmup, kt=kt, static_load=static_load, dt_rtol=dt_rtol)
    if failures:
        raise ValueError(next(iter(failures.values())))
    return values


def kpi_values(time, signals: Mapping[str, object], *, warmup: float, kt: float,
               static_load: float, dt_rtol: float = 1e-6) -> tuple[dict[str, float], dict[str, str]]:
    """``kpis`` without raising: (the KPIs that could be computed, {KPI: why it could not}).

    Bad signals or warm-up fail every KPI; a bad kt only the three tyre-load KPIs, a bad static_load
    only rms_dynamic_tyre_load_relative; a KPI that comes out inf or NaN fails with its value. A run
    that finished keeps what could be computed (master.run), instead of losing everything to one
    unusable parameter (a body mass of 1e308 kg gives an infinite static load, say)."""
    try:
        acc, acc_wk, defl, tyre = _kpi_signals(time, signals, warmup, dt_rtol)
    except ValueError as exc:
        return {}, dict.fromkeys(KPI_NAMES, str(exc))
    rms_tyre = rms(tyre, "tyre_deflection")
    peak_tyre = peak(tyre, "tyre_deflection")
    values = {
        "rms_body_acceleration": rms(acc, "body_acceleration"),
        "rms_body_acceleration_wk": rms(acc_wk, "body_acceleration"),
        "peak_body_acceleration": peak(acc, "body_acceleration"),
        "rms_suspension_deflection": rms(defl, "suspension_deflection"),
        "peak_suspension_deflection": peak(defl, "suspension_deflection"),
        "rms_tyre_deflection": rms_tyre,
        "peak_tyre_deflection": peak_tyre,
    }
    failures = {}
    try:
        kt = _positive(kt, "kt", "N/m")
    except ValueError as exc:
        failures.update(dict.fromkeys(_TYRE_LOAD, str(exc)))
    else:
        values["rms_dynamic_tyre_load"] = kt * rms_tyre
        values["peak_dynamic_tyre_load"] = kt * peak_tyre
        try:
            values["rms_dynamic_tyre_load_relative"] = kt * rms_tyre / _positive(static_load, "static_load", "N")
        except ValueError as exc:
            failures["rms_dynamic_tyre_load_relative"] = str(exc)
    for name, value in list(values.items()):
        if not math.isfinite(value):
            failures[name] = f"{name} is {value!r} (not finite)"
            del values[name]
    return ({name: values[name] for name in KPI_NAMES if name in values},
            {name: failures[name] for name in KPI_NAMES if name in failures})


def _kpi_signals(time, signals, warmup, dt_rtol):
    """The checked signals after the warm-up (the body acceleration Wk-weighted too); ValueError if unusable."""
    t = _as_signal(time, "time", min_length=2)
    if not isinstance(signals, Mapping):
        raise ValueError(f"signals must be a mapping of name -> array, got {type(signals).__name__}")
    missing = [k for k in KPI_SIGNALS if k not in signals]
    if missing:
        raise ValueError(f"signals lack {missing}; required: {list(KPI_SIGNALS)}")
    data = {}
    for key in KPI_SIGNALS:
        arr = _as_signal(signals[key], key)
        if arr.size != t.size:
            raise ValueError(
                f"signal {key!r} has {arr.size} samples but time has {t.size}"
            )
        data[key] = arr
    dt_rtol = _positive(dt_rtol, "dt_rtol", "(relative)")
    try:
        warmup = float(warmup)
    except (TypeError, ValueError):
        raise ValueError(f"warmup must be a duration in s, got {warmup!r}") from None
    if not math.isfinite(warmup) or warmup < 0.0:
        raise ValueError(f"warmup must be finite and >= 0 s, got {warmup!r}")

    steps = np.diff(t)
    if np.any(steps <= 0.0):
        i = int(np.flatnonzero(steps <= 0.0)[0])
        raise ValueError(
            f"signal 'time' must be strictly increasing: time[{i}]={t[i]!r}, "
            f"time[{i + 1}]={t[i + 1]!r}"
        )
    dt = float(np.mean(steps))
    spread = float(np.max(np.abs(steps - dt))) / dt
    if spread > dt_rtol:
        raise ValueError(
            f"signal 'time' has a non-uniform step (relative spread {spread:.3g} > "
            f"dt_rtol={dt_rtol:g}); the Wk weighting needs a uniform sampling frequency"
        )

    keep = t >= warmup
    if np.count_nonzero(keep) < 2:
        raise ValueError(
            f"warmup={warmup!r} s leaves {np.count_nonzero(keep)} samples; "
            f"time runs from {t[0]!r} to {t[-1]!r} s"
        )

    acc = data["body_acceleration"]
    acc_wk = weighted_signal(acc, 1.0 / dt, "Wk")
    return acc[keep], acc_wk[keep], data["suspension_deflection"][keep], data["tyre_deflection"][keep]
