"""Road profiles: height h(s) (m) as a function of travelled distance s (m).

A road is a function of DISTANCE, never of time, so one seed gives one road at
every speed and every communication step. A vehicle at constant speed v (m/s)
that starts at distance ``start_distance`` (m) sees

    zr(t)  = h(s0 + v*t)                  road displacement (m)
    zr'(t) = slope(s0 + v*t) * v          road velocity (m/s)

``RoadProfile.distance``, ``height_at`` and ``velocity_at`` do this conversion.

Profiles (``make_road(profile, params)``)
-----------------------------------------
``iso8608`` (default)
    ISO 8608 random road by white-noise filtration (REFERENCE.md section 4,
    the paper's eq. 12 with the n0 gain restored), written in the spatial
    domain::

        dh/ds = -a*h + b*w(s),   a = 2*pi*n00,   b = 2*pi*n0*sqrt(Gq(n0))

    with n0 = 0.1 cycle/m, n00 = ``iso.cutoff`` (0.011 cycle/m) and w(s)
    white noise of UNIT ONE-SIDED intensity: one-sided PSD G_w(n) = 1 for
    n >= 0, i.e. two-sided PSD S_w(n) = 1/2 and E[w(s) w(s+r)] = delta(r)/2.

    Spectrum. The filter b/(a + i*2*pi*n) gives the one-sided PSD::

        G_h(n) = b^2 / (a^2 + 4*pi^2*n^2) = Gq(n0) * n0^2 / (n^2 + n00^2)

    which is ISO 8608's Gd(n) = Gq(n0) * (n/n0)^-2 for n >> n00 and levels
    off below n00 (REFERENCE's lower cut-off).

    Stationary variance. For white noise of two-sided intensity q the
    Ornstein-Uhlenbeck variance is q*b^2/(2a); here q = 1/2, so::

        var = b^2/(4a) = pi * Gq(n0) * n0^2 / (2*n00)
            = integral_0^inf G_h(n) dn                      (check)

    Class C (Gq = 256e-6 m^3): var = 3.656e-4 m^2, RMS = 19.1 mm.

    Equivalence with the paper's time-domain filter. With s = v*t,
    dzr/dt = -2*pi*n00*v*zr + 2*pi*n0*sqrt(Gq)*v*w(v*t), and v*w(v*t) is
    white noise of intensity v in time, i.e. sqrt(v)*w~(t): exactly
    zr' = -2*pi*n00*v*zr + 2*pi*n0*sqrt(Gq*v)*w~(t).

    Discretisation. The process is sampled EXACTLY (no Euler error) on the
    grid s_j = j*ds, ds = ``iso.spatial_step``::

        h_{j+1} = phi*h_j + sigma*N(0,1),  phi = exp(-a*ds),
        sigma^2 = var*(1 - phi^2)

    The sqrt(2) trap (REFERENCE): an Euler scheme drawing w_k ~ N(0, 1/ds)
    gives q = 1 and twice this variance (every RMS sqrt(2) too large); the
    correct Euler draw is N(0, 1/(2*ds)).

    Start. h_0 = 0: the paper's filter starts at rest, so the variance builds
    up over a few correlation lengths (1/(2a) = 7.2 m at n00 = 0.011); the
    warm-up is excluded from KPIs downstream. For s < 0 the road is flat,
    h = 0, slope = 0 (lead-in).

    Generation. Normal numbers come from ``random.Random(seed).gauss`` in
    grid order, so the road is reproducible byte for byte and a height does
    not depend on the order or density of the queries. The grid is extended
    lazily as s grows (all points are kept, 8 bytes each, so an FMU may query
    any earlier s again). Between grid points the height is linearly
    interpolated and ``slope`` is the slope of that segment (right-continuous
    at grid points). The derivative of filtered white noise is white, so the
    variance of the slope grows like 1/ds: road velocity depends on
    ``iso.spatial_step`` and should not be read as a physical quantity below
    the grid scale.

``iso8608_sines``
    ISO 8608 sum of sinusoids: ``sines.count`` bins with log-spaced edges
    from ``sines.n_min`` to ``sines.n_max`` (cycle/m); bin i has width dn_i,
    the geometric-mean frequency n_i (for a n^-2 spectrum the integral over a
    bin then equals Gd(n_i)*dn_i exactly), amplitude sqrt(2*Gd(n_i)*dn_i) with
    Gd(n) = Gq(n0)*(n/n0)^-2 (pure ISO law, no cut-off) and phase uniform in
    [0, 2*pi) from ``random.Random(seed)``. Variance = Gq*n0^2*(1/n_min -
    1/n_max). Defined for all s (negative s included).

``bump``
    Half-cosine bump h = H/2*(1 - cos(2*pi*(s - s_b)/L)) on [s_b, s_b + L],
    0 elsewhere; H = ``bump.height`` (m, a NEGATIVE height is a pothole),
    L = ``bump.length`` (m), s_b = ``bump.position`` (m, start of the bump).

``sine``
    h = A*sin(2*pi*s/lambda), A = ``sine.amplitude`` (m), lambda =
    ``sine.wavelength`` (m), for all s.

``csv``
    Playback of a measured profile from ``csv.file``: a header row naming the
    columns ``distance`` and ``height`` (m; case-insensitive, other columns
    ignored), at least two rows, finite numbers, strictly increasing distance.
    Linear interpolation; before the first sample the first height is held,
    beyond the last sample the last height is held (slope 0 in both).
    Relative paths resolve against the current working directory (an FMU
    wrapper should pass an absolute path).

Parameters (``PARAMETERS`` lists key -> (default, unit, description)) are the
Road FMU's parameter names, SI units. Keys of other variants are accepted and
ignored (the FMU passes them all); a key that belongs to no variant raises
ValueError, as does any bad value, naming the key and the value.

Standard library only (bundled into FMUs).
"""
from __future__ import annotations

