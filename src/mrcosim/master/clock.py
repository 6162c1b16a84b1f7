"""How the master counts time: the communication points t_k and the step size each doStep gets.

Hosts compute t_k differently in the last bit, and a last-bit difference can flip a branch of an FMU
(a fuzzy controller's membership edge, a road node): to get a host's numbers bit for bit, the master
counts time as that host does (scenario key ``experiment.clock``, ``mrcosim run --clock``). An FMU with
step multiple m due at macro step k steps from t_k with the step size ``step(k, m)``.

=============== ============================================= ============================== ==============
clock           t_k                                           doStep size from t_k           whose
=============== ============================================= ============================== ==============
``product``     t0 + k*h                                      m*h                            fmpy, the
                                                                                             default of
                                                                                             jacobi,
                                                                                             gauss-seidel,
                                                                                             sequential-
                                                                                             transfer
``sum``         t_0 = t0, t_k+1 = t_k + h, the last one       t_k+m - t_k                    OMSimulator
                ending at the stop time if the sum passes it
``sum-h``       t_0 = t0, t_k+1 = t_k + h                     m*h                            ecos
``nanoseconds`` (t0_ns + k*h_ns)/1e9, t0_ns = round(t0*1e9),  t_k+m - t_k                    libcosim, the
                h_ns = round(h*1e9)                                                          default of
                                                                                             jacobi-transfer
=============== ============================================= ============================== ==============

What each host does, from its sources:

- OMSimulator (``SystemWC::doStep``, ``ComponentFMUCS::stepUntil``, 3.0): ``tNext = time + h``, cut to
  the stop time when it passes it, ``time = tNext``; every FMU steps ``doStep(time, tNext - time)``.
  When the sum ends short of the stop time (1 ms steps: 2 s ends at 1.99999999999989 s) it takes one
  more step of the difference (1e-13 s); the master's run has its number of steps and does not.
- ecos (``simulation::step``, ``fixed_step_algorithm::step``, 0.7): ``newT = currentTime + stepSize``;
  every FMU steps ``doStep(currentTime, stepSize * decimationFactor)``; no stop time in the loop.
- libcosim: integer nanoseconds, ``to_double_time_point``/``to_double_duration``.

``Clock`` is the one definition: the Python master and the compiled engine (native/engine/engine.c,
which repeats these operations in C and is held to the same bits by tests/test_clock.py) both take it.
This module imports nothing heavy: the scenario reader takes its names from here.
"""
from __future__ import annotations

import math

CLOCKS = ("product", "sum", "sum-h", "nanoseconds")
SUM_CLOCKS = ("sum", "sum-h")
FIXED_STEP = ("product", "sum-h")    # each doStep gets m*h; the others the difference of two time points


def default_clock(coupling: str) -> str:
    """The clock of a coupling when the scenario names none: libcosim's for its transfer, else t0 + k*h."""
    return "nanoseconds" if coupling == "jacobi-transfer" else "product"


class Clock:
    """The time points t_k of one run (module docstring); ``at(k)`` and ``step(k, m)``."""

    def __init__(self, kind: str, t0: float, h: float, stop: float | None = None):
        if kind not in CLOCKS:
            raise ValueError(f"clock must be one of {', '.join(CLOCKS)}, got {kind!r}")
        self.kind, self.t0, self.h = kind, float(t0), float(h)
        # only OMSimulator's sum ends at the stop time; +inf leaves every other point as it is
        self.stop = float(stop) if kind == "sum" and stop is not None else math.inf
        self.t0_ns, self.h_ns = round(self.t0 * 1e9), round(self.h * 1e9)
        self._sums = [self.t0]    # the running sum so far: t_k for k < len

    def at(self, k: int) -> float:
        """t_k, s."""
        if self.kind == "product":
            return self.t0 + k * self.h
        if self.kind == "nanoseconds":
            return (self.t0_ns + k * self.h_ns) / 1e9
        sums, h, stop = self._sums, self.h, self.stop
        while len(sums) <= k:
            t = sums[-1] + h
            sums.append(stop if t > stop else t)
        return sums[k]

    def step(self, k: int, m: int = 1) -> float:
        """The step size of a doStep from t_k of an FMU with step multiple m, s."""
        if self.kind in FIXED_STEP:
            return self.h * m
        return self.at(k + m) - self.at(k)

    @property
    def fixed_step(self) -> bool:
        return self.kind in FIXED_STEP

    def describe(self, m: int) -> str:
        """The doStep size of step multiple m, as the plan prints it."""
        if self.fixed_step:
            return f"{m}*h"
        return f"t_k+{m} - t_k, clock {self.kind}"
