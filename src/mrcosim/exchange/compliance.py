"""FMU compliance suite: ``mrcosim validate [FMU ...] [--json FILE] [--cross-check-dir DIR]``.

Every check runs on every FMU given (default: the project's FMUs of the
default kind in ``build/fmus/<kind>``, ``--kind native|python|all``, built there
if missing) and gives pass or FAIL with a
detail; the command prints a table, optionally writes the report as JSON,
and exits 1 if any check failed. Checks, in order:

``archive-entries``
    every zip entry is a plain relative file or folder (``mrcosim.archive``:
    no ``..``, absolute names, drive letters, backslashes, links or devices,
    no name twice). It runs first, before anything extracts the FMU; if it
    fails, every other check fails as "not run" and nothing is extracted.
``fmpy-validate``
    ``fmpy.validation.validate_fmu`` reports no problem.
``fmi2-schema``
    modelDescription.xml is valid against the FMI 2.0 XSD fmpy ships (lxml).
``c-host``
    the FMU loads and runs in a plain C program (``native/fmu_host.c``,
    compiled here with the FMI headers fmpy ships; for a Python-flavour FMU the
    dynamic loader finds libpython through LD_LIBRARY_PATH = this Python's
    LIBDIR, a native FMU runs with that folder removed from LD_LIBRARY_PATH) for 0.05 s at
    1 ms with constant inputs, and every Real output equals fmpy's
    ``simulate_fmu`` of the same run to 1e-12 (relative).
``cross-check-tree``
    the FMU and its reference files (``fmus/<Model>/<Model>_ref.csv``,
    ``_ref.opt``, ``_in.csv`` if it has inputs, written by
    ``mrcosim crosscheck``) plus a generated ``ReadMe.txt`` are laid out as
    ``<dir>/fmus/2.0/cs/linux64/mrcosim/<version>/<Model>/`` (default dir
    ``build/cross-check``) and ``fmpy.cross_check.validate_vendor_repo.
    validate_test_fmu`` finds no problem. An FMU with no reference files
    (not one of ours) fails this check and the next.
``cross-check-reproduce``
    fmpy simulates the FMU with the tree's ``_in.csv``/``_ref.opt`` and the
    result passes fmpy's cross-check band test (``validate_result``); the
    detail gives the largest error scaled by each output's max |reference|.
Call-sequence robustness, run in one subprocess per FMU (through fmpy's
``FMU2Slave`` with a logger), so that a crash fails the check it happened
in (and those after it) instead of ending the run:

``dostep-before-init``
    fmi2DoStep in the instantiated state returns fmi2Error, with a log
    message (FMI 2.0 state machine: a call not allowed in the current state
    returns fmi2Error).
``getreal-bad-vr``
    fmi2GetReal of a value reference the FMU does not have returns
    fmi2Error, with a log message; fmi2FreeInstance works afterwards (the
    detail also gives what fmi2Terminate returned: after fmi2Error the
    standard allows only fmi2Reset and fmi2FreeInstance, so fmi2Error is
    the expected answer; it is not part of the verdict).
``two-instances``
    two instances in one process, stepped alternately (the second with
    other inputs where the FMU has inputs), give each exactly the results of
    a run on its own.
``reset-rerun``
    fmi2Reset, then the same setup and run again: the same outputs, bit for
    bit.
``terminate-free``
    fmi2Terminate returns fmi2OK, fmi2FreeInstance returns, and the process
    goes on (a new instance runs; garbage collection does not crash).
``wrong-guid``
    fmi2Instantiate with a GUID that is not the modelDescription's returns
    NULL, with a log message.

Our FMUs pass these through the FMI 2.0 guard in front of the pythonfmu
binary (``native/fmi2_guard.c``, built by ``mrcosim.build``): it keeps the
FMI state machine, checks value references against a compiled-in table and
the GUID against the compiled-in one. The unguarded pythonfmu 0.7.0 runtime
(its win64 binary, or any pythonfmu FMU) cannot: a Python exception always
becomes fmi2Fatal and a False from do_step fmi2Discard, and the GUID is never
compared, so ``dostep-before-init`` (fmi2Discard), ``getreal-bad-vr``
(fmi2Fatal) and ``wrong-guid`` (instance created) fail there; a failure on
an unguarded pythonfmu FMU carries that explanation
(``PYTHONFMU_LIMITATION``) and is still a failure.

Inputs for the runs of our FMUs come from their cross-check experiments
(``mrcosim.crosscheck.EXPERIMENTS``), from the first 10 ms point where an
input is not zero (the C host holds the values of 20 ms after it constant);
other FMUs run with the start values of their inputs. The Controller's
default law is the constant 0 A passive one, so its outputs do not depend on
the inputs in these runs (the two-instance detail says so).
"""
from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .. import __version__