import bisect
import csv
import io
import math
import os
import random
import re
import stat
from array import array
from pathlib import Path

from . import limits
from .limits import CSV_MAX_BYTES, CSV_MAX_LINE, INT32_MAX, INT32_MIN, ROAD_MAX_POINTS

__all__ = [
    "N0",
    "N00",
    "ROUGHNESS_CLASSES",
    "PROFILES",
    "PARAMETERS",
    "RoadProfile",
    "Iso8608FilteredNoiseRoad",
    "Iso8608SinesRoad",
    "BumpRoad",
    "SineRoad",
    "CsvRoad",
    "make_road",
    "iso8608_psd",
    "filtered_noise_psd",
    "filtered_noise_variance",
]

N0 = 0.1
"""ISO 8608 reference spatial frequency n0 (cycle/m)."""

N00 = 0.011
"""Lower cut-off spatial frequency n00 of the filtered-noise road (cycle/m)."""

ROUGHNESS_CLASSES: dict[str, float] = {
    letter: 16e-6 * 4.0**k for k, letter in enumerate("ABCDEFGH")
}
"""ISO 8608 class -> Gd(n0) (m^3), geometric mean of the class: A 16e-6 ... H 262144e-6."""

PROFILES = ("iso8608", "iso8608_sines", "bump", "sine", "csv")

PARAMETERS: dict[str, tuple[object, str, str]] = {
    "profile": ("iso8608", "1", "road variant: " + ", ".join(PROFILES)),
    "roughness_class": ("C", "1", "ISO 8608 roughness class A..H (iso8608, iso8608_sines)"),
    "speed": (50.0 / 3.6, "m/s", "constant vehicle speed, converts time to distance"),
    "start_distance": (0.0, "m", "distance s0 travelled at t = 0"),
    "seed": (1, "1", "seed of random.Random (iso8608, iso8608_sines)"),
    "iso.spatial_step": (0.02, "m", "grid step ds of the filtered-noise road"),
    "iso.cutoff": (N00, "cycle/m", "lower cut-off spatial frequency n00"),
    "sines.count": (200, "1", "number of sinusoids"),
    "sines.n_min": (0.011, "cycle/m", "lowest bin edge of the sinusoids"),
    "sines.n_max": (2.83, "cycle/m", "highest bin edge of the sinusoids"),
    "bump.height": (0.05, "m", "bump height H (negative: pothole)"),
    "bump.length": (1.0, "m", "bump length L along the road"),
    "bump.position": (10.0, "m", "distance at which the bump starts"),
    "sine.amplitude": (0.01, "m", "sinusoid amplitude A"),
    "sine.wavelength": (10.0, "m", "sinusoid wavelength lambda"),
    "csv.file": ("", "1", "path of a CSV file with columns distance,height (m)"),
}
"""Road FMU parameters: key -> (default, unit, description)."""

