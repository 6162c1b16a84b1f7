"""The compiled engine (``experiment.engine = "compiled"``, the default): the master's plan executed in C.

``CoSimulation`` plans the FMI calls of a run once (``cosim.schedule()``); this module hands that plan to
``native/engine/engine.c`` as flat arrays (opcodes, FMU indices, value references, the slots each
setReal value comes from and its linear transformation), with the FMUs' own fmi2GetReal, fmi2SetReal
and fmi2DoStep function pointers from fmpy, the recorder's reads and preallocated float64 arrays, and
the plausibility bounds; C then runs whole stretches of macro steps (propagate, observe, step) with no
Python per step. Everything else is the Python master's: instantiation and initialization
(``CoSimulation.initialize``), the transfer couplings' initialization passes, the error messages
(built here from what C reports: the failing call, its status, the FMU's log since the call), so the
results are the same bits and the same errors (tests/test_cengine.py, over every goldens file).

Ctrl-C: C returns after about 10 ms of stepping (the stretch is resized from the measured speed), and
the caller's ``progress`` sees the stop request there (``run.interruptible``): the run stops at that
communication point.

The library. Built from ``native/engine/engine.c`` with the native FMUs' toolchain
(``native.toolchain.compile_shared``, zig cc for this platform, -ffp-contract=off) at ``mrcosim build``
(``build_engine``: into the package tree, ``native/engine/build/``) or, where that was not done, on the
first run into a private per-user cache (``$XDG_CACHE_HOME/mrcosim/engine`` or ``~/.cache/...``, mode
0700, owned by the user, not a symlink; refused otherwise). Its file name carries a hash of the source,
the flags and the platform, and a ``.sha256`` file beside it the digest of its bytes: the bytes are read
once, checked against that digest and loaded from that checked copy (a memfd on Linux), so a library
replaced or truncated after it was built is never loaded. Where it cannot be built or loaded, one line
says why (once per process) and the run goes through the Python master.
"""
from __future__ import annotations

import hashlib
import os
import stat
import sys
import tempfile
import time as _time
from ctypes import CDLL, Structure, byref, c_double, c_int, c_int32, c_int64, c_void_p, cast, sizeof
from pathlib import Path

import numpy as np

from .clock import CLOCKS
from .cosim import CoSimulation, CoSimulationError, Recorder, _failure

ENGINE_DIR = Path(__file__).resolve().parents[1] / "native" / "engine"
SOURCE = ENGINE_DIR / "engine.c"
PACKAGE_BUILD = ENGINE_DIR / "build"
ENGINE = "compiled"
STRETCH_SECONDS = 0.01   # C returns to Python about this often (Ctrl-C, progress)


class EngineUnavailable(RuntimeError):
    """The compiled engine cannot be built or loaded here (the message is one line)."""


# ---------------------------------------------------------------- the library

def _platform() -> str:
    import platform
    machine = platform.machine().lower()
    if sys.platform.startswith("linux") and machine in ("x86_64", "amd64"):
        return "linux64"
    if sys.platform == "win32" and machine in ("x86_64", "amd64"):
        return "win64"
    if sys.platform == "darwin":
        return "darwin64"
    return "host"


def library_name(platform: str | None = None) -> str:
    """The library's file name: a hash of what it is built from (source, flags, platform)."""
    from ..native.toolchain import COMMON_FLAGS, SUFFIX
    platform = platform or _platform()
    key = hashlib.sha256(SOURCE.read_bytes() + repr((COMMON_FLAGS, platform)).encode()).hexdigest()[:16]
    return f"mrcengine-{key}{SUFFIX[platform]}"


