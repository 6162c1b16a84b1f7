"""Run an exported ``.ssp`` in libcosim (Open Simulation Platform) and in our master.

``run_libcosim(ssp)`` loads the archive with ``CosimExecution.from_ssp_file``
(libcosim unpacks it, imports the FMUs through Modelon's FMI Library, applies
the ParameterBindings and the connections), observes the recorded signals
with a buffered time-series observer, runs to the stop time and returns a
``Run`` (columns ``time`` + ``Component.variable``, KPIs, wall time).
``run_ours(ssp, coupling=...)`` runs the same archive (same FMU files, same
parameter values, same step) in ``mrcosim.master``.

libcosim's fixed-step algorithm (libcosim ``fixed_step_algorithm.cpp``,
``slave_simulator.cpp``): initialization mode for every FMU, N passes of
"set cached inputs, read outputs, transfer" (N = number of FMUs), exit
initialization mode, read outputs, transfer; then each step: every FMU sets
its cached inputs, steps and has its outputs read; then every connection
copies the read output into the destination's input cache. Observers read
those cached outputs. Our master's ``coupling = "jacobi-transfer"``
reproduces this exactly (``mrcosim.master.cosim`` docstring), so the two
trajectories agree to the last bit; ``compare`` measures it.

libcosim ignores a parameter it cannot apply with only a log warning (SSP
allows that), so ``run_libcosim`` reads every bound parameter back through a
last-value observer after the run and reports mismatches in
``Run.parameter_mismatches`` (empty when all were applied).

Time in libcosim is integer nanoseconds: step and stop time are rounded to
1 ns; the returned time column is the observers' time points in seconds.

libcosimpy 0.0.6's ``time_series_real_samples`` drops the last sample when
the series starts at step 0 (it trims one entry per step number 0), so the
samples are read here through the C function directly.
"""
from __future__ import annotations

import math
import shutil
import time as _time
from ctypes import POINTER, c_double, c_int, c_int64, c_size_t, c_uint32
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import metrics
from ..archive import scratch_dir, temp_dir_env
from ..master.run import KPI_SIGNALS
from .ssp_export import read_ssp, remove

G = 9.80665  # m/s2, as mrcosim.master.run


class LibcosimError(RuntimeError):
    """libcosim could not load or run the archive; the message says what it reported."""


@dataclass
class Run:
    columns: dict[str, np.ndarray]
    kpis: dict[str, float]
    wall_time: float                      # s, stepping only (not loading)
    step: float
    stop_time: float
    parameter_mismatches: list[str] = field(default_factory=list)
    parameters_checked: int = 0


def _read_checked(ssp_path):
    """read_ssp after every entry of the archive and of each FMU in it is checked (mrcosim.archive), and
    each component's source is inside the archive (mrcosim.master.ssp.source_problem, via read_ssd):
    libcosim extracts both itself, without such checks."""
    from ..archive import ArchiveError, check_archive
    try:
        check_archive(ssp_path)
    except ArchiveError as exc:
        raise LibcosimError(str(exc)) from None
    content = read_ssp(ssp_path)
    try:
        for comp, fmu in content.fmus.items():
            if not Path(fmu).is_file():
                raise LibcosimError(f"{ssp_path}: component '{comp}': its source is not a file in the archive")
            check_archive(fmu)
    except ArchiveError as exc:
        remove(content)
        raise LibcosimError(f"{ssp_path}: {exc}") from None
    except LibcosimError:
        remove(content)
        raise
    return content


def _ns(seconds: float) -> int:
    return int(round(seconds * 1e9))


def _settings(content, step, stop_time, record):
    exp = content.experiment
    step = float(step if step is not None else exp.get("step", 0.0))
    stop = float(stop_time if stop_time is not None else exp.get("stopTime", 0.0))
    if not (step > 0 and math.isfinite(step)):
        raise ValueError(f"step must be > 0 s (give --step: the archive has no mrcosim step), got {step!r}")
    if not (stop > 0 and math.isfinite(stop)):
        raise ValueError(f"stop time must be > 0 s, got {stop!r}")
    record = tuple(record or exp.get("record") or KPI_SIGNALS.values())
    return step, stop, record