NATIVE = Path(__file__).resolve().parents[1] / "native"
HOST_SOURCE = NATIVE / "fmu_host.c"
DEFAULT_TREE = Path(__file__).resolve().parents[3] / "build" / "cross-check"
CHECKS = ("archive-entries", "fmpy-validate", "fmi2-schema", "c-host", "cross-check-tree", "cross-check-reproduce",
          "dostep-before-init", "getreal-bad-vr", "two-instances", "reset-rerun", "terminate-free", "wrong-guid")
ROBUSTNESS = CHECKS[CHECKS.index("dostep-before-init"):]
# Why an unguarded pythonfmu 0.7.0 binary fails these (module docstring); our FMUs have the guard.
PYTHONFMU_LIMITATION = {
    "dostep-before-init": "unguarded pythonfmu 0.7.0 binary: it maps a False from do_step to fmi2Discard and any "
                          "Python exception to fmi2Fatal, so fmi2Error cannot be returned from Python",
    "getreal-bad-vr": "unguarded pythonfmu 0.7.0 binary: it maps any Python exception to fmi2Fatal, so fmi2Error "
                      "cannot be returned from Python",
    "wrong-guid": "unguarded pythonfmu 0.7.0 binary: it does not pass the fmuGUID of fmi2Instantiate to Python "
                  "and does not check it",
}
STATUS_NAMES = {0: "fmi2OK", 1: "fmi2Warning", 2: "fmi2Discard", 3: "fmi2Error", 4: "fmi2Fatal", 5: "fmi2Pending"}
HOST_STOP, HOST_STEP = 0.05, 1e-3   # s
ROBUST_STEPS, ROBUST_STEP = 50, 1e-3


@dataclass
class Check:
    name: str
    ok: bool
    detail: str = ""
    limitation: str | None = None


@dataclass
class FmuReport:
    name: str
    path: str
    checks: list[Check] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks)

    def check(self, name: str) -> Check:
        return next(c for c in self.checks if c.name == name)


@dataclass
class Report:
    fmus: list[FmuReport]
    tree: str

    @property
    def ok(self) -> bool:
        return all(f.ok for f in self.fmus)

    def as_dict(self) -> dict:
        failed = [(f.name, c.name) for f in self.fmus for c in f.checks if not c.ok]
        return {"passed": self.ok, "checks": list(CHECKS), "cross_check_tree": self.tree,
                "failed": [f"{f}:{c}" for f, c in failed],
                "fmus": {f.name: {"path": f.path, "passed": f.ok, "checks": [asdict(c) for c in f.checks]}
                         for f in self.fmus}}


# ------------------------------------------------------------------ shared checks (also used by tests/)

def fmpy_problems(fmu: Path) -> list[str]:
    from fmpy.validation import validate_fmu
    return [str(p) for p in validate_fmu(str(fmu))]


def schema_errors(fmu: Path) -> list[str]:
    """modelDescription.xml against fmpy's FMI 2.0 XSD: the error messages (empty when valid)."""
    import fmpy
    from lxml import etree
    schema = etree.XMLSchema(etree.parse(str(Path(fmpy.__file__).parent / "schema" / "fmi2" /
                                             "fmi2ModelDescription.xsd")))
    with zipfile.ZipFile(fmu) as zf:
        doc = etree.fromstring(zf.read("modelDescription.xml"))
    if schema.validate(doc):
        return []
    return [f"line {e.line}: {e.message}" for e in schema.error_log]


def compile_c_host(out_dir: Path) -> Path:
    """Compile ``native/fmu_host.c`` (FMI headers from fmpy) into ``out_dir``; returns the executable."""
    import fmpy
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise RuntimeError("no C compiler (cc) on this machine: the C host check needs one")
    exe = Path(out_dir) / "fmu_host"
    headers = Path(fmpy.__file__).parent / "c-code"
    done = subprocess.run([cc, "-O1", "-Wall", "-Werror", f"-I{headers}", "-o", str(exe), str(HOST_SOURCE), "-ldl"],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"compiling {HOST_SOURCE} failed: {done.stderr.strip()}")
    return exe


