"""Identification of the tanh damper model from sine-test data (Meng & Zhou 2019 section 3.3).

Input: a CSV with columns ``time,displacement,velocity,force,current`` (SI;
the format is ``docs/damper-test-data.md``), e.g. ``rig.csv`` of
:mod:`mrcosim.studies.rig` or a real test machine's export. Output
(:func:`write_identification`): ``identified.json``, a parameter set
``damper-tanh-identified.toml`` in the ``models/`` format (loads with
``load_parameter_set(path)`` and ``make_damper("tanh", ...)``; the rig and
every scenario take it as ``parameter_set = "path/to/file.toml"``), and plots.

Method
------
1. Group the rows by ``current`` (values equal after rounding to
   :data:`CURRENT_RESOLUTION` = 1e-6 A form one level; rows of one level need
   not be contiguous).
2. Per level fit ``theta = (c0, k0, alpha, beta, nu, f0)`` (SI: N*s/m, N/m, N,
   s/m, m/s, N) of::

       F = c0*v + k0*x + alpha*tanh(beta*(v + nu*sgn(x))) + f0

   with ``sgn(x) = tanh(x/eps)``, ``eps = sign_smoothing`` (default 1e-4 m, the
   value of every shipped tanh set, so the fitted model is the one the Damper
   FMU evaluates; 0 = exact sign), by minimising the NRMSE (below) with
   ``scipy.optimize.differential_evolution`` at the paper's settings
   (REFERENCE section 2): ``strategy='rand1bin'`` (classic DE/rand/1/bin),
   ``mutation=0.5`` (F), ``recombination=0.8`` (CR), ``maxiter=400``
   (generations). Project choices, all in :class:`DESettings`:

   * ``popsize=15``: SciPy's multiplier, 15 x 6 = 90 members (SciPy's default;
     the paper gives no population size, and Storn & Price's rule of thumb is
     5-10 times the number of parameters). One level costs about 0.1-0.5 s.
   * ``updating='deferred'``: the whole generation is evaluated before
     selection, as in Storn & Price's DE; it allows the vectorised cost
     (``workers=1``) and the process pool (``workers>1``) with one algorithm,
     and both give the same generations and result. SciPy starts the pool
     with the ``forkserver`` method, which re-imports ``__main__``: a script
     calling :func:`identify` with ``workers > 1`` needs an
     ``if __name__ == "__main__":`` guard. The pool only pays off for long
     records (for 500 samples per level it is slower than the vectorised cost).
   * ``tol=0.01`` (SciPy default) and ``atol=1e-4``: DE stops when the spread
     of the population's NRMSE falls below ``atol + tol*mean``. Without
     ``atol`` a perfect fit (noise-free data, NRMSE -> 0) never meets the
     relative criterion and DE reports non-convergence after 400 generations.
   * ``init='latinhypercube'``, ``rng=seed`` (default 0): deterministic.
   * Bounds, scaled by the data of the level (``Fr`` = half the force range,
     ``Fm`` its mid value, ``vmax``, ``xmax`` the largest |v|, |x|):
     ``c0 in [0, 2*Fr/vmax]``, ``k0 in [-Fr/xmax, Fr/xmax]``,
     ``alpha in [0, 1.5*Fr]``, ``beta in [0, 100/vmax]``,
     ``nu in [-0.5*vmax, 0.5*vmax]``, ``f0 in [Fm - 0.5*Fr, Fm + 0.5*Fr]``.
     Each is at least twice what a force of that size can need (c0*vmax or
     alpha alone cannot exceed the force range; beta*vmax = 100 is a step
     sharper than any sampled loop resolves); scaling by the data makes the
     same bounds serve a 100 N damper and a 10 kN one. A fitted value within
     1e-6 of a bound (relative to the bound width) is flagged ``at_bound``.
   * Polish: SciPy's built-in polish (L-BFGS-B) is off; instead
     ``scipy.optimize.least_squares`` (trust-region reflective, analytic
     Jacobian, same bounds, tolerances 1e-12) starts from DE's best member.
     DE locates the basin; the least-squares step pins the parameters that
     carry little force (k0*xmax is about 8 N of 1500 N at 0.3 A, f0 0.13 N),
     which DE alone, stopped by ``atol``, leaves at up to 90 % (k0) and 600 %
     (f0) error on noise-free data (docs/identification.md).
   * Standard errors from the Jacobian at the optimum,
     ``sqrt(diag(s^2*(J'J)^-1))`` with ``s^2 = SSR/(n - 6)``: valid for white
     force noise, a statement of identifiability, not a guarantee.
3. Each current-dependent parameter (c0, k0, alpha, nu; paper eq. 6-9) gets
   ``p(I) = p_0 + p_1*I + p_2*I^2`` (the ``tanh.p_k`` keys of the parameter
   sets) by linear least squares over the levels (unweighted), with
   ``p_0 >= 0`` for c0 and alpha (the Damper model requires a passive damper at
   0 A; the bound is inactive whenever the free fit already satisfies it).
   With two levels the fit is linear (``p_2 = 0``). beta and f0 are constant in
   the paper (Table 1: one value each, REFERENCE section 1): they are the mean
   of the per-level fits, and their spread (standard deviation, min, max) is
   reported so a current dependence shows.
4. Validation: the NRMSE of the final set (polynomials, mean beta and f0) on
   every level is reported next to the per-level fit's.

NRMSE (per level) = RMS(F_measured - F_model) / (max F_measured - min F_measured).

A level fails (:class:`IdentificationFailed`, nothing is written) when DE did
not converge (``result.success`` False: 400 generations used up), the
least-squares polish failed, or the NRMSE exceeds ``max_nrmse`` (default 0.10).
Bad data raises :class:`DataError` naming the file, line and column.
"""
from __future__ import annotations