PARAMETER_LIMITS: dict[str, str] = {"sines.count": "ROAD_MAX_POINTS"}
"""Integer parameter -> the mrcosim.physics.limits bound that is its maximum (each sinusoid costs what
a grid point does, and more: 2 libm calls per output). The spec hands it to the native flavour."""

_MAX_GRID_POINTS = ROAD_MAX_POINTS
"""Cap on the lazily generated grid (limits.ROAD_MAX_POINTS: 160 MB; 400 km at ds = 0.02 m)."""


# --------------------------------------------------------------------------- spectra

def iso8608_psd(n: float, gd_n0: float, n0: float = N0) -> float:
    """ISO 8608 one-sided displacement PSD Gd(n) = Gd(n0)*(n/n0)^-2 (m^3), n in cycle/m."""
    return gd_n0 * (n0 / n) ** 2


def filtered_noise_psd(n: float, gd_n0: float, n00: float = N00, n0: float = N0) -> float:
    """One-sided PSD of the ``iso8608`` filtered-noise road, Gq*n0^2/(n^2+n00^2) (m^3)."""
    return gd_n0 * n0 * n0 / (n * n + n00 * n00)


def filtered_noise_variance(gd_n0: float, n00: float = N00, n0: float = N0) -> float:
    """Stationary variance (m^2) of the ``iso8608`` road: b^2/(4a) = pi*Gq*n0^2/(2*n00).

    a = 2*pi*n00, b = 2*pi*n0*sqrt(Gq), noise of unit one-sided intensity
    (two-sided 1/2); see the module docstring for the derivation.
    """
    a = 2.0 * math.pi * n00
    b = 2.0 * math.pi * n0 * math.sqrt(gd_n0)
    return b * b / (4.0 * a)


# --------------------------------------------------------------------------- profiles

def _check_s(s: float) -> float:
    if not isinstance(s, (int, float)) or isinstance(s, bool) or not math.isfinite(s):
        raise ValueError(f"road distance s must be a finite number (m), got {s!r}")
    return float(s)


class RoadProfile:
    """Road height as a function of travelled distance.

    ``speed`` (m/s) and ``start_distance`` (m) only serve the time-domain
    helpers; ``height`` and ``slope`` depend on s alone.
    """

    name = "road"

    def __init__(self, speed: float = 50.0 / 3.6, start_distance: float = 0.0):
        self.speed = float(speed)
        self.start_distance = float(start_distance)

    def height(self, s: float) -> float:
        """Road height h(s) (m) at distance s (m)."""
        raise NotImplementedError

    def slope(self, s: float) -> float:
        """dh/ds at distance s (m), dimensionless; road velocity = slope * speed."""
        raise NotImplementedError

    def distance(self, t: float) -> float:
        """Distance (m) reached at time t (s): start_distance + speed*t."""
        return self.start_distance + self.speed * t

    def height_at(self, t: float) -> float:
        """Road displacement zr(t) (m) under a wheel moving at ``speed``."""
        return self.height(self.distance(t))

    def velocity_at(self, t: float) -> float:
        """Road velocity dzr/dt (m/s) under a wheel moving at ``speed``."""
        return self.slope(self.distance(t)) * self.speed