def libpython_env() -> dict:
    """Environment for a non-Python host: LD_LIBRARY_PATH leads to this Python's libpython."""
    env = dict(os.environ)
    libdir = sysconfig.get_config_var("LIBDIR")
    env["LD_LIBRARY_PATH"] = libdir + (":" + env["LD_LIBRARY_PATH"] if env.get("LD_LIBRARY_PATH") else "")
    return env


def python_free_env() -> dict:
    """Environment for a native FMU in a non-Python host: nothing that leads the loader to libpython."""
    env = dict(os.environ)
    libdir = sysconfig.get_config_var("LIBDIR")
    kept = [p for p in env.get("LD_LIBRARY_PATH", "").split(":") if p and p != libdir]
    if kept:
        env["LD_LIBRARY_PATH"] = ":".join(kept)
    else:
        env.pop("LD_LIBRARY_PATH", None)
    return env


def is_native(md) -> bool:
    """A native (C) FMU of ours: it needs no execution tool (the Python flavour says it needs Python)."""
    return md.coSimulation is not None and not md.coSimulation.needsExecutionTool


def with_codes(md, settings: dict) -> dict:
    """``settings`` with every selector named by its Integer code (spec.SELECTOR_TYPE), as an FMU takes it."""
    from ..master.cosim import selector_choices
    from ..spec import selector_code
    choices = selector_choices(md)
    return {k: selector_code(k, choices[k], v) if k in choices and isinstance(v, str) else v
            for k, v in settings.items()}


def _host_argument(var, value) -> str:
    kind = {"Real": "r", "Integer": "i", "String": "s", "Enumeration": "i"}[var.type]
    return f"{kind}:{var.valueReference}={float(value)!r}" if var.type == "Real" else f"{kind}:{var.valueReference}={value}"


def run_c_host(exe: Path, fmu: Path, settings: dict, stop: float, step: float, workdir: Path):
    """Run ``fmu`` in the C host with ``settings`` (name -> value, before initialization).

    Returns (rows, names): rows is a float array (time, outputs...) per communication
    point, names the Real outputs in column order. Raises RuntimeError with the host's
    stderr if it fails.
    """
    import numpy as np
    from fmpy import read_model_description
    md = read_model_description(str(fmu))
    unzipped = Path(workdir) / Path(fmu).stem
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(unzipped)
    variables = {v.name: v for v in md.modelVariables}
    outputs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    ident = md.coSimulation.modelIdentifier
    args = [str(exe), str(unzipped / "binaries" / "linux64" / f"{ident}.so"), (unzipped / "resources").as_uri(),
            ident, md.guid, repr(stop), repr(step)]
    args += [_host_argument(variables[k], v) for k, v in with_codes(md, settings).items()]
    args += [f"o:{v.valueReference}" for v in outputs]
    env = python_free_env() if is_native(md) else libpython_env()
    done = subprocess.run(args, capture_output=True, text=True, env=env, timeout=120)
    if done.returncode != 0:
        raise RuntimeError(f"C host exit code {done.returncode}: {done.stderr.strip()[-500:]}")
    rows = np.array([[float(x) for x in line.split(",")] for line in done.stdout.split()])
    return rows, [v.name for v in outputs]


def c_host_agreement(exe: Path, fmu: Path, settings: dict, workdir: Path, stop: float = HOST_STOP,
                     step: float = HOST_STEP) -> tuple[float, list[str]]:
    """(largest relative difference C host vs fmpy.simulate_fmu over all Real outputs, problems)."""
    import numpy as np
    from fmpy import simulate_fmu
    rows, names = run_c_host(exe, fmu, settings, stop, step, workdir)
    n = round(stop / step) + 1
    problems = []
    if rows.shape != (n, 1 + len(names)):
        return math.inf, [f"C host printed {rows.shape} values, expected {(n, 1 + len(names))}"]
    if not np.all(np.isfinite(rows)):
        problems.append("C host outputs are not finite")
    from fmpy import read_model_description
    reference = simulate_fmu(str(fmu), stop_time=stop, output_interval=step,
                             start_values=with_codes(read_model_description(str(fmu)), settings))
    worst = float(np.max(np.abs(rows[:, 0] - reference["time"]), initial=0.0))
    for i, name in enumerate(names, start=1):
        ref = np.asarray(reference[name], float)
        scale = max(float(np.max(np.abs(ref), initial=0.0)), 1e-300)
        worst = max(worst, float(np.max(np.abs(rows[:, i] - ref), initial=0.0)) / scale)
    return worst, problems


