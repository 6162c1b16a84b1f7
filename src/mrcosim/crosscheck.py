"""FMI Cross-Check reference files for the component FMUs.

For every FMU ``fmus/<Name>/`` holds, in the layout of the FMI Cross-Check
repository (read by ``fmpy.cross_check`` and ``fmpy.util.read_ref_opt_file``):

* ``<Name>_in.csv``: the input signals (omitted for an FMU without inputs);
* ``<Name>_ref.opt``: ``StepSize``, ``StartTime``, ``StopTime``, ``RelTol``;
* ``<Name>_ref.csv``: the outputs fmpy.simulate_fmu produces from the built
  FMU with those inputs, at every communication point.

The references are for the DEFAULT parameters (the cross-check format has one
reference per model and no parameter file), so they pin the default variant
of each kind: Road ``iso8608``, Damper ``tanh`` reading A, Controller
``passive``. The Controller's default variant is the constant 0 A passive
law, so its reference is all zeros whatever the inputs; the other control
laws are checked variant by variant in ``tests/test_fmus.py``.

Experiments (SI units; the communication step is the output interval):

* Road: no inputs, 0..5 s, step 1 ms: ISO 8608 class C road, seed 1, 50 km/h
  (69 m of road, including the warm-up from h = 0).
* Vehicle: 0..1.5 s, step 1 ms. ``road_height`` is a 20 mm half-cosine bump
  from 0.05 s to 0.25 s (``road_velocity`` its exact derivative, so the
  vehicle's first-order hold follows the bump) and a 10 mm road step at
  1.0 s (``road_velocity`` 0: a step has no finite rate); ``damper_force`` is
  a 300 N pulse from 0.6 s to 0.7 s; ``damper_force_velocity_gradient`` is 0
  (the force is a prescribed signal here, not a damper).
* Damper: 0..4 s, step 1 ms: the paper's test, suspension_deflection
  x = 4 mm * sin(2*pi*2 Hz*t) with suspension_velocity its derivative, and a
  current staircase 0, 0.05, 0.10, 0.15, 0.20, 0.25, 0.30, 0.40 A, one
  period (0.5 s) per level; the last level is above ``current_max`` = 0.3 A
  and shows the clamp (``applied_current`` stays at 0.3 A). The paper's
  levels are 0, 0.05, 0.10, 0.15, 0.25, 0.30 A; 0.20 A fills the staircase.
* Controller: 0..2 s, step 1 ms: every input swept by a sine of its own
  frequency (incommensurate, so the (acceleration, velocity) plane is
  covered): body_acceleration 3 m/s2 at 1.1 Hz, body_velocity 0.4 m/s at
  0.7 Hz, wheel_velocity 0.6 m/s at 2.3 Hz, suspension_deflection 20 mm at
  0.5 Hz, suspension_velocity 0.6 m/s at 1.7 Hz.
* Actuator: no inputs, 0..9 s, step 2 ms: the default test-machine programme
  (4 mm, 2 Hz, currents 0, 0.05, 0.10, 0.15, 0.25, 0.30 A, 3 periods each).
* Any other FMU without inputs (e.g. one added later) gets 0..1 s at 1 ms; an
  FMU with inputs needs an entry in ``EXPERIMENTS``.

Input steps are written as two rows with the same time (left and right
value), the cross-check convention fmpy turns into an input event; every
other input row lies on the communication grid, so fmpy's linear
interpolation of the inputs returns the tabulated values. fmpy applies the
inputs at t_k before the step t_k -> t_k+1 and records the outputs after it:
a direct-feedthrough output recorded at t_k+1 (e.g. ``damper_force``) is
computed from the inputs of t_k. An importer that sets the inputs the same
way reproduces the reference.

Text format: a header row of plain (unquoted) names, then one row per
sample; times with ``{:.9g}``, values with ``{:.17g}`` (round-trip exact),
``\\n`` line ends. The same FMU gives the same bytes.

Verification (``verify_reference_files``) re-simulates with the stored
``_in.csv`` and ``_ref.opt`` and compares with ``_ref.csv``: per output the
error is max|y - y_ref| divided by max|y_ref| (absolute when the reference
column is all zero); an FMU passes when every error is <= ``rtol`` (default
1e-9: the build is deterministic, so anything larger is a change of the
model, not noise) and fmpy's cross-check band test
(``fmpy.cross_check.validate_result``) finds no problem.

Command line: ``mrcosim crosscheck`` (verify; builds the FMUs into a
temporary folder unless ``--fmu-dir`` is given; exit code 1 on a mismatch)
and ``mrcosim crosscheck --write`` (regenerate the files).
"""
from __future__ import annotations

