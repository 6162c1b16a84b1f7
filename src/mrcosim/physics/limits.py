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