def reference_files(fmus_dir: Path, name: str) -> dict[str, Path]:
    folder = Path(fmus_dir) / name
    return {"ref": folder / f"{name}_ref.csv", "opt": folder / f"{name}_ref.opt", "in": folder / f"{name}_in.csv"}


def _readme(md, name: str) -> str:
    from .. import crosscheck
    exp = crosscheck.EXPERIMENTS.get(name)
    lines = [f"{name} {md.version or __version__} (mrcosim), FMI 2.0 co-simulation, linux64",
             "", md.description or "", "",
             f"Experiment: {exp.description if exp else 'default parameters'}; "
             f"start {exp.start_time if exp else 0} s, stop {exp.stop_time if exp else 1} s, "
             f"step {exp.step_size if exp else 1e-3} s, all parameters at their defaults.",
             f"Files: {name}.fmu, {name}_ref.csv (outputs at every communication point), {name}_ref.opt"
             + (f", {name}_in.csv (inputs)" if exp and exp.inputs else "") + ".",
             "The reference was computed with fmpy.simulate_fmu from the built FMU (mrcosim crosscheck --write);",
             "fmpy applies the inputs at t_k before the step t_k -> t_k+1.",
             f"Generated by: mrcosim {__version__} (generationTool: {md.generationTool}).",
             *(("Native build (C99): the binary needs only the C library and libm, no Python; the sources are",
                "in sources/ (SourceFiles in modelDescription.xml); see docs/exchange.md.") if is_native(md) else
               ("Python build (pythonfmu): the binary runs Python code, so the importing machine needs the same",
                "CPython minor version with libpython findable (LD_LIBRARY_PATH); see docs/exchange.md.")),
             "Selectors (variant, profile, roughness_class, fuzzy.rule_pb_pb) are Integer codes: see the",
             "variable descriptions or documentation/README.md.", ""]
    return "\n".join(lines)


def write_tree_entry(fmu: Path, fmus_dir: Path, root: Path, version: str = __version__) -> tuple[Path, list[str]]:
    """Lay out one FMU of the cross-check tree; returns (model folder, problems such as missing files)."""
    from fmpy import read_model_description
    md = read_model_description(str(fmu))
    name = md.modelName
    model_dir = Path(root) / "fmus" / "2.0" / "cs" / "linux64" / "mrcosim" / version / name
    if model_dir.exists():
        shutil.rmtree(model_dir)
    model_dir.mkdir(parents=True)
    shutil.copyfile(fmu, model_dir / f"{name}.fmu")
    files = reference_files(fmus_dir, name)
    has_inputs = any(v.causality == "input" for v in md.modelVariables)
    problems = []
    for key, src in files.items():
        if src.is_file():
            shutil.copyfile(src, model_dir / src.name)
        elif key != "in" or has_inputs:
            problems.append(f"reference file {src} is missing (mrcosim crosscheck --write)")
    (model_dir / "ReadMe.txt").write_text(_readme(md, name), encoding="utf-8", newline="\n")
    return model_dir, problems


def tree_problems(model_dir: Path) -> list[str]:
    from fmpy.cross_check.validate_vendor_repo import validate_test_fmu
    name = model_dir.name
    required = [f"{name}.fmu", f"{name}_ref.csv", f"{name}_ref.opt", "ReadMe.txt"]
    problems = [f"{f} is missing" for f in required if not (model_dir / f).is_file()]
    return problems + list(validate_test_fmu(str(model_dir)))


def reproduce(model_dir: Path) -> tuple[float, list[str]]:
    """fmpy re-simulates the tree entry: (largest scaled error, problems incl. the band test's)."""
    from fmpy.cross_check import validate_result
    from fmpy.util import read_csv, read_ref_opt_file

    from ..crosscheck import compare, simulate_reference
    name = model_dir.name
    ref_path, opt_path, in_path = (model_dir / f"{name}{s}" for s in ("_ref.csv", "_ref.opt", "_in.csv"))
    if not (ref_path.is_file() and opt_path.is_file()):
        return math.inf, ["no reference result"]
    reference = read_csv(str(ref_path))
    result = simulate_reference(model_dir / f"{name}.fmu", in_path if in_path.is_file() else None, opt_path)
    errors, problems = compare(result, reference)
    opts = read_ref_opt_file(str(opt_path))
    band = validate_result(result=result, reference=reference, t_start=opts["StartTime"], t_stop=opts["StopTime"])
    if band is not None:
        problems.append(f"fmpy cross-check band test: {band}")
    return max(errors.values(), default=0.0), problems