def private_cache() -> Path:
    """The per-user cache folder, created 0700; EngineUnavailable if it is not private to this user."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    folder = base / "mrcosim" / "engine"
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    info = os.lstat(folder)
    if stat.S_ISLNK(info.st_mode) or not stat.S_ISDIR(info.st_mode):
        raise EngineUnavailable(f"engine cache {folder} is not a folder (a symlink?); not used")
    if hasattr(os, "getuid") and info.st_uid != os.getuid():
        raise EngineUnavailable(f"engine cache {folder} belongs to uid {info.st_uid}, not to this user; not used")
    if info.st_mode & 0o077:
        os.chmod(folder, 0o700)   # ours: make it private before anything is written or read there
    return folder


def build_engine(folder: Path | None = None) -> Path:
    """Compile the engine into ``folder`` (default: the package tree), with its digest beside it."""
    from ..native.toolchain import compile_shared
    folder = Path(folder) if folder is not None else PACKAGE_BUILD
    folder.mkdir(parents=True, exist_ok=True)
    platform = _platform()
    name = library_name(platform)
    with tempfile.TemporaryDirectory(prefix="mrcosim-engine-", dir=folder) as tmp:
        built = compile_shared([SOURCE], Path(tmp) / name, platform)
        digest = hashlib.sha256(built.read_bytes()).hexdigest()
        note = Path(tmp) / (name + ".sha256")
        note.write_text(digest + "\n", encoding="ascii")
        built.replace(folder / name)            # the library first: a digest never names a missing file
        note.replace(folder / (name + ".sha256"))
    for old in folder.glob("mrcengine-*"):      # builds of earlier sources: never loaded again
        if not old.name.startswith(name):
            old.unlink(missing_ok=True)
    return folder / name


def _verified_bytes(path: Path) -> bytes | None:
    """The library's bytes if they match the digest written when it was built; None if either is missing."""
    note = path.with_name(path.name + ".sha256")
    try:
        data = path.read_bytes()
        want = note.read_text(encoding="ascii").strip()
    except FileNotFoundError:
        return None
    if hashlib.sha256(data).hexdigest() != want:
        raise EngineUnavailable(f"{path} does not match its digest {note.name}; not loaded "
                                f"(rebuild it with `mrcosim build`)")
    return data


def _load_bytes(data: bytes, path: Path) -> CDLL:
    """Load exactly the checked bytes: from a memfd where there is one, else from the checked file."""
    if hasattr(os, "memfd_create") and Path("/proc/self/fd").is_dir():
        fd = os.memfd_create("mrcengine")
        try:
            os.write(fd, data)
            return CDLL(f"/proc/self/fd/{fd}")
        finally:
            os.close(fd)   # the mapping outlives the descriptor
    return CDLL(str(path))


_LIBRARY: list = []   # [CDLL] once loaded, [EngineUnavailable] once it failed: decided once per process


def library() -> CDLL:
    """The engine's library, built on first use where no build of this source exists; EngineUnavailable."""
    if _LIBRARY:
        if isinstance(_LIBRARY[0], EngineUnavailable):
            raise _LIBRARY[0]
        return _LIBRARY[0]
    try:
        lib = _find_or_build()
        if lib.mrc_engine_abi() != 1000 * sizeof(_Plan) + sizeof(_State):
            raise EngineUnavailable("the engine library's structures do not match this mrcosim; rebuild it")
        lib.mrc_engine_run.restype = c_int
        lib.mrc_engine_run.argtypes = (c_void_p, c_void_p, c_int64, c_int32)
    except EngineUnavailable as exc:
        _LIBRARY.append(exc)
        raise
    except Exception as exc:  # a compiler error, an unloadable file: one line, then the Python master
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        _LIBRARY.append(EngineUnavailable(f"cannot build or load the compiled engine: {first}"))
        raise _LIBRARY[0] from None
    _LIBRARY.append(lib)
    return lib


def _find_or_build() -> CDLL:
    name = library_name()
    packaged = PACKAGE_BUILD / name
    data = _verified_bytes(packaged)
    if data is not None:
        return _load_bytes(data, packaged)
    cached = private_cache() / name
    data = _verified_bytes(cached)
    if data is None:
        build_engine(cached.parent)
        data = _verified_bytes(cached)
    return _load_bytes(data, cached)


def available() -> str | None:
    """None if the compiled engine loads here, else the one-line reason."""
    try:
        library()
    except EngineUnavailable as exc:
        return str(exc)
    return None


# ---------------------------------------------------------------- the flat plan (engine.c, MrcPlan)

_P, _I32, _I64, _D = c_void_p, c_int32, c_int64, c_double


