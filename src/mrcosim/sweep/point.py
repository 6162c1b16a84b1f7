"""One point of a study: a pure function of (resolved scenario, files) -> KPIs, status, wall time.

``run_point(task, bundle)`` is what every engine runs, in this process, in a
LocalCluster worker or on a remote ``dask worker``: it depends on nothing but
its arguments (no shared filesystem). The ``Bundle`` carries the bytes of the
FMUs and of the system structure, checked against the bundle's digest. Called
on its own, a point writes them into a fresh private folder that goes when the
point ends (``materialized``); inside an engine (``reuse_worker_folders``: the
in-process engine, the ``cluster.BundleFolders`` plugin on workers) each worker
process writes and extracts them once into a private folder of its own that
only it reuses and that goes with the engine (``worker_folder``). Either way
there is no cache another local user could plant a same-size FMU in, and
nothing is left in the temp dir. The ``PointTask``
carries the scenario of the point already resolved on the client (parameter
sets expanded into values, one case, at most one road seed), so the worker
never reads a scenario file or ``models/``.

Known limit: a Road ``csv.file`` profile names a file on the client; it does
not travel with the bundle (the FMUs' own resources do).
"""
from __future__ import annotations

import atexit
import contextlib
import dataclasses
import hashlib
import json
import math
import os
import shutil
import socket
import stat
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

STATUS_OK = "ok"
STATUS_FAILED = "failed"     # the simulation itself failed (FMU error, divergence, bad value): kept, not retried
STATUS_LOST = "lost"         # the engine could not run it (worker died more often than the retries allow)


class BundleError(ValueError):
    """A bundle whose bytes are not the ones its digest names (changed in transit or in memory)."""


def _digest(files) -> str:
    h = hashlib.sha256()
    for name, data in files:
        h.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
    return h.hexdigest()


@dataclass(frozen=True)
class Bundle:
    """The files a point needs on a worker, by content: {file name: bytes} (FMUs and the SSD)."""
    files: tuple[tuple[str, bytes], ...]
    digest: str

    @classmethod
    def from_paths(cls, paths) -> "Bundle":
        files = tuple(sorted((Path(p).name, Path(p).read_bytes()) for p in paths))
        return cls(files, _digest(files))

    def file_digests(self) -> dict[str, str]:
        return {name: hashlib.sha256(data).hexdigest() for name, data in self.files}

    def verify(self) -> None:
        """BundleError unless the bytes hash to the digest (and every name is a plain file name)."""
        for name, _ in self.files:
            if not isinstance(name, str) or name in ("", ".", "..") or "/" in name or "\\" in name \
                    or name.startswith("."):
                raise BundleError(f"bundle {self.digest[:12]}: file name {name!r} is not a plain file name")
        if _digest(self.files) != self.digest:
            raise BundleError(f"bundle {self.digest[:12]}: its files do not match its digest")


@contextlib.contextmanager
def materialized(bundle: Bundle):
    """The bundle's files, verified, in a fresh private folder (``mkdtemp``: 0700, a name nobody can plant
    beforehand) that is removed on leaving: no cache anybody else could fill, nothing left behind.

    That costs a few milliseconds per point (docs/sweeps.md, "The engine"); a folder shared between
    points or users would mean trusting whatever is in it."""
    bundle.verify()
    folder = Path(tempfile.mkdtemp(prefix="mrcosim-bundle-"))
    try:
        for name, data in bundle.files:
            fd = os.open(folder / name, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)
            with os.fdopen(fd, "wb") as f:
                f.write(data)
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


@dataclass
class _WorkerFolder:
    """What one process prepared for one bundle: its private folder (and the identity it had when made) and
    the (component, FMU, values, times) whose range check passed there."""
    folder: Path
    fd: int   # the folder held open: its inode cannot be freed and given to a folder planted at its path
    checked: set = dataclasses.field(default_factory=set)


_WORKER_FOLDERS: dict[tuple[int, int, str], _WorkerFolder] = {}
"""(process id, thread, bundle digest) -> the folder this thread wrote that bundle into: in this process's
memory only, so a forked child (another pid) never takes its parent's, nothing on disk is ever looked up,
and two threads of one worker never load one extracted library at the same time."""
_REUSING: dict[int, int] = {}
"""process id -> how many engines (or worker plugins) asked this process to reuse bundle folders; without
one, every point writes its bundle into a fresh folder and removes it (``materialized``)."""