class Iso8608FilteredNoiseRoad(RoadProfile):
    """ISO 8608 road by exact sampling of spatial filtered white noise (see module doc).

    gd_n0: Gq(n0) (m^3); seed: int; spatial_step: ds (m); cutoff: n00 (cycle/m).
    """

    name = "iso8608"

    def __init__(self, gd_n0: float, seed: int = 1, spatial_step: float = 0.02,
                 cutoff: float = N00, speed: float = 50.0 / 3.6, start_distance: float = 0.0):
        super().__init__(speed, start_distance)
        self.gd_n0 = float(gd_n0)
        self.seed = int(seed)
        self.spatial_step = float(spatial_step)
        self.cutoff = float(cutoff)
        self.variance = filtered_noise_variance(self.gd_n0, self.cutoff)
        self.phi = math.exp(-2.0 * math.pi * self.cutoff * self.spatial_step)
        self.sigma = math.sqrt(self.variance * (1.0 - self.phi * self.phi))
        self._gauss = random.Random(self.seed).gauss
        self._grid = array("d", [0.0])

    def _extend(self, j: int) -> None:
        """Make grid points 0..j exist (j already bounded by the caller)."""
        grid = self._grid
        if j >= _MAX_GRID_POINTS:
            raise ValueError(
                f"road distance s = {j * self.spatial_step} m needs more than "
                f"{_MAX_GRID_POINTS} grid points of iso.spatial_step = {self.spatial_step} m")
        # Chunked to amortise; values do not depend on the chunking.
        target = min(j + 1 + 4096, _MAX_GRID_POINTS)
        phi, sigma, gauss = self.phi, self.sigma, self._gauss
        h = grid[-1]
        chunk = array("d", bytes(8 * (target - len(grid))))
        for k in range(len(chunk)):
            h = phi * h + sigma * gauss(0.0, 1.0)
            chunk[k] = h
        grid.extend(chunk)

    def grid_heights(self, count: int) -> list[float]:
        """The first ``count`` grid heights h_0..h_{count-1} (m), at s_j = j*ds."""
        if count > len(self._grid):
            self._extend(count - 1)
        return list(self._grid[:count])

    def _segment(self, s: float) -> tuple[int, float]:
        x = s / self.spatial_step
        j = int(x)
        if j + 1 >= len(self._grid):
            self._extend(j + 1)
        return j, x - j

    def height(self, s: float) -> float:
        s = _check_s(s)
        if s <= 0.0:
            return 0.0
        j, frac = self._segment(s)
        h0 = self._grid[j]
        return h0 + frac * (self._grid[j + 1] - h0)

    def slope(self, s: float) -> float:
        s = _check_s(s)
        if s < 0.0:
            return 0.0
        j, _ = self._segment(s)
        return (self._grid[j + 1] - self._grid[j]) / self.spatial_step


class Iso8608SinesRoad(RoadProfile):
    """ISO 8608 road as a sum of sinusoids with random phases (see module doc).

    gd_n0: Gq(n0) (m^3); count: number of sinusoids; n_min, n_max: outer bin
    edges (cycle/m). ``frequencies`` (cycle/m), ``amplitudes`` (m) and
    ``phases`` (rad) are exposed as tuples.
    """

    name = "iso8608_sines"

    def __init__(self, gd_n0: float, seed: int = 1, count: int = 200, n_min: float = 0.011,
                 n_max: float = 2.83, speed: float = 50.0 / 3.6, start_distance: float = 0.0):
        super().__init__(speed, start_distance)
        self.gd_n0 = float(gd_n0)
        self.seed = int(seed)
        ratio = n_max / n_min
        edges = [n_min * ratio ** (i / count) for i in range(count + 1)]
        edges[-1] = n_max
        rng = random.Random(self.seed)
        freqs, amps, phases = [], [], []
        for lo, hi in zip(edges[:-1], edges[1:]):
            n = math.sqrt(lo * hi)
            freqs.append(n)
            amps.append(math.sqrt(2.0 * iso8608_psd(n, self.gd_n0) * (hi - lo)))
            phases.append(rng.uniform(0.0, 2.0 * math.pi))
        self.edges = tuple(edges)
        self.frequencies = tuple(freqs)
        self.amplitudes = tuple(amps)
        self.phases = tuple(phases)
        self.variance = 0.5 * math.fsum(a * a for a in amps)
        self._terms = tuple(zip((2.0 * math.pi * n for n in freqs), amps, phases))

    def height(self, s: float) -> float:
        s = _check_s(s)
        sin = math.sin
        return math.fsum(a * sin(k * s + p) for k, a, p in self._terms)

    def slope(self, s: float) -> float:
        s = _check_s(s)
        cos = math.cos
        return math.fsum(a * k * cos(k * s + p) for k, a, p in self._terms)


class BumpRoad(RoadProfile):
    """Half-cosine bump (pothole if height < 0).

    height: H (m); length: L (m); position: start s_b (m).
    """

    name = "bump"

    def __init__(self, height: float = 0.05, length: float = 1.0, position: float = 10.0,
                 speed: float = 50.0 / 3.6, start_distance: float = 0.0):
        super().__init__(speed, start_distance)
        self.bump_height = float(height)
        self.length = float(length)
        self.position = float(position)

    def height(self, s: float) -> float:
        x = _check_s(s) - self.position
        if x < 0.0 or x > self.length:
            return 0.0
        return 0.5 * self.bump_height * (1.0 - math.cos(2.0 * math.pi * x / self.length))

    def slope(self, s: float) -> float:
        x = _check_s(s) - self.position
        if x < 0.0 or x > self.length:
            return 0.0
        w = 2.0 * math.pi / self.length
        return 0.5 * self.bump_height * w * math.sin(w * x)