# ------------------------------------------------------------------ robustness (subprocess)

def _inputs_for(name: str, input_names: tuple[str, ...]):
    """Input values as a function of time for the robustness and C host runs."""
    from .. import crosscheck
    exp = crosscheck.EXPERIMENTS.get(name)
    if exp is None or not exp.inputs or set(exp.inputs) != set(input_names):
        return None
    return lambda t: dict(zip(exp.inputs, exp.signal(t, True)))


def _active_time(name: str, signal) -> float:
    """First 10 ms grid point of the cross-check experiment where an input is not zero (s)."""
    from .. import crosscheck
    grid = [k * 0.01 for k in range(int(crosscheck.EXPERIMENTS[name].stop_time / 0.01))]
    return next((t for t in grid if any(v != 0.0 for v in signal(t).values())), 0.0)


def _robustness_main(fmu_path: str, only=None) -> int:
    """Run in a child process: one JSON line per robustness check (all, or those in ``only``) on stdout."""
    import gc
    from ctypes import byref

    from fmpy import extract, read_model_description
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, free)
    from fmpy.logging import addLoggerProxy

    md = read_model_description(fmu_path)
    unzipdir = extract(fmu_path)
    ident = md.coSimulation.modelIdentifier
    log: list[tuple[str, int, str]] = []

    def logger(env, instance, status, category, message):
        log.append((instance.decode("utf-8", "replace") if instance else "", status,
                    message.decode("utf-8", "replace") if message else ""))
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(byref(callbacks))
    inputs = [v for v in md.modelVariables if v.causality == "input" and v.type == "Real"]
    outputs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    signal = _inputs_for(ident, tuple(v.name for v in inputs))
    max_vr = max(v.valueReference for v in md.modelVariables)
    unguarded = _is_unguarded_pythonfmu(unzipdir, ident)
    # inputs taken from the first point of the cross-check experiment where they are not all zero
    offset = _active_time(ident, signal) if signal is not None else 0.0

    def emit(name, ok, detail, limitation=None):
        print(json.dumps({"name": name, "ok": bool(ok), "detail": detail, "limitation": limitation}), flush=True)

    def messages(instance_name, since=0):
        """Messages of one instance logged since log position ``since``, errors first."""
        mine = [(s, m) for who, s, m in log[since:] if who == instance_name]
        mine.sort(key=lambda item: -item[0])
        return [f"[{STATUS_NAMES.get(s, s)}] {m.strip()}" for s, m in mine]

    def status_of(fn):
        try:
            fn()
            return 0
        except FMICallException as exc:
            return exc.status

    def instance(label, guid=md.guid):
        fmu = FMU2Slave(guid=guid, unzipDirectory=unzipdir, modelIdentifier=ident, instanceName=label)
        fmu.instantiate(callbacks=callbacks, loggingOn=True)
        return fmu

    def set_inputs(fmu, t, scale=1.0):
        if signal is None or not inputs:
            return
        values = signal(offset + t)
        fmu.setReal([v.valueReference for v in inputs], [scale * values[v.name] for v in inputs])

    def start(fmu, scale=1.0):
        fmu.setupExperiment(startTime=0.0)
        set_inputs(fmu, 0.0, scale)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()

    def step(fmu, k, scale=1.0):
        t = k * ROBUST_STEP
        set_inputs(fmu, t, scale)
        fmu.doStep(currentCommunicationPoint=t, communicationStepSize=ROBUST_STEP)
        return fmu.getReal([v.valueReference for v in outputs])

    def expect_error(name, call, who):
        """(ok, detail) of a call the standard answers with fmi2Error and a log message."""
        mark = len(log)
        status = status_of(call)
        said = messages(who, mark)
        ok = status == 3 and bool(said)
        return ok, f"returned {STATUS_NAMES.get(status, status)} (standard: fmi2Error); log: " \
                   f"{said[0] if said else 'none'}"

    def emit_expected(name, ok, detail):
        emit(name, ok, detail, None if ok else PYTHONFMU_LIMITATION.get(name) if unguarded else None)

    # doStep before initialization
    def check_dostep_before_init():
        fmu = instance("dostep_early")
        fmu.setupExperiment(startTime=0.0)
        ok, detail = expect_error("dostep-before-init", lambda: fmu.doStep(0.0, ROBUST_STEP), "dostep_early")
        fmu.freeInstance()
        emit_expected("dostep-before-init", ok, detail)

    # getReal with a value reference the FMU does not have
    def check_getreal_bad_vr():
        fmu = instance("bad_vr")
        start(fmu)
        ok, detail = expect_error("getreal-bad-vr", lambda: fmu.getReal([max_vr + 1000]), "bad_vr")
        term = status_of(fmu.terminate)
        fmu.freeInstance()
        gc.collect()
        emit_expected("getreal-bad-vr", ok, f"{detail}; then fmi2Terminate returned {STATUS_NAMES.get(term, term)}"
                                            f" and fmi2FreeInstance returned")

    # two instances in one process: each must give what it gives alone
    def check_two_instances():
        def alone(scale):
            fmu = instance(f"solo_{scale}")
            start(fmu, scale)
            values = [step(fmu, k, scale) for k in range(ROBUST_STEPS)]
            fmu.terminate()
            fmu.freeInstance()
            return values
        solo_a, solo_b = alone(1.0), alone(0.5)
        first, second = instance("first"), instance("second")
        start(first)
        start(second, 0.5)
        run_a, run_b = [], []
        for k in range(ROBUST_STEPS):
            run_a.append(step(first, k))
            run_b.append(step(second, k, 0.5))
        for fmu in (first, second):
            fmu.terminate()
            fmu.freeInstance()
        ok = run_a == solo_a and run_b == solo_b
        has_inputs = signal is not None and bool(inputs)
        emit("two-instances", ok,
             f"{ROBUST_STEPS} alternating steps: each instance {'equals' if ok else 'DIFFERS FROM'} its run alone"
             + (f" (second instance: inputs x 0.5; its outputs {'differ from' if run_b != run_a else 'equal'} the "
                f"first's)" if has_inputs else " (same settings: the FMU has no inputs)"))

    # reset and re-run
    def check_reset_rerun():
        fmu = instance("reset")
        start(fmu)
        run1 = [step(fmu, k) for k in range(ROBUST_STEPS)]
        reset_status = status_of(fmu.reset)
        start(fmu)
        run2 = [step(fmu, k) for k in range(ROBUST_STEPS)]
        fmu.terminate()
        fmu.freeInstance()
        emit("reset-rerun", reset_status == 0 and run1 == run2,
             f"fmi2Reset returned {STATUS_NAMES.get(reset_status, reset_status)}; second run "
             f"{'identical' if run1 == run2 else 'DIFFERENT'} over {ROBUST_STEPS} steps")

    # terminate then freeInstance, then the process goes on
    def check_terminate_free():
        fmu = instance("terminate")
        start(fmu)
        step(fmu, 0)
        term = status_of(fmu.terminate)
        fmu.freeInstance()
        gc.collect()
        again = instance("after_free")
        start(again)
        step(again, 0)
        again.terminate()
        again.freeInstance()
        gc.collect()
        emit("terminate-free", term == 0, f"fmi2Terminate returned {STATUS_NAMES.get(term, term)}; "
                                          "fmi2FreeInstance returned; a new instance ran afterwards")

    # instantiate with a wrong GUID
    def check_wrong_guid():
        wrong = "{00000000-0000-0000-0000-000000000000}"
        mark = len(log)
        try:
            fmu = instance("wrong_guid", wrong)
        except Exception:   # fmpy raises when fmi2Instantiate returns NULL
            said = messages("wrong_guid", mark)
            emit("wrong-guid", bool(said), f"fmi2Instantiate returned NULL; log: {said[0] if said else 'none'}")
        else:
            fmu.freeInstance()
            emit("wrong-guid", False, f"fmi2Instantiate accepted GUID {wrong} (modelDescription: {md.guid})",
                 PYTHONFMU_LIMITATION["wrong-guid"] if unguarded else None)
        gc.collect()
    checks = {"dostep-before-init": check_dostep_before_init, "getreal-bad-vr": check_getreal_bad_vr,
              "two-instances": check_two_instances, "reset-rerun": check_reset_rerun,
              "terminate-free": check_terminate_free, "wrong-guid": check_wrong_guid}
    for name in ROBUSTNESS:
        if only is None or name in only:
            try:
                checks[name]()
            except Exception as exc:   # an FMI call failed where the check needed it to work
                emit(name, False, f"the check could not complete: {type(exc).__name__}: {exc}")
            gc.collect()
    print(json.dumps({"done": True}), flush=True)
    return 0


