"""One point of a study: a pure function of (resolved scenario, files) -> KPIs, status, wall time.

``run_point(task, bundle)`` is what every engine runs, in this process, in a
LocalCluster worker or on a remote ``dask worker``: it depends on nothing but
its arguments (no global state, no shared filesystem). The ``Bundle`` carries
the bytes of the FMUs and of the system structure; a worker writes them once
into its temporary folder under the bundle's content hash and reuses them for
every later point (``materialize``). The ``PointTask`` carries the scenario of
the point already resolved on the client (parameter sets expanded into values,
one case, at most one road seed), so the worker never reads a scenario file or
``models/``.

Known limit: a Road ``csv.file`` profile names a file on the client; it does
not travel with the bundle (the FMUs' own resources do).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import socket
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

STATUS_OK = "ok"
STATUS_FAILED = "failed"     # the simulation itself failed (FMU error, divergence, bad value): kept, not retried
STATUS_LOST = "lost"         # the engine could not run it (worker died more often than the retries allow)


@dataclass(frozen=True)
class Bundle:
    """The files a point needs on a worker, by content: {file name: bytes} (FMUs and the SSD)."""
    files: tuple[tuple[str, bytes], ...]
    digest: str

    @classmethod
    def from_paths(cls, paths) -> "Bundle":
        files = tuple(sorted((Path(p).name, Path(p).read_bytes()) for p in paths))
        h = hashlib.sha256()
        for name, data in files:
            h.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
        return cls(files, h.hexdigest())

    def file_digests(self) -> dict[str, str]:
        return {name: hashlib.sha256(data).hexdigest() for name, data in self.files}


def materialize(bundle: Bundle, root: Path | None = None) -> Path:
    """The bundle's files in ``<tmp>/mrcosim-bundles/<digest>/``, written once per machine (atomically)."""
    folder = Path(root or tempfile.gettempdir()) / "mrcosim-bundles" / bundle.digest[:32]
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in bundle.files:
        target = folder / name
        if target.is_file() and target.stat().st_size == len(data):
            continue
        # several worker processes of one machine may write the same file at once: each writes its
        # own temporary file and renames it, so a reader never sees a partial FMU
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{name}.")
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, target)
    return folder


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
    """Run one point; never raises for a failure of the simulation (it is the result's status)."""
    from ..master.cosim import ConfigurationError
    from ..master.run import run
    from ..master.scenario import ScenarioError
    start, cpu = time.perf_counter(), time.process_time()
    folder = materialize(bundle)
    scenario = dataclasses.replace(task.scenario, system_path=folder / task.system_file)
    out = {"key": task.key, "kpis": {}, "status": STATUS_FAILED, "error": "", "wall_time": 0.0,
           "worker": f"{socket.gethostname()}:{os.getpid()}"}   # where it ran: not part of the results
    try:
        result = run(scenario, fmu_dir=folder)
    except (ConfigurationError, ScenarioError) as exc:
        out["error"] = _one_line(exc)
    else:
        r = result.runs[0]
        out["kpis"] = dict(r.kpis)
        out["complete"], out["run_error"] = r.complete, r.error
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
        out["run"] = {"order": result.order, "loop_breaks": result.loop_breaks, "warnings": result.warnings}
    out["wall_time"] = time.perf_counter() - start
    out["cpu_time"] = time.process_time() - cpu   # this process's CPU: what the point cost, whatever the load
    return out


def _one_line(message) -> str:
    return " ".join(str(message).split())