import csv
import hashlib
import json
import math
import time as _time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

PARAMS = ("c0", "k0", "alpha", "beta", "nu", "f0")
UNITS = {"c0": "N.s/m", "k0": "N/m", "alpha": "N", "beta": "s/m", "nu": "m/s", "f0": "N"}
CURRENT_DEPENDENT = ("c0", "k0", "alpha", "nu")
CONSTANT = ("beta", "f0")
POWER_UNITS = {  # units of p_0, p_1, p_2 in the models/ sets
    "c0": ("N.s/m", "N.s/(m.A)", "N.s/(m.A2)"), "k0": ("N/m", "N/(m.A)", "N/(m.A2)"),
    "alpha": ("N", "N/A", "N/A2"), "nu": ("m/s", "m/(s.A)", "m/(s.A2)"),
}
REQUIRED_COLUMNS = ("time", "displacement", "velocity", "force", "current")
CURRENT_RESOLUTION = 1e-6          # A: currents closer than this are one level
MIN_SAMPLES_PER_CYCLE = 50         # see docs/damper-test-data.md
MIN_CYCLES = 0.95                  # one full cycle, 5 % slack (noise, a sample interval missing)
NRMSE_DEFINITION = "RMS(F_measured - F_model) / (max(F_measured) - min(F_measured)), per current level"
SET_NAME = "damper-tanh-identified"


class DataError(ValueError):
    """The test data cannot be used; the message names the file, the line and the column."""


class IdentificationFailed(RuntimeError):
    """At least one level did not converge or fits worse than allowed; ``fits`` holds every level."""

    def __init__(self, message: str, fits: list):
        super().__init__(message)
        self.fits = fits


# --------------------------------------------------------------------------- data

@dataclass
class TestData:
    """Rows of a sine test, SI; ``lines`` are the file's line numbers of the rows (1 = header line)."""
    path: Path
    time: np.ndarray
    displacement: np.ndarray
    velocity: np.ndarray
    force: np.ndarray
    current: np.ndarray
    lines: np.ndarray
    sha256: str = ""


@dataclass
class Level:
    """The rows of one current level."""
    current: float
    index: np.ndarray          # row indices into TestData
    cycles: float              # displacement cycles covered (count_cycles)
    samples_per_cycle: float