import math
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

__all__ = ["Experiment", "EXPERIMENTS", "experiment", "write_input_csv", "write_opt_file",
           "simulate_reference", "write_reference_files", "verify_reference_files", "CheckResult",
           "compare", "register"]

TIME_FORMAT = "{:.9g}"
VALUE_FORMAT = "{:.17g}"


@dataclass(frozen=True)
class Experiment:
    """One cross-check run: time grid (s) and the inputs as functions of time.

    ``signal(t, after_event)`` returns the input values (in ``inputs`` order,
    SI) at time t; at a time listed in ``events`` it is called twice, with
    ``after_event`` False (value just before the step) and True (just after).
    """

    stop_time: float
    step_size: float
    inputs: tuple[str, ...] = ()
    signal: Callable[[float, bool], tuple[float, ...]] | None = None
    events: tuple[float, ...] = ()
    start_time: float = 0.0
    rel_tol: float = 1e-6
    description: str = ""

    @property
    def n_steps(self) -> int:
        return round((self.stop_time - self.start_time) / self.step_size)

    def times(self) -> list[float]:
        return [self.start_time + k * self.step_size for k in range(self.n_steps + 1)]

    def input_rows(self) -> list[tuple[float, tuple[float, ...]]]:
        """(time, values) rows; a time in ``events`` appears twice (left, right value)."""
        if not self.inputs:
            return []
        grid = self.times()
        tol = _EVENT_TOL
        for e in self.events:
            if not any(abs(t - e) <= tol for t in grid):
                raise ValueError(f"input event at t = {e!r} s is not on the communication grid "
                                 f"(step {self.step_size!r} s)")
        rows = []
        for t in grid:
            if any(abs(t - e) <= tol for e in self.events):
                rows.append((t, tuple(self.signal(t, False))))
            rows.append((t, tuple(self.signal(t, True))))
        return rows


# ------------------------------------------------------------------ experiments

_EVENT_TOL = 1e-9   # s; grid times closer than this to an event time are the event


def _past(t: float, t_event: float, after: bool) -> bool:
    """True once an input step at t_event has happened: after it, or at it on the right-hand side."""
    return t > t_event + _EVENT_TOL or (abs(t - t_event) <= _EVENT_TOL and after)


def _vehicle_signal(t: float, after: bool) -> tuple[float, ...]:
    bump_height, bump_start, bump_duration = 0.02, 0.05, 0.2      # m, s, s
    step_height, step_time = 0.01, 1.0                           # m, s
    pulse_force, pulse_on, pulse_off = 300.0, 0.6, 0.7           # N, s, s
    w = 2.0 * math.pi / bump_duration
    tau = t - bump_start
    if 0.0 <= tau <= bump_duration:
        zr = 0.5 * bump_height * (1.0 - math.cos(w * tau))
        zr_dot = 0.5 * bump_height * w * math.sin(w * tau)
    else:
        zr, zr_dot = 0.0, 0.0
    if _past(t, step_time, after):
        zr += step_height
    force = pulse_force if _past(t, pulse_on, after) and not _past(t, pulse_off, after) else 0.0
    return (zr, zr_dot, force, 0.0)


_DAMPER_LEVELS = (0.0, 0.05, 0.10, 0.15, 0.20, 0.25, 0.30, 0.40)   # A
_DAMPER_AMPLITUDE, _DAMPER_FREQUENCY = 0.004, 2.0                   # m, Hz
_DAMPER_LEVEL_TIME = 1.0 / _DAMPER_FREQUENCY                        # s, one period per level


def _damper_signal(t: float, after: bool) -> tuple[float, ...]:
    w = 2.0 * math.pi * _DAMPER_FREQUENCY
    level = sum(_past(t, k * _DAMPER_LEVEL_TIME, after) for k in range(1, len(_DAMPER_LEVELS)))
    return (_DAMPER_AMPLITUDE * math.sin(w * t), _DAMPER_AMPLITUDE * w * math.cos(w * t), _DAMPER_LEVELS[level])


