"""Bounds shared by both flavours of every FMU: the work one call may do, what a file read may take.

Standard library only (bundled into every Python-flavour FMU); the native
flavour's C tables are generated from these names, so each bound is written
once. A call that would pass a bound is refused with a message naming the
bound, the variable and the time, never truncated silently.
"""
INT32_MIN = -2**31                  # FMI 2.0 Integer is a 32-bit signed int
INT32_MAX = 2**31 - 1
MAX_SUBSTEPS_PER_STEP = 1_000_000   # internal integration sub-steps in one doStep (Vehicle, Damper)
ROAD_MAX_POINTS = 20_000_000        # grid points one ISO 8608 road may generate (160 MB of doubles)
CSV_MAX_BYTES = 64 * 2**20          # size of a road CSV file
CSV_MAX_LINE = 4096                 # bytes in one line of a road CSV file


def substeps(h: float, max_internal_step: float, what: str = "doStep") -> int:
    """Number of internal sub-steps n = ceil(h / max_internal_step) for one step of h (s), at least 1.

    Raises ValueError (naming the bound) when n would exceed MAX_SUBSTEPS_PER_STEP: a doStep of
    h = 1e6 s at a 0.1 ms sub-step would otherwise run 1e10 RK4 steps (hours) instead of failing.
    """
    import math
    if not (math.isfinite(h) and h > 0.0):
        raise ValueError(f"{what}: step size must be a finite number > 0 s, got {h!r}")
    ratio = h / max_internal_step
    if not ratio - 1e-9 <= MAX_SUBSTEPS_PER_STEP:   # also an infinite or NaN ratio
        needed = math.ceil(ratio - 1e-9) if math.isfinite(ratio) else ratio
        raise ValueError(f"{what}: a step of {h!r} s needs {needed} internal sub-steps of at most "
                         f"{max_internal_step!r} s, more than MAX_SUBSTEPS_PER_STEP = {MAX_SUBSTEPS_PER_STEP}: "
                         f"use a smaller communication step")
    return max(1, math.ceil(ratio - 1e-9))