def reuse_worker_folders() -> None:
    """From now on points of this process reuse one folder per bundle (``worker_folder``), until as many
    ``release_worker_folders`` calls have come."""
    _REUSING[os.getpid()] = _REUSING.get(os.getpid(), 0) + 1
    from ..master import unpacked
    unpacked.hold()   # and its FMUs' extractions across points (master/unpacked.py)


def _write_new(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _still_ours(entry: _WorkerFolder) -> bool:
    """The folder is still the directory this process made (same inode, a directory, not a link, 0700)."""
    try:
        st, held = os.lstat(entry.folder), os.fstat(entry.fd)
    except OSError:
        return False
    return (st.st_dev, st.st_ino) == (held.st_dev, held.st_ino) and stat.S_ISDIR(st.st_mode) and stat.S_IMODE(st.st_mode) == 0o700


def worker_folder(bundle: Bundle) -> _WorkerFolder:
    """The bundle's files in a private folder of this process, written (and extracted) once per process and
    bundle, not once per point: ``mkdtemp`` (0700, a name nobody can plant beforehand; ``archive.scratch_dir``)
    made by this process,
    every file written with O_EXCL|O_NOFOLLOW and read back against its full SHA-256; each FMU is also
    extracted once beside it (``fmus/``; ``files/`` keeps the archives). Reused only by this process (the
    key holds its pid) and only while the folder is the directory it made; removed by
    ``release_worker_folders`` (the engine's close, and at exit). Nothing found on disk is trusted: a folder
    that is not the one made here is dropped and made again."""
    key = (os.getpid(), threading.get_ident(), bundle.digest)
    entry = _WORKER_FOLDERS.get(key)
    if entry is not None and _still_ours(entry):
        return entry
    if entry is not None:
        _drop(key)
    bundle.verify()
    from ..archive import scratch_dir
    folder = scratch_dir("mrcosim-worker-")   # mkdtemp naming its owner: a kill -9'd worker's goes at a later start
    entry = None
    try:
        entry = _WorkerFolder(folder, os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0)))
        from ..archive import extract
        files, fmus = folder / "files", folder / "fmus"
        files.mkdir(mode=0o700)
        fmus.mkdir(mode=0o700)
        digests = bundle.file_digests()
        for name, data in bundle.files:
            _write_new(files / name, data)
            if hashlib.sha256((files / name).read_bytes()).hexdigest() != digests[name]:
                raise BundleError(f"bundle {bundle.digest[:12]}: {name} read back differs from what was written")
            if name.endswith(".fmu"):
                extract(files / name, fmus / name)   # entries checked first (mrcosim.archive)
            else:
                _write_new(fmus / name, data)
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        if entry is not None:
            os.close(entry.fd)
        raise
    if not _WORKER_FOLDERS:
        atexit.register(release_worker_folders, True)
    _WORKER_FOLDERS[key] = entry
    return entry


def _drop(key) -> None:
    entry = _WORKER_FOLDERS.pop(key, None)
    if entry is None:
        return
    if _still_ours(entry):   # never remove what is not the folder made here
        shutil.rmtree(entry.folder, ignore_errors=True)
    os.close(entry.fd)


def release_worker_folders(final: bool = False) -> int:
    """One ``reuse_worker_folders`` less; when none is left (or ``final``: at exit), remove every bundle folder
    this process made (``worker_folder``). The number removed."""
    pid = os.getpid()
    from ..master import unpacked
    for _ in range(_REUSING.get(pid, 0) if final else min(_REUSING.get(pid, 0), 1)):
        unpacked.release()
    left = 0 if final else max(_REUSING.get(pid, 0) - 1, 0)
    if left:
        _REUSING[pid] = left
        return 0
    _REUSING.pop(pid, None)
    mine = [key for key in _WORKER_FOLDERS if key[0] == pid]
    for key in mine:
        _drop(key)
    return len(mine)