class SineRoad(RoadProfile):
    """h = A*sin(2*pi*s/lambda); amplitude A (m), wavelength lambda (m)."""

    name = "sine"

    def __init__(self, amplitude: float = 0.01, wavelength: float = 10.0,
                 speed: float = 50.0 / 3.6, start_distance: float = 0.0):
        super().__init__(speed, start_distance)
        self.amplitude = float(amplitude)
        self.wavelength = float(wavelength)
        self._k = 2.0 * math.pi / self.wavelength

    def height(self, s: float) -> float:
        return self.amplitude * math.sin(self._k * _check_s(s))

    def slope(self, s: float) -> float:
        return self.amplitude * self._k * math.cos(self._k * _check_s(s))


def _read_rows(path, name: str) -> list[list[str]]:
    """The CSV rows of a road file, read within limits.CSV_MAX_BYTES and CSV_MAX_LINE.

    At most CSV_MAX_BYTES + 1 bytes are read (``csv.file = /dev/zero`` costs 64 MB, not all memory);
    lines end at \\n, \\r\\n or \\r (the csv module's own newline handling), each at most CSV_MAX_LINE
    bytes without its end; the text is strict UTF-8. A line that is too long is reported where its
    length passes the bound, an invalid byte sequence where it starts, whichever comes first (the
    native reader, native/physics/road.c, reads the same way and says the same). Errors name the file
    and the line or row, never the content.
    """
    try:
        data = _read_regular(path, name)
    except OSError as exc:
        raise ValueError(f"csv.file '{name}': cannot read: {exc.strerror or type(exc).__name__}") from None
    if len(data) > CSV_MAX_BYTES:
        raise ValueError(f"csv.file '{name}': cannot read: larger than CSV_MAX_BYTES = {CSV_MAX_BYTES} bytes")
    for number, line in enumerate(_LINE_END.split(data), 1):
        try:
            line.decode("utf-8")
            bad = None
        except UnicodeDecodeError as exc:
            bad = exc.start
        if (len(line) if bad is None else bad) > CSV_MAX_LINE:
            raise ValueError(f"csv.file '{name}': cannot read: line {number} is longer than CSV_MAX_LINE = "
                             f"{CSV_MAX_LINE} bytes")
        if bad is not None:
            raise ValueError(f"csv.file '{name}': cannot read: line {number} is not valid UTF-8")
    try:
        return list(csv.reader(io.StringIO(data.decode("utf-8"), newline="")))
    except csv.Error as exc:   # the reader's messages name a limit, never the content
        raise ValueError(f"csv.file '{name}': cannot read: {exc}") from None


_LINE_END = re.compile(rb"\r\n|\r|\n")

# Opening without blocking, then asking the opened file what it is: a FIFO would otherwise block the
# open until a writer comes (forever) and a device such as /dev/zero is no profile; checking the
# path first would leave a window for it to be swapped.
_OPEN_FLAGS = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_BINARY", 0)


def _read_regular(path, name: str) -> bytes:
    """At most CSV_MAX_BYTES + 1 bytes of path, which must be a regular file."""
    fd = os.open(path, _OPEN_FLAGS)
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise ValueError(f"csv.file '{name}': cannot read: not a regular file")
        fh = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
    with fh:
        return fh.read(CSV_MAX_BYTES + 1)