def _kpis(columns, content) -> dict[str, float]:
    signals = {k: np.asarray(columns[v]) for k, v in KPI_SIGNALS.items() if v in columns}
    t = np.asarray(columns["time"])
    warmup = float(content.experiment.get("warmup", 0.0))
    if len(signals) < len(KPI_SIGNALS) or t.size < 2 or t[-1] <= warmup:
        return {}
    vehicle = content.parameters.get("Vehicle", {})
    from fmpy import read_model_description
    md = read_model_description(str(content.fmus["Vehicle"]))
    starts = {v.name: v.start for v in md.modelVariables}

    def value(name):
        return float(vehicle.get(name, starts[name]))
    return metrics.kpis(t, signals, warmup=warmup, kt=value("kt"), static_load=(value("ms") + value("mu")) * G)


def _real_samples(observer, slave: int, vr: int, count: int):
    from libcosimpy._internal import libcosimc, wrap_function
    fn = wrap_function(lib=libcosimc(), funcname="cosim_observer_slave_get_real_samples",
                       argtypes=[POINTER(type(observer)), c_int, c_uint32, c_int64, c_size_t,
                                 c_double * count, c_int64 * count, c_int64 * count], restype=c_int64)
    values, steps, times = (c_double * count)(), (c_int64 * count)(), (c_int64 * count)()
    n = fn(observer.ptr(), slave, vr, 0, count, values, steps, times)
    if n < 0:
        raise LibcosimError(f"reading samples of slave {slave} variable {vr} failed: {_last_error()}")
    return np.array(times[:n], dtype=np.int64), np.array(steps[:n], dtype=np.int64), np.array(values[:n])


def _last_error() -> str:
    from libcosimpy._internal import get_last_error_message
    return get_last_error_message()


def run_libcosim(ssp_path, *, step: float | None = None, stop_time: float | None = None,
                 record=None) -> Run:
    """Run ``ssp_path`` in libcosim; step/stop_time (s) default to the archive's annotations."""
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(CosimLogLevel.WARNING)   # libcosim's default prints every FMI Library call (debug)
    content = _read_checked(ssp_path)
    # libcosim unpacks each FMU into the temp dir and leaves it there: give it a scratch TMPDIR of its own,
    # removed (with what it unpacked) when the run ends
    scratch = str(scratch_dir("mrcosim-libcosim-"))   # names its owner: a kill -9's is removed later
    execution = None
    try:
        with temp_dir_env(scratch):
            step, stop, record = _settings(content, step, stop_time, record)
            try:
                execution = CosimExecution.from_ssp_file(str(Path(ssp_path).resolve()), step_size=_ns(step))
            except AssertionError:
                raise LibcosimError(f"libcosim cannot load {ssp_path}: {_last_error()}") from None
            index = {info.name.decode(): info.index for info in execution.slave_infos()}
            variables = {name: {v.name.decode(): v for v in execution.slave_variables(i)} for name, i in index.items()}
            n_samples = round(stop / step) + 2
            series = CosimObserver.create_time_series(buffer_size=n_samples + 8)
            last = CosimObserver.create_last_value()
            execution.add_observer(series)
            execution.add_observer(last)
            for signal in record:
                comp, var = signal.split(".", 1)
                if comp not in index or var not in variables[comp]:
                    raise LibcosimError(f"record: libcosim has no variable {signal}")
                series.start_time_series(index[comp], variables[comp][var].reference, CosimVariableType.REAL)
            start = _time.perf_counter()
            ok = execution.simulate_until(target_time=_ns(stop))
            wall = _time.perf_counter() - start
            if not ok:
                raise LibcosimError(f"libcosim stopped before t = {stop} s: {_last_error()}")
            columns: dict[str, np.ndarray] = {}
            for signal in record:
                comp, var = signal.split(".", 1)
                t_ns, steps, values = _real_samples(series, index[comp], variables[comp][var].reference, n_samples)
                if "time" not in columns:
                    columns["time"] = t_ns / 1e9
                elif len(t_ns) != len(columns["time"]):
                    raise LibcosimError(f"{signal}: {len(t_ns)} samples, other signals have {len(columns['time'])}")
                columns[signal] = values
            mismatches, checked = _check_parameters(last, content, index, variables)
            run = Run(columns, {}, wall, step, stop, mismatches, checked)
            run.kpis = _kpis(columns, content)
            return run
    finally:
        remove(content)
        del execution   # frees the FMU instances before their folders go
        shutil.rmtree(scratch, ignore_errors=True)