_CONTROLLER_SWEEPS = (   # input -> (amplitude SI, frequency Hz, phase rad)
    ("body_acceleration", 3.0, 1.1, 0.0),
    ("body_velocity", 0.4, 0.7, 0.3),
    ("wheel_velocity", 0.6, 2.3, 0.0),
    ("suspension_deflection", 0.02, 0.5, 0.0),
    ("suspension_velocity", 0.6, 1.7, 1.0),
)


def _controller_signal(t: float, after: bool) -> tuple[float, ...]:
    return tuple(a * math.sin(2.0 * math.pi * f * t + p) for _, a, f, p in _CONTROLLER_SWEEPS)


EXPERIMENTS: dict[str, Experiment] = {
    "Road": Experiment(stop_time=5.0, step_size=1e-3,
                       description="default ISO 8608 class C road, seed 1, 50 km/h"),
    "Vehicle": Experiment(
        stop_time=1.5, step_size=1e-3,
        inputs=("road_height", "road_velocity", "damper_force", "damper_force_velocity_gradient"),
        signal=_vehicle_signal, events=(0.6, 0.7, 1.0),
        description="20 mm half-cosine road bump, 300 N damper force pulse, 10 mm road step"),
    "Damper": Experiment(
        stop_time=_DAMPER_LEVEL_TIME * len(_DAMPER_LEVELS), step_size=1e-3,
        inputs=("suspension_deflection", "suspension_velocity", "current"),
        signal=_damper_signal,
        events=tuple(_DAMPER_LEVEL_TIME * k for k in range(1, len(_DAMPER_LEVELS))),
        description="4 mm / 2 Hz sine, current staircase 0..0.3 A and 0.4 A (clamped)"),
    "Controller": Experiment(
        stop_time=2.0, step_size=1e-3, inputs=tuple(name for name, *_ in _CONTROLLER_SWEEPS),
        signal=_controller_signal, description="sine sweeps of every input"),
    "Actuator": Experiment(stop_time=9.0, step_size=2e-3,
                           description="the whole default staircase: 6 levels x 3 periods of 2 Hz"),
}
"""Cross-check experiment of each FMU (see the module docstring)."""

_FALLBACK = Experiment(stop_time=1.0, step_size=1e-3, description="no inputs, default parameters")


def experiment(name: str, input_names: tuple[str, ...] = ()) -> Experiment:
    """The experiment of FMU ``name``; FMUs without inputs fall back to 0..1 s at 1 ms."""
    if name in EXPERIMENTS:
        exp = EXPERIMENTS[name]
        if input_names and set(exp.inputs) != set(input_names):
            raise ValueError(f"cross-check experiment of {name} sets inputs {sorted(exp.inputs)}, "
                             f"the FMU has {sorted(input_names)}")
        return exp
    if input_names:
        raise ValueError(f"no cross-check experiment for FMU {name!r}, which has inputs "
                         f"{list(input_names)}: add one to mrcosim.crosscheck.EXPERIMENTS")
    return _FALLBACK


# ------------------------------------------------------------------ files

def _write_lines(path: Path, lines: list[str]) -> None:
    path.write_text("".join(line + "\n" for line in lines), encoding="utf-8", newline="\n")


def write_input_csv(path: Path, exp: Experiment) -> None:
    lines = [",".join(("time",) + exp.inputs)]
    for t, values in exp.input_rows():
        lines.append(",".join([TIME_FORMAT.format(t)] + [VALUE_FORMAT.format(float(v)) for v in values]))
    _write_lines(Path(path), lines)


def write_opt_file(path: Path, exp: Experiment) -> None:
    _write_lines(Path(path), [f"StepSize,{exp.step_size!r}", f"StartTime,{exp.start_time!r}",
                              f"StopTime,{exp.stop_time!r}", f"RelTol,{exp.rel_tol!r}"])


def _write_result_csv(path: Path, result) -> None:
    names = result.dtype.names
    lines = [",".join(names)]
    columns = [result[n].tolist() for n in names]
    for row in zip(*columns):
        lines.append(",".join([TIME_FORMAT.format(row[0])] + [VALUE_FORMAT.format(v) for v in row[1:]]))
    _write_lines(Path(path), lines)