def _extracted_fits(task: "PointTask", folder: Path) -> bool:
    """The extracted FMUs serve the point when the master engine runs it and no two components share an FMU
    file (each instance then loads its own library, as when every instance is extracted on its own); otherwise
    the archives are used and each instance extracted as ``run`` always does."""
    if getattr(task.scenario.experiment, "engine", "master") != "master":
        return False
    from ..master.ssp import SystemStructureError, read_ssd
    try:
        names = [c.fmu_name for c in read_ssd(folder / "files" / task.system_file).components]
    except (SystemStructureError, OSError):
        return False   # the run itself then reports the system's problem
    return len(names) == len(set(names))


@dataclass(frozen=True)
class PointTask:
    """A resolved point: the scenario reduced to one case and one seed, and what to return."""
    key: str                 # content hash of the resolved point (see point_key)
    scenario: object         # master.scenario.Scenario with one case and seeds (seed,) or None
    system_file: str         # name of the SSD inside the bundle
    series: bool = False     # return the recorded time series too


def point_key(scenario, bundle: Bundle, system_file: str) -> str:
    """Hash of everything that decides a point's results: resolved parameters, experiment, record, files."""
    case = scenario.cases[0]
    params = {comp: {var: [v.value if not isinstance(v.value, tuple) else list(v.value), v.unit]
                     for var, v in sorted(values.items())}
              for comp, values in sorted(case.parameters.items())}
    exp = dataclasses.asdict(scenario.experiment)
    exp["seeds"] = list(exp["seeds"]) if exp["seeds"] is not None else None
    doc = {"case": case.name, "parameters": params, "experiment": exp, "record": list(scenario.record),
           "system": system_file, "files": bundle.file_digests()}
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def run_point(task: PointTask, bundle: Bundle) -> dict:
    """Run one point; never raises for a failure of the point itself (it is the result's status).

    A point that fails fails the same way every time (the run is deterministic), so any exception
    of the run is a failed point, never something to retry; only a lost worker makes Dask run a
    point again (engine.py). The result is plain data (str, float, bool, lists and dicts of those),
    checked on arrival by ``check_result``."""
    from ..master.cosim import ConfigurationError
    from ..master.run import run
    from ..master.scenario import ScenarioError
    start, cpu = time.perf_counter(), time.process_time()
    out = {"key": task.key, "bundle": bundle.digest, "kpis": {}, "status": STATUS_FAILED, "error": "",
           "wall_time": 0.0, "worker": f"{socket.gethostname()}:{os.getpid()}"}   # where it ran: not a result
    try:
        if _REUSING.get(os.getpid()):
            prepared = worker_folder(bundle)
            folder = prepared.folder / ("fmus" if _extracted_fits(task, prepared.folder) else "files")
            result = run(dataclasses.replace(task.scenario, system_path=folder / task.system_file), fmu_dir=folder,
                         checked=prepared.checked)
        else:
            with materialized(bundle) as folder:
                result = run(dataclasses.replace(task.scenario, system_path=folder / task.system_file),
                             fmu_dir=folder)
    except (ConfigurationError, ScenarioError, BundleError) as exc:
        out["error"] = _one_line(exc)
    except Exception as exc:   # noqa: BLE001 - a bug or an unforeseen input: the point's failure, one line
        out["error"] = error_line(exc)
    else:
        r = result.runs[0]
        out["kpis"] = {k: float(v) for k, v in r.kpis.items()}
        out["complete"], out["run_error"] = bool(r.complete), r.error
        out["kpi_errors"] = dict(r.kpi_errors)
        bad = sorted(k for k, v in r.kpis.items() if not math.isfinite(v))
        if not r.complete:
            out["error"] = _one_line(r.error)
        elif bad:
            out["error"] = f"non-finite KPI(s) {', '.join(bad)}"
        elif not r.kpis and "Vehicle" in result.order:
            out["error"] = "no KPIs (the run recorded too little after the warm-up)"
        else:
            out["status"] = STATUS_OK
        if task.series:
            out["columns"] = {k: list(map(float, v)) for k, v in r.columns.items()}
        out["run"] = {"order": list(result.order), "loop_breaks": list(result.loop_breaks),
                      "warnings": list(result.warnings)}
    out["wall_time"] = time.perf_counter() - start
    out["cpu_time"] = time.process_time() - cpu   # this process's CPU: what the point cost, whatever the load
    return out


MAX_ERROR = 2000   # characters of a worker's error line kept in the table