def _is_unguarded_pythonfmu(unzipdir, ident: str) -> bool:
    """A pythonfmu FMU whose Linux binary is pythonfmu's own (no mrcosim FMI 2.0 guard in front)."""
    from ..build import INNER_SUFFIX
    root = Path(unzipdir)
    return (root / "resources" / "slavemodule.txt").is_file() and \
        not (root / "binaries" / "linux64" / f"{ident}{INNER_SUFFIX}.so").is_file()


def _child(fmu: Path, names, timeout: float):
    """Run robustness checks ``names`` in a child process: (reported checks, finished, why not)."""
    env = dict(os.environ)
    src = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    cmd = [sys.executable, "-m", "mrcosim.exchange.compliance", "--robustness", str(fmu), *names]
    # the child's fmpy.extract() folders go to a scratch folder removed here, also after a crash
    scratch = tempfile.mkdtemp(prefix="mrcosim-validate-")
    env["TMPDIR"] = scratch
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
        stdout, why = done.stdout, f"exit code {done.returncode}: {done.stderr.strip()[-300:] or 'no message'}"
        if done.returncode < 0:
            why = f"killed by signal {-done.returncode} (a crash): {done.stderr.strip()[-300:] or 'no message'}"
    except subprocess.TimeoutExpired as exc:
        stdout = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        why = f"no answer within {timeout} s"
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    reported, finished = {}, False
    for line in stdout.splitlines():
        try:
            item = json.loads(line)
        except json.JSONDecodeError:
            continue
        if item.get("done"):
            finished = True
        elif item.get("name") in ROBUSTNESS:
            reported[item["name"]] = Check(item["name"], item["ok"], item["detail"], item.get("limitation"))
    return reported, finished, why