def _paths(fmus_dir: Path, name: str) -> dict[str, Path]:
    folder = Path(fmus_dir) / name
    return {"in": folder / f"{name}_in.csv", "opt": folder / f"{name}_ref.opt", "ref": folder / f"{name}_ref.csv"}


def _input_names(fmu_path: Path) -> tuple[str, ...]:
    from fmpy import read_model_description
    md = read_model_description(str(fmu_path))
    return tuple(v.name for v in md.modelVariables if v.causality == "input")


def simulate_reference(fmu_path: Path, in_csv: Path | None, opt_file: Path):
    """fmpy.simulate_fmu of ``fmu_path`` with the cross-check inputs and options: structured array."""
    from fmpy import simulate_fmu
    from fmpy.util import read_csv, read_ref_opt_file
    opts = read_ref_opt_file(str(opt_file))
    signals = read_csv(str(in_csv)) if in_csv is not None and Path(in_csv).is_file() else None
    return simulate_fmu(str(fmu_path), start_time=opts["StartTime"], stop_time=opts["StopTime"],
                        output_interval=opts["StepSize"], relative_tolerance=opts["RelTol"], input=signals)


def _fmu_names(names) -> list[str]:
    if names:
        return list(names)
    from .build import all_specs
    return list(all_specs())


def write_reference_files(fmu_dir: Path, fmus_dir: Path, names=None) -> list[Path]:
    """Write ``<Name>_in.csv`` (if the FMU has inputs), ``_ref.opt`` and ``_ref.csv`` for each FMU.

    ``fmu_dir``: folder with the built ``<Name>.fmu``; ``fmus_dir``: the
    ``fmus/`` source tree (one sub-folder per FMU). The reference is simulated
    from the input file as written (read back), so it is exactly what a reader
    of the files gets. Returns the paths written.
    """
    written = []
    for name in _fmu_names(names):
        fmu_path = Path(fmu_dir) / f"{name}.fmu"
        if not fmu_path.is_file():
            raise FileNotFoundError(f"{fmu_path} not found: build the FMUs first (mrcosim build)")
        exp = experiment(name, _input_names(fmu_path))
        paths = _paths(fmus_dir, name)
        paths["ref"].parent.mkdir(parents=True, exist_ok=True)
        if exp.inputs:
            write_input_csv(paths["in"], exp)
            written.append(paths["in"])
        elif paths["in"].exists():
            paths["in"].unlink()
        write_opt_file(paths["opt"], exp)
        result = simulate_reference(fmu_path, paths["in"] if exp.inputs else None, paths["opt"])
        _write_result_csv(paths["ref"], result)
        written += [paths["opt"], paths["ref"]]
    return written


@dataclass
class CheckResult:
    """Outcome of re-simulating one FMU against its reference files."""

    name: str
    errors: dict = field(default_factory=dict)      # output -> max|y - y_ref| / max|y_ref|
    samples: int = 0
    problems: list = field(default_factory=list)

    @property
    def max_error(self) -> float:
        return max(self.errors.values(), default=0.0)

    def ok(self, rtol: float) -> bool:
        return not self.problems and self.max_error <= rtol


def compare(result, reference) -> tuple[dict, list]:
    """Per-output scaled max error between two structured arrays, and the problems found."""
    import numpy as np
    problems, errors = [], {}
    if result.shape != reference.shape:
        return errors, [f"{result.shape[0]} samples, reference has {reference.shape[0]}"]
    t_name_res, t_name_ref = result.dtype.names[0], reference.dtype.names[0]
    dt = float(np.max(np.abs(result[t_name_res] - reference[t_name_ref]), initial=0.0))
    if dt > 1e-12:
        problems.append(f"time grid differs from the reference by {dt:g} s")
    for name in reference.dtype.names[1:]:
        if name not in result.dtype.names:
            problems.append(f"output '{name}' of the reference is missing")
            continue
        y, y_ref = np.asarray(result[name], float), np.asarray(reference[name], float)
        scale = float(np.max(np.abs(y_ref), initial=0.0))
        err = float(np.max(np.abs(y - y_ref), initial=0.0))
        errors[name] = err / scale if scale > 0.0 else err
        if not np.all(np.isfinite(y)):
            problems.append(f"output '{name}' is not finite")
    return errors, problems