def _check_parameters(last, content, index, variables) -> tuple[list[str], int]:
    """Read every bound parameter back from libcosim; (mismatches, number checked)."""
    bad, checked = [], 0
    for comp, values in content.parameters.items():
        for name, expected in values.items():
            ref = variables[comp][name].reference
            if isinstance(expected, str):
                got = last.last_string_values(index[comp], [ref])[0]
                got = got.decode() if isinstance(got, bytes) else got
            elif isinstance(expected, bool):
                got = last.last_boolean_values(index[comp], [ref])[0]
            elif isinstance(expected, int):
                got = last.last_integer_values(index[comp], [ref])[0]
            else:
                got = last.last_real_values(index[comp], [ref])[0]
            checked += 1
            if got != expected:
                bad.append(f"{comp}.{name}: bound {expected!r}, libcosim has {got!r}")
    return bad, checked


def run_ours(ssp_path, *, coupling: str = "jacobi-transfer", step: float | None = None,
             stop_time: float | None = None, record=None, clock: str | None = None) -> Run:
    """Run ``ssp_path`` (its FMUs, parameter values and system) in ``mrcosim.master``; ``clock``:
    master/clock.py (None: the coupling's default)."""
    from ..master.cosim import CoSimulation, Recorder, run_loop
    content = _read_checked(ssp_path)   # the master removes the FMU folders it extracts (Slave.free)
    try:
        step, stop, record = _settings(content, step, stop_time, record)
        cosim = CoSimulation(content.system, content.fmus, content.parameters, step, coupling=coupling,
                             stop_time=stop, clock=clock)
        recorder = Recorder([tuple(r.split(".", 1)) for r in record], 1)
        start = _time.perf_counter()
        run_loop(cosim, recorder, round(stop / step))
        wall = _time.perf_counter() - start
        columns = {k: np.asarray(v, dtype=float) for k, v in recorder.columns().items()}
        run = Run(columns, {}, wall, step, stop)
        run.kpis = _kpis(columns, content)
        return run
    finally:
        remove(content)


@dataclass
class Agreement:
    max_abs: dict[str, float]          # signal -> max |a - b| (SI)
    max_rel: dict[str, float]          # signal -> max |a - b| / max |b|
    kpi_rel: dict[str, float]          # KPI -> |a - b| / |b|
    time_max_abs: float                # s
    samples: int

    @property
    def worst_rel(self) -> float:
        return max(list(self.max_rel.values()) + list(self.kpi_rel.values()), default=0.0)

    def as_dict(self) -> dict:
        return {"samples": self.samples, "time_max_abs_s": self.time_max_abs, "worst_relative": self.worst_rel,
                "signals_max_abs": self.max_abs, "signals_max_relative": self.max_rel, "kpis_relative": self.kpi_rel}


def compare(a: Run, b: Run) -> Agreement:
    """How far run ``a`` is from run ``b`` (the reference), per signal and KPI."""
    ta, tb = np.asarray(a.columns["time"]), np.asarray(b.columns["time"])
    if ta.shape != tb.shape:
        raise ValueError(f"the runs have {ta.size} and {tb.size} samples")
    abs_err, rel_err = {}, {}
    for name, ref in b.columns.items():
        if name == "time" or name not in a.columns:
            continue
        diff = float(np.max(np.abs(np.asarray(a.columns[name]) - ref), initial=0.0))
        scale = float(np.max(np.abs(ref), initial=0.0))
        abs_err[name] = diff
        rel_err[name] = diff / scale if scale > 0 else diff
    kpi = {k: abs(a.kpis[k] - v) / abs(v) if v else abs(a.kpis[k] - v) for k, v in b.kpis.items() if k in a.kpis}
    return Agreement(abs_err, rel_err, kpi, float(np.max(np.abs(ta - tb), initial=0.0)), int(ta.size))