class CsvRoad(RoadProfile):
    """Measured profile: linear interpolation of (distance, height) samples (m).

    Built from a file with ``CsvRoad.from_file(path)`` (validates it) or from
    two sequences. Outside the samples the end heights are held.
    """

    name = "csv"

    def __init__(self, distances, heights, speed: float = 50.0 / 3.6,
                 start_distance: float = 0.0, source: str = "<data>"):
        super().__init__(speed, start_distance)
        d = [float(x) for x in distances]
        h = [float(x) for x in heights]
        if len(d) != len(h) or len(d) < 2:
            raise ValueError(f"{source}: need at least 2 (distance, height) samples of equal "
                             f"count, got {len(d)} distances and {len(h)} heights")
        for i, (x, y) in enumerate(zip(d, h)):
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError(f"{source}: sample {i}: distance {x!r} m, height {y!r} m "
                                 "must be finite")
            if i and x <= d[i - 1]:
                raise ValueError(f"{source}: sample {i}: distance {x!r} m is not greater than "
                                 f"the previous {d[i - 1]!r} m (distance must increase)")
        self.distances = tuple(d)
        self.heights = tuple(h)
        self.source = source

    @classmethod
    def from_file(cls, path, speed: float = 50.0 / 3.6, start_distance: float = 0.0) -> "CsvRoad":
        """Read and validate ``path``; errors name the file and the row (header = row 1)."""
        name = str(path)
        rows = _read_rows(path, name)
        numbered = [(i + 1, r) for i, r in enumerate(rows) if any(c.strip() for c in r)]
        if not numbered:
            raise ValueError(f"csv.file '{name}': empty file, expected a header row "
                             "'distance,height'")
        head_row, header = numbered[0]
        columns = [c.strip().lower() for c in header]
        missing = [c for c in ("distance", "height") if c not in columns]
        if missing:
            raise ValueError(f"csv.file '{name}': row {head_row}: the header lacks "
                             f"column(s) {', '.join(missing)} (expected a header row distance,height, in m)")
        i_d, i_h = columns.index("distance"), columns.index("height")
        distances, heights = [], []
        for row_no, row in numbered[1:]:
            values = []
            for col, idx in (("distance", i_d), ("height", i_h)):
                cell = row[idx].strip() if idx < len(row) else ""
                try:
                    v = float(cell)
                except ValueError:
                    raise ValueError(f"csv.file '{name}': row {row_no}: {col} is not "
                                     "a number (expected a decimal number, m)") from None
                if not math.isfinite(v):
                    raise ValueError(f"csv.file '{name}': row {row_no}: {col} is not "
                                     "finite (expected a finite number, m)")
                values.append(v)
            if distances and values[0] <= distances[-1]:
                raise ValueError(f"csv.file '{name}': row {row_no}: distance {values[0]!r} m "
                                 f"is not greater than the previous {distances[-1]!r} m "
                                 "(distance must increase)")
            distances.append(values[0])
            heights.append(values[1])
        if len(distances) < 2:
            raise ValueError(f"csv.file '{name}': need at least 2 data rows, got "
                             f"{len(distances)}")
        return cls(distances, heights, speed, start_distance, source=f"csv.file '{name}'")

    def _segment(self, s: float) -> int:
        """Index i of the segment [d_i, d_{i+1}) containing s; -1 before, last index after."""
        return bisect.bisect_right(self.distances, s) - 1

    def height(self, s: float) -> float:
        s = _check_s(s)
        d, h = self.distances, self.heights
        i = self._segment(s)
        if i < 0:
            return h[0]
        if i >= len(d) - 1:
            return h[-1]
        return h[i] + (s - d[i]) * (h[i + 1] - h[i]) / (d[i + 1] - d[i])

    def slope(self, s: float) -> float:
        s = _check_s(s)
        d, h = self.distances, self.heights
        i = self._segment(s)
        if i < 0 or i >= len(d) - 1:
            return 0.0
        return (h[i + 1] - h[i]) / (d[i + 1] - d[i])


# --------------------------------------------------------------------------- factory

def _number(params: dict, key: str, *, positive: bool = False, nonnegative: bool = False) -> float:
    value = params.get(key, PARAMETERS[key][0])
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"road parameter '{key}' must be a number ({PARAMETERS[key][1]}), "
                         f"got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"road parameter '{key}' must be finite, got {value!r}")
    if positive and not value > 0.0:
        raise ValueError(f"road parameter '{key}' must be > 0 ({PARAMETERS[key][1]}), "
                         f"got {value!r}")
    if nonnegative and value < 0.0:
        raise ValueError(f"road parameter '{key}' must be >= 0 ({PARAMETERS[key][1]}), "
                         f"got {value!r}")
    return value