def read_test_csv(path: str | Path) -> TestData:
    """Read and check a test CSV (see ``docs/damper-test-data.md``); raises :class:`DataError`.

    Lines starting with ``#`` and blank lines are skipped; the first other line
    is the header; columns may come in any order, extra columns are ignored.
    Every row must give a finite number in each required column; time must
    increase strictly.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise DataError(f"{path}: file not found") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DataError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    reader = csv.reader(text.splitlines())
    header, col, rows, lines = None, None, [], []
    for fields in reader:
        line = reader.line_num
        if not fields or all(not f.strip() for f in fields) or fields[0].lstrip().startswith("#"):
            continue
        names = [f.strip() for f in fields]
        if header is None:
            header = names
            dup = sorted({n for n in names if names.count(n) > 1})
            if dup:
                raise DataError(f"{path}: line {line}: column(s) {', '.join(dup)} appear more than once in the header")
            missing = [c for c in REQUIRED_COLUMNS if c not in names]
            if missing:
                raise DataError(f"{path}: line {line}: missing column(s) {', '.join(missing)}; the header is "
                                f"{','.join(names)!r}, required: {','.join(REQUIRED_COLUMNS)} (SI units)")
            col = {c: names.index(c) for c in REQUIRED_COLUMNS}
            continue
        if len(fields) != len(header):
            raise DataError(f"{path}: line {line}: {len(fields)} fields, the header has {len(header)}")
        row = []
        for c in REQUIRED_COLUMNS:
            cell = fields[col[c]].strip()
            try:
                value = float(cell)
            except ValueError:
                what = "is empty" if not cell else f"{cell!r} is not a number"
                raise DataError(f"{path}: line {line}, column '{c}': {what}") from None
            if not math.isfinite(value):
                raise DataError(f"{path}: line {line}, column '{c}': {cell!r} is not a finite number "
                                f"(NaN/inf rows are not accepted: repair or delete them)")
            row.append(value)
        rows.append(row)
        lines.append(line)
    if header is None:
        raise DataError(f"{path}: no header line (expected {','.join(REQUIRED_COLUMNS)})")
    if not rows:
        raise DataError(f"{path}: no data rows after the header")
    data = np.array(rows, dtype=float)
    lines = np.array(lines)
    t = data[:, 0]
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        i = int(bad[0]) + 1
        raise DataError(f"{path}: line {lines[i]}, column 'time': {t[i]!r} s does not increase from the previous "
                        f"row's {t[i - 1]!r} s (line {lines[i - 1]}); time must increase strictly")
    return TestData(path, t, data[:, 1], data[:, 2], data[:, 3], data[:, 4], lines,
                    hashlib.sha256(raw).hexdigest())


# Magnitudes outside these ranges point to a unit mistake (the columns are SI): a vehicle or test-rig
# MR damper gives 10 N .. 100 kN (Meng & Zhou's: 1.5 kN at 0.3 A), strokes of 0.1 mm .. 0.5 m and
# 1 mA .. 10 A. A force in kN reads 1000 times too small, a displacement in mm 1000 times too large:
# both land outside, and DE would fit a damper 1000 times too weak or too strong without complaint.
PLAUSIBLE_PEAKS = {  # column -> (lowest, highest plausible peak, SI unit, unit if too large, unit if too small)
    "displacement": (1e-4, 0.5, "m", "mm", "km"), "velocity": (1e-4, 10.0, "m/s", "mm/s", "km/s"),
    "force": (10.0, 1e5, "N", "mN", "kN"), "current": (1e-3, 10.0, "A", "mA", "kA")}


def unit_warnings(data: TestData) -> list[str]:
    """Warnings where the data's magnitudes point to a unit mistake (``PLAUSIBLE_PEAKS``), and where the
    velocity column is not the time derivative of the displacement column in the same unit system."""
    out = []
    for column, (low, high, unit, larger, smaller) in PLAUSIBLE_PEAKS.items():
        peak = float(np.max(np.abs(getattr(data, column))))
        if column == "current" and peak == 0.0:
            continue   # a test at 0 A only is possible
        if not low <= peak <= high:
            bound, guess = (f"above {high:g}", larger) if peak > high else (f"below {low:g}", smaller)
            out.append(f"{data.path}: column '{column}': peak {peak:.4g} {unit} is {bound} {unit}, implausible for "
                       f"an MR damper test: is it in {guess}? (the columns must be SI)")
    t, x, v = data.time, data.displacement, data.velocity
    if t.size >= 3:
        derivative = np.gradient(x, t)
        rms_d, rms_v = float(np.sqrt(np.mean(derivative ** 2))), float(np.sqrt(np.mean(v ** 2)))
        if rms_d > 0.0 and rms_v > 0.0 and not 0.2 <= rms_v / rms_d <= 5.0:
            out.append(f"{data.path}: column 'velocity' is {rms_v / rms_d:.3g} times the time derivative of "
                       f"'displacement' (RMS): are displacement and velocity in the same length unit (m, m/s)?")
    return out


def count_cycles(x: np.ndarray, v: np.ndarray) -> float:
    """Displacement cycles covered by the samples: the phase of the (x, v) orbit, summed.

    For a sine ``x = A*sin(w*t)``, ``v = A*w*cos(w*t)`` the point
    ``((v - mid)/half range, (x - mid)/half range)`` runs round the unit circle once
    per period; the sum of its angle increments (each wrapped to (-pi, pi]) over
    2*pi counts the cycles, fractions included, whatever the starting phase.
    """
    def unit(a):
        lo, hi = float(np.min(a)), float(np.max(a))
        return None if hi <= lo else (a - 0.5 * (lo + hi)) / (0.5 * (hi - lo))
    ux, uv = unit(np.asarray(x, dtype=float)), unit(np.asarray(v, dtype=float))
    if ux is None or uv is None or ux.size < 2:
        return 0.0
    phase = np.arctan2(ux, uv)
    step = np.angle(np.exp(1j * np.diff(phase)))
    return float(abs(np.sum(step)) / (2.0 * math.pi))


def split_levels(data: TestData, *, min_samples_per_cycle: float = MIN_SAMPLES_PER_CYCLE,
                 min_levels: int = 2) -> list[Level]:
    """Group rows by current and check each level has at least a cycle, finely enough sampled."""
    key = np.round(data.current / CURRENT_RESOLUTION).astype(np.int64)
    values = np.unique(key)
    if values.size < min_levels:
        shown = ", ".join(f"{v * CURRENT_RESOLUTION:g} A" for v in values)
        raise DataError(f"{data.path}: only {values.size} current level ({shown}) in column 'current'; "
                        f"the fit in current needs at least {min_levels} levels (3 or more for a quadratic)")
    levels = []
    for v in values:
        idx = np.nonzero(key == v)[0]
        current = float(data.current[idx[0]])   # as written in the file (rows agree within the resolution)
        # n samples span n - 1 sample intervals; each sample stands for one interval of the cycle
        cycles = count_cycles(data.displacement[idx], data.velocity[idx]) * idx.size / max(idx.size - 1, 1)
        where = f"{data.path}: current level {current:g} A (lines {data.lines[idx[0]]}-{data.lines[idx[-1]]})"
        if cycles < MIN_CYCLES:
            raise DataError(f"{where}: {idx.size} rows cover only about {cycles:.2f} displacement cycles; each level needs "
                            f"at least one full cycle of the sine (the 'current' column must hold the level's "
                            f"set-point, constant within the level, not a measured current that varies row by row)")
        spc = idx.size / cycles
        if spc < min_samples_per_cycle:
            raise DataError(f"{where}: {spc:.1f} samples per cycle ({idx.size} rows, {cycles:.2f} cycles); at least "
                            f"{min_samples_per_cycle:g} are needed to resolve the velocity reversals where beta "
                            f"and nu act (sample faster, see docs/damper-test-data.md)")
        levels.append(Level(current, idx, cycles, float(spc)))
    return levels


# --------------------------------------------------------------------------- model

def sign(x: np.ndarray, eps: float) -> np.ndarray:
    """sgn(x) of the fit: tanh(x/eps) for eps > 0 (the Damper model's smooth sign), exact for eps = 0."""
    return np.tanh(x / eps) if eps > 0 else np.sign(x)


def tanh_force(theta, x, v, s):
    """F (N) of eq. 3 for parameter vector(s) ``theta`` = (c0, k0, alpha, beta, nu, f0), SI.

    ``theta`` of shape (6,) gives shape (n,); shape (6, S) gives (S, n). ``s`` is sgn(x).
    """
    theta = np.asarray(theta, dtype=float)
    if theta.ndim == 2:
        c0, k0, alpha, beta, nu, f0 = (p[:, None] for p in theta)
    else:
        c0, k0, alpha, beta, nu, f0 = theta
    return c0 * v + k0 * x + alpha * np.tanh(beta * (v + nu * s)) + f0


class _Cost:
    """NRMSE of the tanh model on one level; picklable (for ``workers > 1``), vectorised over members."""

    def __init__(self, x, v, f, eps):
        self.x, self.v, self.f = x, v, f
        self.s = sign(x, eps)
        self.span = float(np.max(f) - np.min(f))

    def __call__(self, theta):
        r = tanh_force(theta, self.x, self.v, self.s) - self.f
        return np.sqrt(np.mean(r * r, axis=-1)) / self.span

    def jacobian(self, theta):
        c0, k0, alpha, beta, nu, f0 = theta
        z = beta * (self.v + nu * self.s)
        th = np.tanh(z)
        sech2 = 1.0 - th * th
        return np.column_stack([self.v, self.x, th, alpha * sech2 * (self.v + nu * self.s),
                                alpha * sech2 * beta * self.s, np.ones_like(self.x)])


def bounds_for(x, v, f) -> dict[str, tuple[float, float]]:
    """DE search bounds of a level, scaled by its data (see the module docstring)."""
    vmax, xmax = float(np.max(np.abs(v))), float(np.max(np.abs(x)))
    fr, fm = 0.5 * float(np.max(f) - np.min(f)), 0.5 * float(np.max(f) + np.min(f))
    if not (vmax > 0 and xmax > 0 and fr > 0):
        raise DataError(f"level data without motion or force variation (max|v| = {vmax} m/s, max|x| = {xmax} m, "
                        f"force half-range {fr} N)")
    return {"c0": (0.0, 2.0 * fr / vmax), "k0": (-fr / xmax, fr / xmax), "alpha": (0.0, 1.5 * fr),
            "beta": (0.0, 100.0 / vmax), "nu": (-0.5 * vmax, 0.5 * vmax), "f0": (fm - 0.5 * fr, fm + 0.5 * fr)}


@dataclass
class DESettings:
    """Differential-evolution settings; the first four are the paper's (REFERENCE section 2)."""
    strategy: str = "rand1bin"
    mutation: float = 0.5
    recombination: float = 0.8
    maxiter: int = 400
    popsize: int = 15
    tol: float = 0.01
    atol: float = 1e-4
    init: str = "latinhypercube"
    updating: str = "deferred"
    seed: int = 0
    workers: int = 1
    polish: str = "least_squares"     # or "none"

    def check(self) -> None:
        for name, lo in (("maxiter", 1), ("popsize", 1), ("workers", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < lo:
                raise ValueError(f"DE setting '{name}' must be an integer >= {lo}, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"DE setting 'seed' must be an integer, got {self.seed!r}")
        if not (0.0 < self.mutation <= 2.0):
            raise ValueError(f"DE setting 'mutation' must be in (0, 2], got {self.mutation!r}")
        if not (0.0 <= self.recombination <= 1.0):
            raise ValueError(f"DE setting 'recombination' must be in [0, 1], got {self.recombination!r}")
        for name in ("tol", "atol"):
            if not (getattr(self, name) >= 0.0):
                raise ValueError(f"DE setting '{name}' must be >= 0, got {getattr(self, name)!r}")
        if self.polish not in ("least_squares", "none"):
            raise ValueError(f"DE setting 'polish' must be 'least_squares' or 'none', got {self.polish!r}")


@dataclass
class LevelFit:
    current: float
    params: dict[str, float]
    nrmse: float
    samples: int
    cycles: float
    samples_per_cycle: float
    de_success: bool
    de_message: str
    de_generations: int
    de_evaluations: int
    de_nrmse: float
    polish_status: int | None
    stderr: dict[str, float | None]
    bounds: dict[str, tuple[float, float]]
    at_bound: list[str] = field(default_factory=list)
    ok: bool = True
    problem: str = ""
    seconds: float = 0.0

    def as_json(self) -> dict:
        out = {"current": self.current, **self.params, "nrmse": self.nrmse}
        out.update({"samples": self.samples, "cycles": self.cycles,
                    "de": {"success": self.de_success, "message": self.de_message,
                           "generations": self.de_generations, "evaluations": self.de_evaluations,
                           "nrmse": self.de_nrmse},
                    "polish_status": self.polish_status, "stderr": self.stderr,
                    "bounds": {k: list(v) for k, v in self.bounds.items()}, "at_bound": self.at_bound})
        return out


def fit_level(x, v, f, settings: DESettings, *, sign_smoothing: float = 1e-4, max_nrmse: float = 0.10,
              current: float = 0.0, progress=None) -> LevelFit:
    """Fit theta to one level (module docstring, step 2). ``progress``: called once per DE generation."""
    from scipy.optimize import differential_evolution, least_squares
    settings.check()
    start = _time.perf_counter()
    x, v, f = (np.asarray(a, dtype=float) for a in (x, v, f))
    cost = _Cost(x, v, f, sign_smoothing)
    bounds = bounds_for(x, v, f)
    lo = np.array([bounds[p][0] for p in PARAMS])
    hi = np.array([bounds[p][1] for p in PARAMS])
    def callback(intermediate_result):
        progress()
    vectorised = settings.workers == 1
    de = differential_evolution(
        cost, list(zip(lo, hi)), strategy=settings.strategy, maxiter=settings.maxiter, popsize=settings.popsize,
        tol=settings.tol, atol=settings.atol, mutation=settings.mutation, recombination=settings.recombination,
        rng=settings.seed, callback=callback if progress is not None else None, polish=False, init=settings.init, updating=settings.updating,
        workers=1 if vectorised else settings.workers, vectorized=vectorised)
    theta, best, status = np.asarray(de.x, dtype=float), float(de.fun), None
    span = hi - lo
    n = x.size
    if settings.polish == "least_squares":
        scale = 1.0 / (cost.span * math.sqrt(n))
        ls = least_squares(lambda u: (tanh_force(lo + u * span, x, v, cost.s) - f) * scale,
                           np.clip((theta - lo) / span, 0.0, 1.0),
                           jac=lambda u: cost.jacobian(lo + u * span) * span * scale,
                           bounds=(0.0, 1.0), method="trf", xtol=1e-12, ftol=1e-12, gtol=1e-12)
        status = int(ls.status)
        candidate = lo + ls.x * span
        value = float(cost(candidate))
        if ls.status > 0 and value <= best:
            theta, best = candidate, value
    # standard errors (white-noise assumption) from the Jacobian at the optimum
    resid = tanh_force(theta, x, v, cost.s) - f
    jac = cost.jacobian(theta)
    stderr: dict[str, float | None] = {p: None for p in PARAMS}
    if n > len(PARAMS):
        s2 = float(resid @ resid) / (n - len(PARAMS))
        # columns scaled to unit norm: the condition number then measures identifiability, not units
        norms = np.linalg.norm(jac, axis=0)
        if np.all(norms > 0):
            jtj = (jac / norms).T @ (jac / norms)
            if np.linalg.cond(jtj) < 1e12:
                cov = s2 * np.linalg.inv(jtj) / np.outer(norms, norms)
                stderr = {p: float(math.sqrt(max(cov[i, i], 0.0))) for i, p in enumerate(PARAMS)}
    rel = (theta - lo) / span
    at_bound = [p for p, r in zip(PARAMS, rel) if r < 1e-6 or r > 1 - 1e-6]
    fit = LevelFit(current, {p: float(t) for p, t in zip(PARAMS, theta)}, best, n, 0.0, 0.0, bool(de.success),
                   str(de.message), int(de.nit), int(de.nfev), float(de.fun), status, stderr, bounds, at_bound,
                   seconds=_time.perf_counter() - start)
    problems = []
    if not de.success:
        problems.append(f"differential evolution did not converge ({de.message.strip()}; {de.nit} generations, "
                        f"population NRMSE spread above atol + tol*mean)")
    if status is not None and status <= 0:
        problems.append(f"least-squares polish failed (status {status})")
    if not math.isfinite(best) or best > max_nrmse:
        problems.append(f"NRMSE {best:.4g} above the limit {max_nrmse:g}")
    fit.ok, fit.problem = not problems, "; ".join(problems)
    return fit


# --------------------------------------------------------------------------- current dependence

def fit_polynomials(fits: list[LevelFit]) -> dict:
    """Quadratics in current for c0, k0, alpha, nu; mean and spread of beta and f0 (module docstring, step 3)."""
    from scipy.optimize import lsq_linear
    currents = np.array([fit.current for fit in fits])
    degree = min(2, len(fits) - 1)
    design = np.column_stack([currents ** k for k in range(degree + 1)])
    out: dict = {"form": "p(I) = p_0 + p_1*I + p_2*I^2 (I in A)", "degree": degree}
    for p in CURRENT_DEPENDENT:
        y = np.array([fit.params[p] for fit in fits])
        lower = np.full(degree + 1, -np.inf)
        if p in ("c0", "alpha"):
            lower[0] = 0.0
        # scaled columns keep lsq_linear well conditioned for currents of 0.1 A
        scale = np.max(np.abs(design), axis=0)
        res = lsq_linear(design / scale, y, bounds=(lower * scale, np.full(degree + 1, np.inf)),
                         method="bvls", tol=1e-14)
        coeffs = list(res.x / scale) + [0.0] * (2 - degree)
        residual = y - design @ (res.x / scale)
        out[p] = {"coefficients": [float(c) for c in coeffs],
                  "keys": [f"tanh.{p}_{k}" for k in range(3)], "units": list(POWER_UNITS[p]),
                  "rms_residual": float(np.sqrt(np.mean(residual ** 2))), "unit": UNITS[p]}
    for p in CONSTANT:
        y = np.array([fit.params[p] for fit in fits])
        mean = float(np.mean(y))
        std = float(np.std(y, ddof=1)) if y.size > 1 else 0.0
        out[p] = {"value": mean, "std": std, "min": float(np.min(y)), "max": float(np.max(y)),
                  "relative_spread": std / abs(mean) if mean else None, "unit": UNITS[p],
                  "key": f"tanh.{p}", "treatment": "constant in current (paper Table 1): mean of the level fits"}
    return out


def parameter_values(polynomials: dict, sign_smoothing: float) -> dict[str, float]:
    """The dotted ``tanh.*`` parameters (SI) of the identified set."""
    values = {}
    for p in CURRENT_DEPENDENT:
        for key, c in zip(polynomials[p]["keys"], polynomials[p]["coefficients"]):
            values[key] = c
    values["tanh.beta"] = polynomials["beta"]["value"]
    values["tanh.f0"] = polynomials["f0"]["value"]
    values["tanh.sign_smoothing"] = float(sign_smoothing)
    values["lag.time_constant"] = 0.0
    return values


def _toml_string(text: str) -> str:
    return json.dumps(text, ensure_ascii=False)   # a JSON string is a valid TOML basic string


def parameter_set_toml(values: dict[str, float], description: str, provenance: str) -> str:
    """A ``models/``-format parameter set (see ``mrcosim.physics.params``)."""
    units = {f"tanh.{p}_{k}": POWER_UNITS[p][k] for p in CURRENT_DEPENDENT for k in range(3)}
    units.update({"tanh.beta": "s/m", "tanh.f0": "N", "tanh.sign_smoothing": "m", "lag.time_constant": "s"})
    lines = ["[set]", 'component = "damper"', 'variant = "tanh"', f"description = {_toml_string(description)}",
             f"provenance = {_toml_string(provenance)}", "", "[parameters]"]
    for key, value in values.items():
        lines.append(f'"{key}" = {{ value = {float(value)!r}, unit = "{units[key]}" }}')
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- the whole run

@dataclass
class Identification:
    data: TestData
    levels: list[Level]
    fits: list[LevelFit]
    polynomials: dict
    values: dict[str, float]
    validation: list[dict]
    settings: DESettings
    sign_smoothing: float
    max_nrmse: float
    seconds: float = 0.0
    warnings: list[str] = field(default_factory=list)   # unit_warnings: magnitudes that look like a unit mistake

    def as_json(self) -> dict:
        return {
            "warnings": list(self.warnings),
            "data": {"file": self.data.path.name, "sha256": self.data.sha256, "rows": int(self.data.time.size),
                     "levels": len(self.levels)},
            "model": "F = c0*v + k0*x + alpha*tanh(beta*(v + nu*sgn(x))) + f0, sgn(x) = tanh(x/eps)",
            "units": dict(UNITS),
            "sign_smoothing": self.sign_smoothing,
            "nrmse_definition": NRMSE_DEFINITION,
            "max_nrmse": self.max_nrmse,
            "settings": {**asdict(self.settings), "scipy": "scipy.optimize.differential_evolution",
                         "bounds": "scaled by each level's data, see 'bounds' per fit"},
            "fits": [fit.as_json() for fit in self.fits],
            "polynomials": self.polynomials,
            "parameter_set": self.values,
            "validation": self.validation,
        }


def model_force(values: dict[str, float], x, v, current):
    """Force (N) of the identified set evaluated by the project's own TanhDamper (the Damper FMU's model)."""
    from ..physics.damper import make_damper
    model = make_damper("tanh", values)
    return np.array([model.force([], float(a), float(b), float(c)) for a, b, c in zip(x, v, current)])


def identify(data: TestData, settings: DESettings | None = None, *, sign_smoothing: float = 1e-4,
             max_nrmse: float = 0.10, min_samples_per_cycle: float = MIN_SAMPLES_PER_CYCLE,
             report=print, progress: bool = False) -> Identification:
    """Fit every level, then the current dependence; raises IdentificationFailed if a level fails.

    ``report(line)`` receives one line per level as it finishes; ``progress``
    shows a tqdm bar over DE generations (on a terminal only).
    """
    settings = settings or DESettings()
    settings.check()
    if not (isinstance(sign_smoothing, (int, float)) and sign_smoothing >= 0 and math.isfinite(sign_smoothing)):
        raise ValueError(f"sign_smoothing must be a finite number >= 0 m, got {sign_smoothing!r}")
    if not (max_nrmse > 0):
        raise ValueError(f"max_nrmse must be > 0, got {max_nrmse!r}")
    start = _time.perf_counter()
    warnings = unit_warnings(data)
    for warning in warnings:
        report(f"warning: {warning}")
    levels = split_levels(data, min_samples_per_cycle=min_samples_per_cycle)
    fits = []
    for j, level in enumerate(levels):
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=settings.maxiter, unit="gen", leave=False, disable=None, mininterval=0.5,
                       desc=f"level {j + 1}/{len(levels)} ({level.current:g} A)")
        try:
            idx = level.index
            fit = fit_level(data.displacement[idx], data.velocity[idx], data.force[idx], settings,
                            sign_smoothing=sign_smoothing, max_nrmse=max_nrmse, current=level.current,
                            progress=bar.update if bar else None)
        except DataError as exc:
            raise DataError(f"{data.path}: current level {level.current:g} A (lines {data.lines[level.index[0]]}-"
                            f"{data.lines[level.index[-1]]}): {exc}") from None
        finally:
            if bar is not None:
                bar.close()
        fit.cycles, fit.samples_per_cycle = level.cycles, level.samples_per_cycle
        fits.append(fit)
        state = "ok" if fit.ok else "FAILED: " + fit.problem
        report(f"[{j + 1}/{len(levels)}] I = {level.current:.4g} A: {fit.samples} samples, {level.cycles:.2f} cycles, "
               f"DE {fit.de_generations} generations ({'converged' if fit.de_success else 'not converged'}), "
               f"NRMSE {100 * fit.nrmse:.3f} %, {fit.seconds:.2f} s: {state}")
    failed = [fit for fit in fits if not fit.ok]
    if failed:
        names = ", ".join(f"{fit.current:g} A ({fit.problem})" for fit in failed)
        raise IdentificationFailed(f"{data.path}: {len(failed)} of {len(fits)} level fit(s) failed: {names}; "
                                   f"nothing written", fits)
    polynomials = fit_polynomials(fits)
    values = parameter_values(polynomials, sign_smoothing)
    validation = []
    for level in levels:
        idx = level.index
        f = data.force[idx]
        model = model_force(values, data.displacement[idx], data.velocity[idx], np.full(idx.size, level.current))
        validation.append({"current": level.current,
                           "nrmse": float(np.sqrt(np.mean((model - f) ** 2)) / (np.max(f) - np.min(f)))})
    return Identification(data, levels, fits, polynomials, values, validation, settings, float(sign_smoothing),
                          float(max_nrmse), _time.perf_counter() - start, warnings)


def _provenance(ident: Identification) -> str:
    s = ident.settings
    levels = ", ".join(f"{fit.current:g}" for fit in ident.fits)
    return (f"Identified by `mrcosim identify` from {ident.data.path.name} (sha256 {ident.data.sha256}), "
            f"{ident.data.time.size} rows, current levels {levels} A. Per level: "
            f"scipy.optimize.differential_evolution(strategy={s.strategy!r}, mutation={s.mutation}, "
            f"recombination={s.recombination}, maxiter={s.maxiter}, popsize={s.popsize}, tol={s.tol}, "
            f"atol={s.atol}, updating={s.updating!r}, init={s.init!r}, seed={s.seed}) on the NRMSE, "
            f"polish={s.polish}; bounds scaled by each level's data (docs/identification.md). Then "
            f"p(I) = p_0 + p_1*I + p_2*I^2 (degree {ident.polynomials['degree']}) by least squares over the levels "
            f"for c0, k0, alpha, nu; beta and f0 the mean of the level fits "
            f"(spread: beta std {ident.polynomials['beta']['std']:.4g} s/m, f0 std {ident.polynomials['f0']['std']:.4g} N). "
            f"Level-fit NRMSE {min(f.nrmse for f in ident.fits):.3g}-{max(f.nrmse for f in ident.fits):.3g}; "
            f"NRMSE of this set {min(v['nrmse'] for v in ident.validation):.3g}-"
            f"{max(v['nrmse'] for v in ident.validation):.3g} ({NRMSE_DEFINITION}). "
            f"tanh.sign_smoothing = {ident.sign_smoothing:g} m is the sign smoothing the fit used; "
            f"lag.time_constant = 0 s (no coil-current lag identified). Values SI.")


def write_identification(ident: Identification, out: str | Path) -> list[Path]:
    """Write ``identified.json``, ``damper-tanh-identified.toml`` and the plots; check the set loads."""
    from ..physics.damper import make_damper
    from ..physics.params import load_parameter_set
    import os
    import tempfile
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    toml_path = out / f"{SET_NAME}.toml"
    desc = (f"Hyperbolic tangent MR damper model identified from {ident.data.path.name} "
            f"({len(ident.fits)} current levels, {min(f.current for f in ident.fits):g}-"
            f"{max(f.current for f in ident.fits):g} A) by differential evolution (Meng & Zhou 2019 section 3.3).")
    # check the set under a temporary name first, then move it in place: nothing half-written
    fd, tmp = tempfile.mkstemp(prefix=f".{SET_NAME}-", suffix=".toml", dir=out)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(parameter_set_toml(ident.values, desc, _provenance(ident)))
        pset = load_parameter_set(tmp)
        make_damper(pset.variant, pset.values)    # raises ValueError if the set is not a valid tanh damper
        os.replace(tmp, toml_path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    json_path = out / "identified.json"
    json_path.write_text(json.dumps(ident.as_json(), indent=2) + "\n", encoding="utf-8")
    return [json_path, toml_path] + write_plots(ident, out)


def write_plots(ident: Identification, out: Path) -> list[Path]:
    """``fit-loops.png`` (measured vs fitted loops, paper Fig. 6), ``fit-parameters.png`` (eq. 6-9)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from .rig import loop_figure
    d = ident.data
    groups, fitted = [], []
    for level, fit in zip(ident.levels, ident.fits):
        idx = level.index
        theta = [fit.params[p] for p in PARAMS]
        groups.append((level.current, d.displacement[idx], d.velocity[idx], d.force[idx]))
        fitted.append(tanh_force(theta, d.displacement[idx], d.velocity[idx],
                                 sign(d.displacement[idx], ident.sign_smoothing)))
    fig = loop_figure(groups, f"{d.path.name}: measured (solid) and fitted tanh model per level (dashed)", fitted)
    loops = out / "fit-loops.png"
    fig.savefig(loops, dpi=120)
    plt.close(fig)
    fig, axes = plt.subplots(2, 3, figsize=(11, 6))
    currents = np.array([fit.current for fit in ident.fits])
    grid = np.linspace(0.0, max(currents.max(), 1e-9), 100)
    for ax, p in zip(axes.flat, PARAMS):
        y = [fit.params[p] for fit in ident.fits]
        err = [fit.stderr[p] if fit.stderr[p] is not None else 0.0 for fit in ident.fits]
        ax.errorbar(currents, y, yerr=err, fmt="o", ms=4, capsize=2, label="level fits (+-1 s.e.)")
        if p in CURRENT_DEPENDENT:
            c = ident.polynomials[p]["coefficients"]
            ax.plot(grid, c[0] + c[1] * grid + c[2] * grid ** 2, "-", label="quadratic")
        else:
            ax.axhline(ident.polynomials[p]["value"], color="C1", label="mean")
        ax.set_title(f"{p} ({UNITS[p]})")
        ax.set_xlabel("current (A)")
        ax.grid(True, alpha=0.3)
    axes.flat[0].legend(fontsize=7)
    fig.suptitle(f"{d.path.name}: identified parameters vs current (paper eq. 6-9)", fontsize=10)
    fig.tight_layout()
    params = out / "fit-parameters.png"
    fig.savefig(params, dpi=120)
    plt.close(fig)
    return [loops, params]


__all__ = ["PARAMS", "UNITS", "REQUIRED_COLUMNS", "MIN_SAMPLES_PER_CYCLE", "NRMSE_DEFINITION", "DataError",
           "IdentificationFailed", "TestData", "Level", "read_test_csv", "count_cycles", "split_levels", "sign",
           "tanh_force", "bounds_for", "DESettings", "LevelFit", "fit_level", "fit_polynomials",
           "parameter_values", "parameter_set_toml", "Identification", "identify", "model_force",
           "write_identification", "write_plots"]