def check_result(task: PointTask, bundle: Bundle, result, kpis: tuple[str, ...]) -> dict:
    """A worker's result as plain data, or the point failed with a one-line reason: what comes back from a
    worker is not trusted. It must be a dict naming this point (``key``) and this bundle (``bundle``), with
    a known status; an ok result carries exactly the KPIs ``kpis`` (the quarter car's, or none for a
    system without a Vehicle), each a finite float."""
    def failed(reason: str) -> dict:
        return {"key": task.key, "kpis": {}, "status": STATUS_FAILED, "wall_time": 0.0,
                "error": f"rejected the worker's result: {reason}"}
    if not isinstance(result, dict):
        return failed(f"a {type(result).__name__}, not a result")
    if result.get("key") != task.key:
        return failed(f"it names point {_short(result.get('key'))}, not {task.key}")
    if result.get("bundle") != bundle.digest:
        return failed(f"it was computed from bundle {_short(result.get('bundle'))}, not {bundle.digest[:12]}")
    status = result.get("status")
    if status not in (STATUS_OK, STATUS_FAILED):
        return failed(f"unknown status {_short(status)}")
    got = result.get("kpis")
    if not isinstance(got, dict) or not all(isinstance(k, str) for k in got):
        return failed("its KPIs are not a table of names and numbers")
    values = {k: v for k, v in got.items() if isinstance(v, float) and math.isfinite(v)}
    if status == STATUS_OK:
        missing, extra = sorted(set(kpis) - set(got)), sorted(set(got) - set(kpis))
        bad = sorted(k for k in set(got) & set(kpis) if k not in values)
        if missing or extra or bad:
            return failed("; ".join(part for part in (
                missing and f"KPI(s) missing: {', '.join(missing)}",
                extra and f"unknown KPI(s): {', '.join(_short(k) for k in extra[:5])}",
                bad and f"KPI(s) not a finite number: {', '.join(bad)}") if part))
    out = {"key": task.key, "bundle": bundle.digest, "status": status, "kpis": values,
           "error": _one_line(result.get("error") or "")[:MAX_ERROR] if isinstance(result.get("error"), str) else "",
           "wall_time": _seconds(result.get("wall_time")), "cpu_time": _seconds(result.get("cpu_time")),
           "worker": _short(result.get("worker"), 200)}
    if status == STATUS_FAILED and not out["error"]:
        out["error"] = "failed without a reason"
    if "complete" in result:
        if not isinstance(result["complete"], bool) or not isinstance(result.get("run_error"), (str, type(None))):
            return failed("its run status is not a flag and a message")
        out["complete"], out["run_error"] = result["complete"], result["run_error"]
        errors = result.get("kpi_errors", {})
        if not isinstance(errors, dict) or not all(isinstance(k, str) and isinstance(v, str)
                                                   for k, v in errors.items()):
            return failed("its KPI errors are not a table of names and reasons")
        out["kpi_errors"] = {k: _one_line(v)[:MAX_ERROR] for k, v in errors.items()}
    if "run" in result:
        run = result["run"]
        if not isinstance(run, dict) or not all(isinstance(run.get(k), list) and all(isinstance(x, str) for x in run[k])
                                                for k in ("order", "loop_breaks", "warnings")):
            return failed("its run notes are not lists of text")
        out["run"] = {k: list(run[k]) for k in ("order", "loop_breaks", "warnings")}
    if task.series and status == STATUS_OK or "columns" in result:
        columns = result.get("columns")
        if not isinstance(columns, dict) or "time" not in columns or not all(
                isinstance(k, str) and isinstance(v, list) and all(isinstance(x, float) for x in v)
                for k, v in columns.items()) or len({len(v) for v in columns.values()}) != 1:
            return failed("its time series are not columns of numbers of one length")
        out["columns"] = columns
    return out


def _seconds(value) -> float:
    return float(value) if isinstance(value, float) and math.isfinite(value) and value >= 0.0 else 0.0


def _short(value, limit: int = 40) -> str:
    text = value if isinstance(value, str) else repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def _one_line(message) -> str:
    return " ".join(str(message).split())


def error_line(exc: BaseException) -> str:
    """An unexpected exception as one line: its type and its message with the white space folded."""
    return f"{type(exc).__name__}: {_one_line(exc)}"