def verify_reference_files(fmu_dir: Path, fmus_dir: Path, names=None) -> dict[str, CheckResult]:
    """Re-simulate each FMU from its stored ``_in.csv``/``_ref.opt`` and compare with ``_ref.csv``."""
    from fmpy.cross_check import validate_result
    from fmpy.util import read_csv, read_ref_opt_file
    out = {}
    for name in _fmu_names(names):
        check = CheckResult(name)
        out[name] = check
        paths = _paths(fmus_dir, name)
        fmu_path = Path(fmu_dir) / f"{name}.fmu"
        missing = [str(p) for key, p in paths.items() if key != "in" and not p.is_file()]
        if not fmu_path.is_file():
            missing.append(str(fmu_path))
        elif _input_names(fmu_path) and not paths["in"].is_file():
            missing.append(str(paths["in"]))
        if missing:
            check.problems.append(f"missing {', '.join(missing)}")
            continue
        reference = read_csv(str(paths["ref"]))
        result = simulate_reference(fmu_path, paths["in"], paths["opt"])
        check.samples = len(result)
        check.errors, check.problems = compare(result, reference)
        opts = read_ref_opt_file(str(paths["opt"]))
        band = validate_result(result=result, reference=reference, t_start=opts["StartTime"],
                               t_stop=opts["StopTime"])
        if band is not None:
            check.problems.append(f"fmpy cross-check: {band}")
    return out


# ------------------------------------------------------------------ command line

def _user_error(message: str) -> int:
    # Printed here rather than raised as cli.UserError: under `python -m mrcosim.cli` the cli module
    # runs as __main__, and a UserError imported from mrcosim.cli would be another class.
    print(f"mrcosim: error: {message}", file=sys.stderr)
    return 2


def cmd_crosscheck(args) -> int:
    from .build import DEFAULT_KIND, FMUS_DIR, BuildError, build_all, check_names
    names = args.names or None
    try:
        check_names(names)
    except BuildError as exc:
        return _user_error(str(exc))
    with tempfile.TemporaryDirectory(prefix="mrcosim-crosscheck-") as tmp:
        if args.fmu_dir:
            fmu_dir = Path(args.fmu_dir)
            for name in _fmu_names(names):
                if not (fmu_dir / f"{name}.fmu").is_file():
                    return _user_error(f"{fmu_dir / (name + '.fmu')} not found (build it with `mrcosim build`)")
        else:
            fmu_dir = Path(tmp)
            build_all(fmu_dir, names, kind=args.kind or DEFAULT_KIND)
        if args.write:
            for path in write_reference_files(fmu_dir, FMUS_DIR, names):
                print(f"wrote {path}")
            return 0
        failed = 0
        for name, check in verify_reference_files(fmu_dir, FMUS_DIR, names).items():
            ok = check.ok(args.rtol)
            failed += not ok
            worst = max(check.errors, key=check.errors.get) if check.errors else "-"
            print(f"{name}: max scaled error {check.max_error:.3g} ({worst}) over {len(check.errors)} "
                  f"output(s) x {check.samples} samples: {'ok' if ok else 'MISMATCH'}")
            for problem in check.problems:
                print(f"    {problem}")
        return 1 if failed else 0


def register(sub) -> None:
    p = sub.add_parser("crosscheck", help="verify (or --write) the FMI cross-check reference files in fmus/")
    p.add_argument("names", nargs="*", help="FMUs (default: all)")
    p.add_argument("--write", action="store_true", help="regenerate <Name>_in.csv, _ref.opt and _ref.csv")
    p.add_argument("--fmu-dir", help="folder with built FMUs of either kind (default: build them into a temporary "
                                     "folder)")
    p.add_argument("--kind", choices=("native", "python"),
                   help="which flavour to build when --fmu-dir is not given (default: the default kind)")
    p.add_argument("--rtol", type=float, default=1e-9,
                   help="largest accepted error, scaled by each output's max |reference| (default 1e-9)")
    p.set_defaults(func=cmd_crosscheck)
