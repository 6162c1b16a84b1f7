"""Convergence study: the FMU master against the monolithic reference.

``converge(scenario, steps=[...], couplings=[...]) -> ConvergenceTable`` runs
every case (and seed) of a scenario through the co-simulation master at each
communication step and coupling, runs the monolithic reference
(``mrcosim.reference.simulate_reference``) of the SAME loop, and reports per
KPI (the keys of ``mrcosim.metrics.kpis``) the relative error
``master / reference - 1``. ``mrcosim converge SCENARIO`` wraps it.

Same loop
---------
For each run the parameters the master gives each FMU (the scenario's
parameter sets, case values and road seed, resolved against the FMU exactly
as ``mrcosim run`` does) are completed with the FMU's defaults and mapped by
component kind to ``LoopConfig(road=..., vehicle=..., damper=..., controller=...)``.
The reference samples the controller with the period the master gives it:
``controller_period = step * step_multiple(Controller)``. So at every step
the reference is the sampled-data system the master approximates, and the
error measured is coupling error only (value exchange, held inputs, the
vehicle's linearised damper force), not the effect of the sampling period
on the control law. With ``controller_period`` given, the Controller's step
multiple is set to ``controller_period / step`` at every step (multi-rate:
the controller at a fixed period, vehicle and damper faster), and one
reference serves all steps.

Same samples
------------
Both are recorded at every controller sample (output interval = controller
period, whatever the scenario's output interval) and their KPIs come from
``mrcosim.metrics.kpis`` with the scenario's warm-up. Every sample, because
laws that use the body acceleration (ADD, SH-ADD) chatter at the
controller's Nyquist rate (the current alternates high/low from one sample
to the next in about half of the samples): a grid of every 2nd sample sees
one phase of that chatter only, and the KPI then depends on which phase,
which one different switching decision reverses. Measured on
controllers.toml, ADD with the controller at 0.5 ms, 10 s: recorded every
1 ms the RMS body acceleration differs from the reference by -3.1 %,
recorded every 0.5 ms by +0.01 % (docs/convergence.md).

Next to the KPIs each row carries the relative RMS difference of the time
histories (``signal_errors``: RMS(master - reference)
/ RMS(reference) after the warm-up) of body acceleration, suspension and
tyre deflection: they show the order of convergence where the KPIs, which
are averages, hide it.

The reference depends on the case, seed, controller period, stop time and
output grid, not on the coupling: each one is computed once per call.
"""
from __future__ import annotations

import json
import math
import time as _time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import metrics
from ..build import all_specs
from ..reference import LoopConfig, simulate_reference
from .cosim import ConfigurationError
from .results import KPI_UNITS, TABLE_KPIS, _format
from .run import run
from .scenario import COUPLINGS, Scenario, load_scenario
from .ssp import SystemStructureError, read_ssd

__all__ = ["ConvergenceRow", "ConvergenceTable", "converge", "DEFAULT_STEPS", "TOLERANCE"]

DEFAULT_STEPS = (2e-3, 1e-3, 5e-4, 2.5e-4)
"""s: communication steps studied when none are given."""

TOLERANCE = 0.01
"""Relative KPI error the default step and coupling must meet (issue 3: 1 %)."""

SIGNALS = {"body_acceleration": "Vehicle.body_acceleration",
           "suspension_deflection": "Vehicle.suspension_deflection",
           "tyre_deflection": "Vehicle.tyre_deflection"}
KINDS = ("road", "vehicle", "damper", "controller")
_GRID_TOL = 1e-9


@dataclass
class ConvergenceRow:
    """One run (case, seed) at one step and coupling, with its reference."""
    case: str
    seed: int | None
    step: float                   # s, communication step
    coupling: str
    controller_period: float      # s, controller sampling period (master and reference)
    output_interval: float        # s, grid of both KPI computations
    complete: bool
    error: str | None
    kpis: dict[str, float]        # master KPIs (SI, see results.KPI_UNITS)
    reference: dict[str, float]   # reference KPIs
    relative_error: dict[str, float]   # master/reference - 1 per KPI
    signal_errors: dict[str, float]    # RMS(master - reference)/RMS(reference), after warm-up
    current_mismatch: float       # fraction of samples after warm-up where the currents differ (> 1 uA)
    master_wall_time: float       # s
    reference_wall_time: float    # s (0 when the reference was reused)

    @property
    def label(self) -> str:
        return self.case if self.seed is None else f"{self.case}-seed{self.seed}"

    @property
    def diverged(self) -> bool:
        """The run left a plausibility bound (master/plausibility.py): the setting is numerically unstable."""
        return bool(self.error) and self.error.startswith("diverged at")

    def max_error(self, keys=TABLE_KPIS) -> float:
        """Largest |relative error| over ``keys`` (inf when the run failed)."""
        if not self.complete:
            return math.inf
        return max(abs(self.relative_error[k]) for k in keys)