def robustness(fmu: Path, timeout: float = 300) -> list[Check]:
    """The robustness checks of ``fmu`` (module docstring). All run in one child process; if it
    dies, each check it did not report is run again alone in a child of its own, so that the
    report says which call crashes."""
    reported, finished, why = _child(fmu, [], timeout)
    if not finished:
        for name in ROBUSTNESS:
            if name in reported:
                continue
            alone, ok, why_alone = _child(fmu, [name], timeout)
            reported[name] = alone.get(name) or Check(name, False, f"the check process died: {why_alone}")
            if name in alone and not ok:   # reported, then died while cleaning up
                c = alone[name]
                reported[name] = Check(name, False, f"{c.detail}; then the process died: {why_alone}",
                                       c.limitation)
    return [reported[name] for name in ROBUSTNESS]


# ------------------------------------------------------------------ the suite

def _fmu_name(fmu: Path) -> str:
    from fmpy import read_model_description
    try:
        return read_model_description(str(fmu)).modelName
    except Exception:
        return Path(fmu).stem


def _host_settings(fmu: Path) -> dict:
    from fmpy import read_model_description
    md = read_model_description(str(fmu))
    names = tuple(v.name for v in md.modelVariables if v.causality == "input" and v.type == "Real")
    ident = md.coSimulation.modelIdentifier
    signal = _inputs_for(ident, names)
    return {} if signal is None else signal(_active_time(ident, signal) + 0.02)


def check_fmu(fmu: Path, *, fmus_dir: Path, tree: Path, host: Path | None, workdir: Path) -> FmuReport:
    fmu = Path(fmu)
    from ..archive import ArchiveError, entry_problems
    try:
        unsafe = entry_problems(fmu)
    except ArchiveError as exc:
        unsafe = [str(exc)]
    report = FmuReport(_fmu_name(fmu) if not unsafe else Path(fmu).stem, str(fmu))
    add = report.checks.append
    add(Check("archive-entries", not unsafe, "; ".join(unsafe[:5]) + (f" (and {len(unsafe) - 5} more)"
                                                                     if len(unsafe) > 5 else "")
              or "every entry is a plain relative file or folder"))
    if unsafe:   # nothing may extract it: the other checks are not run
        report.checks += [Check(name, False, "not run: the archive has unsafe entries (archive-entries)")
                          for name in CHECKS[1:]]
        return report

    def guarded(name, fn):
        try:
            fn()
        except Exception as exc:   # a check that cannot run is a failed check, never a dead suite
            add(Check(name, False, f"could not run: {type(exc).__name__}: {exc}"))

    def validate():
        problems = fmpy_problems(fmu)
        add(Check("fmpy-validate", not problems, "; ".join(problems) or "no problems"))
    guarded("fmpy-validate", validate)

    def schema():
        errors = schema_errors(fmu)
        add(Check("fmi2-schema", not errors, "; ".join(errors[:3]) or "valid against fmi2ModelDescription.xsd"))
    guarded("fmi2-schema", schema)

    def c_host():
        if host is None:
            raise RuntimeError("the C host could not be compiled")
        worst, problems = c_host_agreement(host, fmu, _host_settings(fmu), workdir)
        ok = not problems and worst <= 1e-12
        add(Check("c-host", ok, "; ".join(problems) or f"ran {HOST_STOP} s at {HOST_STEP} s; largest relative "
                                                      f"difference to fmpy {worst:.3g} (limit 1e-12)"))
    guarded("c-host", c_host)

    model_dir = None

    def tree_check():
        nonlocal model_dir
        model_dir, missing = write_tree_entry(fmu, fmus_dir, tree)
        problems = missing + tree_problems(model_dir)
        add(Check("cross-check-tree", not problems, "; ".join(problems) or f"{model_dir} passes validate_test_fmu"))
    guarded("cross-check-tree", tree_check)

    def reproduce_check():
        if model_dir is None:
            raise RuntimeError("no cross-check folder")
        worst, problems = reproduce(model_dir)
        add(Check("cross-check-reproduce", not problems,
                  "; ".join(problems) or f"fmpy reproduces the reference; largest scaled error {worst:.3g}"))
    guarded("cross-check-reproduce", reproduce_check)
    report.checks.extend(robustness(fmu))
    return report