class _Plan(Structure):
    _fields_ = [("n_fmus", _I32), ("instance", _P), ("get_real", _P), ("set_real", _P), ("do_step", _P),
                ("log_count", _P),
                ("n_phases", _I32), ("seg", _P), ("op_kind", _P), ("op_fmu", _P), ("op_n", _P), ("op_vr", _P),
                ("op_val", _P), ("op_dt", _P), ("vr", _P), ("slot", _P), ("put", _P), ("fill_src", _P),
                ("fill_tr", _P), ("fill_factor", _P), ("fill_offset", _P),
                ("clock", _I32), ("t0", _D), ("h", _D), ("stop", _D), ("t0_ns", _I64), ("h_ns", _I64),
                ("every", _I64), ("n_obs", _I32), ("n_recorded", _I32), ("n_rec_ops", _I32),
                ("obs_fmu", _P), ("obs_n", _P), ("obs_vr", _P), ("obs_val", _P), ("obs_every", _P), ("obs_vrs", _P),
                ("sample", _P),
                ("n_bounds", _I32), ("bound_at", _P), ("bound_after", _P), ("bound_limit", _P), ("check", _I32),
                ("capacity", _I64), ("rec_time", _P), ("rec_data", _P)]


class _State(Structure):
    _fields_ = [("steps_done", _I64), ("propagated_at", _I64), ("count", _I64), ("outcome", _I32),
                ("where", _I32), ("index", _I32), ("status", _I32), ("mark", _I64), ("value", _D),
                ("time", _D)]


_OK, _FMI_STATUS, _NON_FINITE, _DIVERGED, _FULL = range(5)
_AT_PLAN, _AT_RECORD, _AT_CHECK = range(3)
_KIND = {"getReal": 0, "setReal": 1, "doStep": 2}