def _integer(params: dict, key: str, minimum: int | None = None) -> int:
    # TOML sets arrive with integers as floats; accept integral floats.
    value = params.get(key, PARAMETERS[key][0])
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (
            isinstance(value, float) and not (math.isfinite(value) and value.is_integer())):
        raise ValueError(f"road parameter '{key}' must be an integer, got {value!r}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ValueError(f"road parameter '{key}' must be >= {minimum}, got {value!r}")
    if not INT32_MIN <= value <= INT32_MAX:   # the FMU's Integer is 32-bit: the same road in every flavour
        raise ValueError(f"road parameter '{key}' must be in [{INT32_MIN}, {INT32_MAX}] (FMI Integer), "
                         f"got {value!r}")
    return value


def _roughness(params: dict) -> float:
    value = params.get("roughness_class", PARAMETERS["roughness_class"][0])
    key = value.strip().upper() if isinstance(value, str) else None
    if key not in ROUGHNESS_CLASSES:
        raise ValueError(f"road parameter 'roughness_class' must be one of "
                         f"{', '.join(ROUGHNESS_CLASSES)}, got {value!r}")
    return ROUGHNESS_CLASSES[key]


def _bounded(count: int, key: str) -> int:
    bound = PARAMETER_LIMITS[key]
    maximum = getattr(limits, bound)
    if count > maximum:
        raise ValueError(f"road parameter '{key}' = {count} is more than {bound} = {maximum}")
    return count


def check_extent(road: RoadProfile, stop_time: float | None) -> None:
    """Refuse, before the first step, a filtered-noise road that would need more than ROAD_MAX_POINTS
    grid points to reach ``stop_time`` (s; None: unknown, checked lazily as the grid grows).

    Without this a road at 1e6 m/s, or a spatial step of 1e-9 m, generates grid points for tens of
    seconds of doSteps before it reaches the bound.
    """
    if stop_time is None or not isinstance(road, Iso8608FilteredNoiseRoad):
        return
    reach = max(road.distance(stop_time), road.start_distance)
    points = reach / road.spatial_step
    if points >= _MAX_GRID_POINTS:
        raise ValueError(f"the road up to s = {reach:.6g} m (speed {road.speed!r} m/s until t = {stop_time!r} s) needs "
                         f"{points:.3g} grid points of iso.spatial_step = {road.spatial_step!r} m, more than "
                         f"ROAD_MAX_POINTS = {_MAX_GRID_POINTS}")


def make_road(profile: str | None, params: dict | None = None) -> RoadProfile:
    """Build a road from its variant name and a dict of Road FMU parameters (SI).

    ``profile`` None takes ``params["profile"]`` (default ``"iso8608"``); if
    both are given they must agree. Missing keys take ``PARAMETERS`` defaults.
    Raises ValueError naming an unknown profile, an unknown key or a bad value.
    """
    params = dict(params or {})
    unknown = sorted(k for k in params if k not in PARAMETERS)
    if unknown:
        raise ValueError(f"unknown road parameter(s) {', '.join(map(repr, unknown))}; "
                         f"known: {', '.join(PARAMETERS)}")
    given = params.get("profile")
    if profile is None:
        profile = given if given is not None else PARAMETERS["profile"][0]
    elif given is not None and given != profile:
        raise ValueError(f"road profile {profile!r} contradicts parameter 'profile' = {given!r}")
    if profile not in PROFILES:
        raise ValueError(f"unknown road profile {profile!r}; known: {', '.join(PROFILES)}")

    common = dict(speed=_number(params, "speed", nonnegative=True),
                  start_distance=_number(params, "start_distance"))
    if profile == "iso8608":
        return Iso8608FilteredNoiseRoad(
            _roughness(params), seed=_integer(params, "seed"),
            spatial_step=_number(params, "iso.spatial_step", positive=True),
            cutoff=_number(params, "iso.cutoff", positive=True), **common)
    if profile == "iso8608_sines":
        n_min = _number(params, "sines.n_min", positive=True)
        n_max = _number(params, "sines.n_max", positive=True)
        if not n_max > n_min:
            raise ValueError(f"road parameter 'sines.n_max' ({n_max!r} cycle/m) must exceed "
                             f"'sines.n_min' ({n_min!r} cycle/m)")
        return Iso8608SinesRoad(_roughness(params), seed=_integer(params, "seed"),
                                count=_bounded(_integer(params, "sines.count", minimum=1), "sines.count"),
                                n_min=n_min, n_max=n_max, **common)
    if profile == "bump":
        return BumpRoad(_number(params, "bump.height"),
                        _number(params, "bump.length", positive=True),
                        _number(params, "bump.position"), **common)
    if profile == "sine":
        return SineRoad(_number(params, "sine.amplitude"),
                        _number(params, "sine.wavelength", positive=True), **common)
    # csv
    path = params.get("csv.file", PARAMETERS["csv.file"][0])
    if not isinstance(path, (str, Path)) or not str(path).strip():
        raise ValueError(f"road parameter 'csv.file' must name a CSV file, got {path!r}")
    return CsvRoad.from_file(path, **common)