@dataclass
class ConvergenceTable:
    scenario: str
    stop_time: float
    warmup: float
    rows: list[ConvergenceRow]
    loop_breaks: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def settings(self) -> list[tuple[float, str, float]]:
        """(step, coupling, controller period) in the order run."""
        seen = []
        for r in self.rows:
            key = (r.step, r.coupling, r.controller_period)
            if key not in seen:
                seen.append(key)
        return seen

    def worst(self, step: float, coupling: str, keys=TABLE_KPIS) -> float:
        """Largest |relative error| over every run at (step, coupling)."""
        errs = [r.max_error(keys) for r in self.rows if r.step == step and r.coupling == coupling]
        return max(errs) if errs else math.nan

    def passing(self, tolerance: float = TOLERANCE, keys=TABLE_KPIS) -> list[tuple[float, str, float]]:
        """Settings at which every run's KPIs in ``keys`` are within ``tolerance``."""
        return [s for s in self.settings()
                if all(r.max_error(keys) <= tolerance for r in self.rows
                       if (r.step, r.coupling, r.controller_period) == s)]

    def format(self, keys=TABLE_KPIS) -> str:
        short = {"rms_body_acceleration": "acc", "rms_body_acceleration_wk": "acc_wk",
                 "rms_suspension_deflection": "susp", "rms_tyre_deflection": "tyre",
                 "rms_dynamic_tyre_load": "tyre_load"}
        head = ["case", "step [ms]", "ctrl [ms]", "coupling"] + [f"{short.get(k, k)} [%]" for k in keys] \
            + ["max [%]", "acc(t) [%]"]
        rows = []
        for r in self.rows:
            common = [r.label, f"{1e3 * r.step:g}", f"{1e3 * r.controller_period:g}", r.coupling]
            if not r.complete:
                rows.append(common + ["diverged" if r.diverged else "failed"] * len(keys) + ["inf", "-"])
                continue
            rows.append(common + [f"{100 * r.relative_error[k]:+.3f}" for k in keys]
                        + [f"{100 * r.max_error(keys):.3f}", f"{100 * r.signal_errors['body_acceleration']:.2f}"])
        text = _format(head, rows)
        lines = [f"KPI relative error master/reference - 1 ({self.scenario}, {self.stop_time:g} s, "
                 f"warm-up {self.warmup:g} s); acc(t): RMS of the body acceleration difference / RMS",
                 text, "", "worst |error| over all runs per setting:"]
        for step, coupling, period in self.settings():
            worst = self.worst(step, coupling)
            diverged = any(r.diverged for r in self.rows if (r.step, r.coupling) == (step, coupling))
            flag = "diverged" if diverged else "ok" if worst <= TOLERANCE else "over 1 %"
            lines.append(f"  step {1e3 * step:g} ms, controller {1e3 * period:g} ms, {coupling}: "
                         f"{100 * worst:.3f} % ({flag})")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        def clean(v):
            if isinstance(v, float) and not math.isfinite(v):
                return None
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            return v
        return {"scenario": self.scenario, "stop_time": self.stop_time, "warmup": self.warmup,
                "tolerance": TOLERANCE, "table_kpis": list(TABLE_KPIS), "kpi_units": KPI_UNITS,
                "loop_breaks": self.loop_breaks, "warnings": self.warnings,
                "worst": [{"step": s, "coupling": c, "controller_period": p,
                           "max_relative_error": clean(self.worst(s, c))} for s, c, p in self.settings()],
                "rows": [{**{k: clean(v) for k, v in asdict(r).items()}, "diverged": r.diverged} for r in self.rows]}

    def write_json(self, path: Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")
        return path


def _whole(a: float, b: float) -> int | None:
    n = round(a / b)
    return n if n >= 1 and abs(n * b - a) <= _GRID_TOL * max(a, b) else None


def _check_steps(steps, what="steps") -> list[float]:
    try:
        values = [float(s) for s in steps]
    except (TypeError, ValueError):
        raise ConfigurationError(f"{what} must be numbers (s), got {steps!r}") from None
    if not values:
        raise ConfigurationError(f"{what}: give at least one communication step (s)")
    for s in values:
        if not (math.isfinite(s) and s > 0.0):
            raise ConfigurationError(f"{what}: communication step must be > 0 s, got {s!r}")
    return values


def loop_config(fmus: dict[str, str], parameters: dict) -> LoopConfig:
    """The reference's LoopConfig (period left at its default) of a run.

    fmus: component name -> FMU name (``Road``, ``Vehicle``... as in the SSD);
    parameters: the run's resolved parameters per component. Each
    component's FMU defaults (its spec) are completed with them, then
    assigned by the spec's kind (road, vehicle, damper, controller);
    anything else is refused.
    """
    specs = all_specs()
    by_kind: dict[str, dict] = {}
    for name, fmu in fmus.items():
        spec = specs.get(fmu)
        if spec is None or spec.kind not in KINDS:
            raise ConfigurationError(f"converge: component '{name}' ({fmu}.fmu) is not one of the quarter-car "
                                     f"loop's FMUs ({', '.join(KINDS)}); the reference has no model of it")
        if spec.kind in by_kind:
            raise ConfigurationError(f"converge: two {spec.kind} components; the reference models one loop")
        by_kind[spec.kind] = {**spec.defaults(), **parameters.get(name, {})}
    missing = [k for k in KINDS if k not in by_kind]
    if missing:
        raise ConfigurationError(f"converge: the system lacks a {', '.join(missing)} component; the reference "
                                 f"models the closed loop road, vehicle, damper, controller")
    return LoopConfig(road=by_kind["road"], vehicle=by_kind["vehicle"], damper=by_kind["damper"],
                      controller=by_kind["controller"])


def _signal_errors(columns: dict, ref: dict, warmup: float) -> dict[str, float]:
    t = np.asarray(columns["time"])
    keep = t >= warmup
    out = {}
    for sig, col in SIGNALS.items():
        x = np.asarray(ref[sig])[keep]
        y = np.asarray(columns[col])[keep]
        scale = math.sqrt(float(np.mean(x * x)))
        out[sig] = math.sqrt(float(np.mean((y - x) ** 2))) / scale if scale > 0 else math.nan
    return out


def _current_mismatch(columns: dict, ref: dict, warmup: float) -> float:
    """Fraction of the samples after the warm-up where the two currents differ by more than 1 uA."""
    if "Controller.current" not in columns:
        return math.nan
    keep = np.asarray(columns["time"]) >= warmup
    diff = np.abs(np.asarray(columns["Controller.current"])[keep] - np.asarray(ref["current"])[keep])
    return float(np.mean(diff > 1e-6))


def converge(scenario_path, steps=DEFAULT_STEPS, couplings=("jacobi", "gauss-seidel"), stop_time=None, *,
             controller_period: float | None = None, overrides: list[str] | None = None, fmu_dir=None,
             progress=None) -> ConvergenceTable:
    """Relative KPI error of the master vs the monolithic reference, per case, step and coupling.

    scenario_path: scenario file (or its parsed dict) with the quarter-car loop.
    steps: communication steps (s); each must divide the stop time.
    couplings: any of the master's couplings (scenario.COUPLINGS), e.g. "jacobi", "gauss-seidel".
    stop_time: s, overrides the scenario's (None: keep it).
    controller_period: s; None: the Controller keeps the scenario's step multiple,
        so its period is step*multiple; else the multiple is controller_period/step,
        which must be a whole number at every step.
    overrides: ``--set`` style "dotted.key=value" scenario overrides.
    fmu_dir: folder with the FMUs (default build/fmus, built when missing).
    progress: called with each finished ConvergenceRow (e.g. to print it).

    Raises ScenarioError / ConfigurationError (ValueError) naming the bad input
    before anything is run.
    """
    steps = _check_steps(steps)
    couplings = list(couplings)
    if not couplings:
        raise ConfigurationError("couplings: give at least one of " + ", ".join(COUPLINGS))
    for c in couplings:
        if c not in COUPLINGS:
            raise ConfigurationError(f"coupling must be one of {', '.join(COUPLINGS)}, got {c!r}")
    if controller_period is not None:
        controller_period = _check_steps([controller_period], "controller_period")[0]
    base = list(overrides or [])
    if stop_time is not None:
        stop_time = _check_steps([stop_time], "stop_time")[0]
        base.append(f"experiment.stop_time={stop_time!r}")
    if isinstance(scenario_path, Scenario):
        raise ConfigurationError("converge needs a scenario file or dict (it re-reads it per step)")
    scenario = load_scenario(scenario_path, base)
    exp = scenario.experiment

    # Every setting is validated before the first run (FMU-level checks happen in run(), per setting).
    plans = []
    for step in steps:
        # the loader's own checks first (step > 0 and dividing the stop time), with its messages
        load_scenario(scenario_path, base + [f"experiment.step={step!r}", f"experiment.output_interval={step!r}"])
        multiples = dict(exp.step_multiples)
        if controller_period is not None:
            m = _whole(controller_period, step)
            if m is None:
                raise ConfigurationError(f"controller_period {controller_period!r} s is not a whole multiple "
                                         f"of the step {step!r} s")
            multiples["Controller"] = m
        period = step * multiples.get("Controller", 1)
        interval = period   # compare on every controller sample (module docstring, "Same samples")
        if _whole(exp.stop_time, interval) is None:
            raise ConfigurationError(f"stop time {exp.stop_time!r} s is not a whole multiple of the controller "
                                     f"period {period!r} s (step {step!r} s)")
        for coupling in couplings:
            ov = base + [f"experiment.step={step!r}", f"experiment.output_interval={interval!r}",
                         f"experiment.coupling={coupling!r}".replace("'", '"')]
            ov += [f"experiment.step_multiples.{c}={m}" for c, m in multiples.items()]
            sc = load_scenario(scenario_path, ov)
            plans.append((step, coupling, period, interval, sc))

    try:
        system = read_ssd(scenario.system_path)
    except SystemStructureError as exc:
        raise ConfigurationError(str(exc)) from None
    fmus = {c.name: Path(c.fmu_name).stem for c in system.components}
    loop_config(fmus, {})   # refuses a system that is not the quarter-car loop, before any run
    rows: list[ConvergenceRow] = []
    references: dict[str, tuple[dict, float]] = {}
    loop_breaks, warnings = [], []
    for step, coupling, period, interval, sc in plans:
        start = _time.perf_counter()
        result = run(sc, fmu_dir=fmu_dir)
        wall = (_time.perf_counter() - start) / max(1, len(result.runs))
        loop_breaks = loop_breaks or list(result.loop_breaks)
        for w in result.warnings:
            if w not in warnings:
                warnings.append(w)
        for r in result.runs:
            rows.append(_compare(r, sc, fmus, step, coupling, period, interval, wall, references, warnings))
            if progress is not None:
                progress(rows[-1])
    return ConvergenceTable(scenario.name, exp.stop_time, exp.warmup, rows, loop_breaks, warnings)


def _compare(r, sc, fmus, step, coupling, period, interval, wall, references, warnings) -> ConvergenceRow:
    exp = sc.experiment
    cfg = loop_config(fmus, r.parameters)
    cfg.controller_period = period
    ctrl, damp = cfg.controller, cfg.damper
    if float(ctrl.get("i_max", 0.0)) > float(damp.get("current_max", math.inf)):
        msg = (f"case '{r.name}': controller i_max {ctrl['i_max']} A exceeds the damper's current_max "
               f"{damp['current_max']} A: the Damper FMU clamps, the reference does not")
        if msg not in warnings:
            warnings.append(msg)
    key = json.dumps([cfg.road, cfg.vehicle, cfg.damper, cfg.controller, period, exp.stop_time, interval],
                     sort_keys=True, default=str)
    ref_wall = 0.0
    if key not in references:
        start = _time.perf_counter()
        ref = simulate_reference(cfg, exp.stop_time, interval)
        ref_wall = _time.perf_counter() - start
        vehicle = cfg.vehicle
        kt = float(vehicle["kt"])
        static = (float(vehicle["ms"]) + float(vehicle["mu"])) * 9.80665
        references[key] = (ref, metrics.kpis(ref["time"], ref, warmup=exp.warmup, kt=kt, static_load=static))
    ref, ref_kpis = references[key]
    if r.complete and r.kpis:
        rel = {k: r.kpis[k] / ref_kpis[k] - 1.0 if ref_kpis[k] != 0.0 else math.nan for k in ref_kpis}
        sig = _signal_errors(r.columns, ref, exp.warmup)
        mismatch = _current_mismatch(r.columns, ref, exp.warmup)
    else:
        rel, sig, mismatch = {}, {}, math.nan
    return ConvergenceRow(r.name, r.seed, step, coupling, period, interval, r.complete and bool(r.kpis), r.error,
                          dict(r.kpis), dict(ref_kpis), rel, sig, mismatch, wall, ref_wall)