class _Flat:
    """The arrays of one run's plan (kept alive here while C holds their addresses)."""

    def __init__(self, cosim: CoSimulation, recorder):
        slaves = list(cosim.slaves.values())
        self.slaves = slaves
        index = {id(s): i for i, s in enumerate(slaves)}
        # fmpy's FMU2Slave: the Slave's own, or the one behind a small FMU interface (its ``handle``)
        fmus = [getattr(s.fmu, "handle", s.fmu) for s in slaves]
        self.instance = np.array([f.component or 0 for f in fmus], dtype=np.uintp)
        self.fns = {name: np.array([cast(f._functions[name], c_void_p).value for f in fmus], dtype=np.uintp)
                    for name in ("fmi2GetReal", "fmi2SetReal", "fmi2DoStep")}
        self.log_count = np.array([s.logged for s in slaves], dtype=np.int64)

        self.calls, seg, kind, fmu, count, vr_at, val_at, dt = [], [], [], [], [], [], [], []
        vrs, n_slots, fill_src, fill_tr, factor, offset = [], 0, [], [], [], []
        slot_of: dict[int, int] = {}
        for phase in cosim.schedule().phases:
            for segment in phase:
                seg.append(len(self.calls))
                for call in segment:
                    self.calls.append(call)
                    kind.append(_KIND[call.kind])
                    fmu.append(index[id(call.slave)])
                    vr_at.append(len(vrs))
                    dt.append(cosim.step_size * call.multiple if call.kind == "doStep" else 0.0)
                    if call.kind == "getReal":
                        count.append(len(call.slots))
                        val_at.append(n_slots)
                        for s in call.slots:
                            slot_of[id(s)] = n_slots
                            n_slots += 1
                            vrs.append(s.vr)
                    elif call.kind == "setReal":
                        count.append(len(call.inputs))
                        val_at.append(len(fill_src))
                        for vr, _, s, tr in call.inputs:
                            vrs.append(vr)
                            fill_src.append(slot_of[id(s)])
                            fill_tr.append(tr is not None)
                            factor.append(tr[0] if tr is not None else 1.0)
                            offset.append(tr[1] if tr is not None else 0.0)
                    else:
                        count.append(call.multiple)
                        val_at.append(0)
        seg.append(len(self.calls))
        self.n_phases = len(cosim.schedule().phases)
        i32 = lambda xs: np.array(xs or [0], dtype=np.int32)
        f64 = lambda xs: np.array(xs or [0.0], dtype=np.float64)
        self.seg, self.op_kind, self.op_fmu, self.op_n = i32(seg), i32(kind), i32(fmu), i32(count)
        self.op_vr, self.op_val, self.op_dt = i32(vr_at), i32(val_at), f64(dt)
        self.vr = np.array(vrs or [0], dtype=np.uint32)
        self.slot = np.zeros(max(1, n_slots))
        self.put = np.zeros(max(1, len(fill_src)))
        self.fill_src, self.fill_tr = i32(fill_src), i32([int(t) for t in fill_tr])
        self.fill_factor, self.fill_offset = f64(factor), f64(offset)
        self._observers(cosim, recorder, index)

    def _observers(self, cosim: CoSimulation, recorder, index: dict):
        checked = getattr(recorder, "recorder", None)   # a PlausibleRecorder wraps the run's Recorder
        rec = checked if checked is not None else recorder
        self.recorder = rec
        self.obs_slaves, o_fmu, o_n, o_vr, o_val, o_vrs, o_every = [], [], [], [], [], [], []
        at = 0

        def read(comp: str, names: list[str], every: int = 1):
            nonlocal at
            slave = cosim.slaves[comp]
            self.obs_slaves.append(slave)
            o_every.append(every)
            o_fmu.append(index[id(slave)])
            o_n.append(len(names))
            o_vr.append(len(o_vrs))
            o_val.append(at)
            o_vrs.extend(slave.variable(n, "recorder").valueReference for n in names)
            at += len(names)
        for comp, names in rec._groups:
            read(comp, names, cosim.observed_every(comp))   # Recorder.start's rule
        self.n_recorded, self.n_rec_ops = at, len(o_fmu)
        self.bounds, b_at, b_after = [], [], []
        if checked is not None:
            for j, b in recorder._from_row:
                self.bounds.append(b)
                b_at.append(j)
                b_after.append(-1)
            for comp, names, bs in recorder._to_read:
                start = at
                read(comp, names)
                for k, b in enumerate(bs):
                    self.bounds.append(b)
                    b_at.append(start + k)
                    b_after.append(len(o_fmu) - 1)
        self.check = checked is not None
        i32 = lambda xs: np.array(xs or [0], dtype=np.int32)
        self.obs_fmu, self.obs_n, self.obs_vr, self.obs_val = i32(o_fmu), i32(o_n), i32(o_vr), i32(o_val)
        self.obs_every = i32(o_every)
        self.obs_vrs = np.array(o_vrs or [0], dtype=np.uint32)
        self.sample = np.zeros(max(1, at))
        self.bound_at, self.bound_after = i32(b_at), i32(b_after)
        self.bound_limit = np.array([b.limit for b in self.bounds] or [0.0])

    def plan(self, cosim: CoSimulation) -> _Plan:
        a = lambda x: x.ctypes.data
        rec = self.recorder
        clock = cosim.clock
        return _Plan(
            n_fmus=len(self.slaves), instance=a(self.instance), get_real=a(self.fns["fmi2GetReal"]),
            set_real=a(self.fns["fmi2SetReal"]), do_step=a(self.fns["fmi2DoStep"]), log_count=a(self.log_count),
            n_phases=self.n_phases, seg=a(self.seg), op_kind=a(self.op_kind), op_fmu=a(self.op_fmu),
            op_n=a(self.op_n), op_vr=a(self.op_vr), op_val=a(self.op_val), op_dt=a(self.op_dt), vr=a(self.vr),
            slot=a(self.slot), put=a(self.put), fill_src=a(self.fill_src), fill_tr=a(self.fill_tr),
            fill_factor=a(self.fill_factor), fill_offset=a(self.fill_offset),
            clock=CLOCKS.index(clock.kind), t0=clock.t0, h=clock.h, stop=clock.stop, t0_ns=clock.t0_ns,
            h_ns=clock.h_ns,
            every=rec.every, n_obs=len(self.obs_slaves), n_recorded=self.n_recorded, n_rec_ops=self.n_rec_ops,
            obs_fmu=a(self.obs_fmu), obs_n=a(self.obs_n), obs_vr=a(self.obs_vr), obs_val=a(self.obs_val),
            obs_every=a(self.obs_every),
            obs_vrs=a(self.obs_vrs), sample=a(self.sample),
            n_bounds=len(self.bounds), bound_at=a(self.bound_at), bound_after=a(self.bound_after),
            bound_limit=a(self.bound_limit), check=int(self.check),
            capacity=len(rec._time), rec_time=a(rec._time), rec_data=a(rec._data))


# ---------------------------------------------------------------- the run

_SAID: list[str] = []