def default_fmus(kind: str | None = None) -> list[Path]:
    """Every FMU of the project of ``kind`` (default: mrcosim.build.DEFAULT_KIND) in build/fmus/<kind>,
    built when missing; ``kind="all"``: both kinds."""
    from ..build import DEFAULT_KIND, KINDS, all_specs, build_all, kind_dir
    kinds = KINDS if kind == "all" else (kind or DEFAULT_KIND,)
    paths = []
    for k in kinds:
        folder = kind_dir(k)
        wanted = [folder / f"{n}.fmu" for n in all_specs()]
        missing = [p.stem for p in wanted if not p.is_file()]
        if missing:
            build_all(folder, missing, k)
        paths += wanted
    return paths


def run_suite(fmus=None, *, tree: Path | None = None, fmus_dir: Path | None = None, kind: str | None = None) -> Report:
    from ..build import FMUS_DIR
    paths = [Path(p) for p in fmus] if fmus else default_fmus(kind)
    tree = Path(tree) if tree else DEFAULT_TREE
    with tempfile.TemporaryDirectory(prefix="mrcosim-validate-") as tmp:
        try:
            host = compile_c_host(Path(tmp))
        except RuntimeError:
            host = None
        reports = []
        for path in paths:
            work = Path(tmp) / f"w{len(reports)}"
            work.mkdir()
            reports.append(check_fmu(path, fmus_dir=Path(fmus_dir) if fmus_dir else FMUS_DIR, tree=tree,
                                     host=host, workdir=work))
    return Report(reports, str(tree))


def format_table(report: Report) -> str:
    rows = [("FMU", "check", "result", "detail")]
    for f in report.fmus:
        for c in f.checks:
            detail = " ".join((c.detail + (f" [known limitation: {c.limitation}]" if c.limitation else "")).split())
            rows.append((f.name, c.name, "pass" if c.ok else "FAIL", detail))
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    lines = ["  ".join(r[i].ljust(widths[i]) for i in range(3)) + "  " + r[3] for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths) + "  " + "-" * 6)
    n_fail = sum(not c.ok for f in report.fmus for c in f.checks)
    n_all = sum(len(f.checks) for f in report.fmus)
    lines.append("")
    lines.append(f"{n_all - n_fail} passed, {n_fail} failed ({len(report.fmus)} FMUs x {len(CHECKS)} checks); "
                 f"cross-check tree: {report.tree}")
    return "\n".join(lines)


def cmd_validate(args) -> int:
    from ..errors import UserError
    paths = [Path(p) for p in args.fmus]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise UserError(f"FMU file(s) not found: {', '.join(missing)}")
    report = run_suite(paths or None, tree=Path(args.cross_check_dir) if args.cross_check_dir else None,
                       kind=getattr(args, "kind", None))
    print(format_table(report))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report.as_dict(), indent=2) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")
    return 0 if report.ok else 1


if __name__ == "__main__":   # the robustness child process
    if len(sys.argv) >= 3 and sys.argv[1] == "--robustness":
        sys.exit(_robustness_main(sys.argv[2], set(sys.argv[3:]) or None))
    sys.exit("usage: python -m mrcosim.exchange.compliance --robustness FMU [CHECK ...]")