def _say_once(text: str) -> None:
    if text not in _SAID:
        _SAID.append(text)
        print(f"mrcosim: {text}; running the Python master instead", file=sys.stderr)


def run_compiled(cosim: CoSimulation, recorder, n_steps: int, progress=None, timing: dict | None = None) -> bool:
    """``cosim.run_loop`` in C: initialize, step n_steps macro steps while recording, terminate (always).

    False, after one line on stderr, if the engine is unavailable here: the caller runs the Python master.
    ``timing`` (tools/bench.py): gets ``init_time`` (initialize) and ``wall_time`` (the stepping), s."""
    if not isinstance(getattr(recorder, "recorder", recorder), Recorder):
        return False   # an observer C does not know: the Python loop observes it
    newer = sorted({s.name for s in cosim.slaves.values() if getattr(s.md, "fmiVersion", "2.0") != "2.0"})
    if newer:
        _say_once(f"the compiled engine steps FMI 2.0 FMUs only ({', '.join(newer)}: FMI 3.0)")
        return False
    try:
        lib = library()
    except EngineUnavailable as exc:
        _say_once(str(exc))
        return False
    recorder.bind(cosim)
    began = _time.perf_counter()
    cosim.initialize()
    if timing is not None:
        timing["init_time"] = _time.perf_counter() - began
    counting = []
    try:
        rec = getattr(recorder, "recorder", recorder)
        rec.start(cosim, n_steps)
        flat = _Flat(cosim, recorder)
        for i, slave in enumerate(flat.slaves):   # the log count C reads before each call (messages_since)
            counting.append(slave)
            slave.record_message = _counting(slave, slave.record_message, flat.log_count, i)
        plan = flat.plan(cosim)
        state = _State(steps_done=cosim.steps_done, propagated_at=-1, count=0, time=cosim._clock(cosim.steps_done))
        done, stretch = 0, 16
        stepping = _time.perf_counter()
        while done < n_steps:
            n = min(stretch, n_steps - done)
            began = _time.perf_counter()
            outcome = lib.mrc_engine_run(byref(plan), byref(state), n, 0)
            _sync(cosim, rec, state)
            if outcome:
                raise _error(cosim, flat, state)
            done += n
            if progress is not None:
                progress(n)
            spent = _time.perf_counter() - began
            stretch = max(1, min(1 << 20, int(n * STRETCH_SECONDS / spent) if spent > 0 else 2 * n))
        outcome = lib.mrc_engine_run(byref(plan), byref(state), 0, 1)
        _sync(cosim, rec, state)
        if timing is not None:
            timing["wall_time"] = _time.perf_counter() - stepping
        if outcome:
            raise _error(cosim, flat, state)
    finally:
        for slave in counting:
            del slave.record_message   # back to the class's method
        cosim.terminate()
    return True


def _counting(slave, record, counts: np.ndarray, i: int):
    def record_message(status, message):
        record(status, message)
        counts[i] = slave.logged
    return record_message


def _sync(cosim: CoSimulation, rec, state: _State) -> None:
    cosim.steps_done = state.steps_done
    cosim.time = cosim._clock(state.steps_done)
    cosim._propagated_at = state.propagated_at
    rec.count = state.count


def _error(cosim: CoSimulation, flat: _Flat, state: _State) -> CoSimulationError:
    """The Python master's error for what C reports (same class, same message)."""
    if state.outcome == _FMI_STATUS:
        if state.where == _AT_PLAN:
            call = flat.calls[state.index]
            return _failure(call.slave, call.kind, state.status, cosim.time, state.mark)
        return _failure(flat.obs_slaves[state.index], "getReal", state.status, cosim.time, state.mark)
    if state.outcome == _NON_FINITE:
        return cosim._non_finite(flat.calls[state.index], state.status, state.value)
    if state.outcome == _DIVERGED:
        from .plausibility import _check
        try:
            _check(flat.bounds[state.index], state.value, cosim.time)
        except CoSimulationError as exc:
            return exc
    return CoSimulationError(f"compiled engine: unexpected outcome {state.outcome} at t = {cosim.time:.9g} s")


def main() -> int:
    """``python -m mrcosim.master.cengine``: build the engine into the package tree (as ``mrcosim build``)."""
    print(build_engine())
    return 0


if __name__ == "__main__":
    sys.exit(main())
