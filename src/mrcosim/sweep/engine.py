"""The engine: run point tasks in this process, on local worker processes, or on a Dask cluster.

One function runs every point (``point.run_point``), wherever it runs, and one interface
(``Engine.map``) serves every caller (``study``, ``runs``, ``tune``), whichever way runs the points:

* ``Engine(workers=1)``: in this process, one point after the other;
* ``Engine(workers=N)``: N worker processes of the standard library on anonymous pipes
  (``local.LocalPool``: spawned, one point at a time each, a worker that dies replaced and its point run
  again, nothing listening on any port). It starts in the time a ``multiprocessing.Pool`` takes, a
  LocalCluster took 3.7-4.2 s of CPU more (docs/sweeps.md, "The engine");
* ``Engine(workers=N, cluster=True)``, or ``dashboard=True``: a ``distributed.LocalCluster`` of N worker
  processes with one thread each (the FMUs and the pure-Python physics hold the GIL, so threads would
  not run points side by side), for its dashboard and for measuring it beside the local pool. It
  speaks TLS with credentials made for this engine alone (``Security.temporary()``: a key and a
  self-signed certificate in memory, never on disk), so no other local process, of this user or
  another, can join it or submit to it; it has no dashboard unless ``dashboard=True`` (and then on
  127.0.0.1 only);
* ``Engine(scheduler="tls://host:8786")`` or ``DASK_SCHEDULER_ADDRESS``: the
  workers of an existing cluster (``dask scheduler``, ``dask worker``,
  dask-jobqueue), reached with the CA, certificate and key of ``security``
  (``tls_security``) or of the Dask configuration (``distributed.comm.tls.*``);
  nothing but the bundle's bytes and the tasks travel, so no shared filesystem
  is needed (the workers need mrcosim installed). A ``tcp://`` scheduler has no
  authentication at all: the engine says so (``insecure``) and docs/sweeps.md
  shows only the TLS set-up.

On Dask the bundle is scattered once to every worker (``broadcast=True``); each task
refers to it, so it crosses the network once per worker, not once per point (the local pool
sends it once down each worker's pipe).
A point that raises fails the same way every time, so tasks get no ``retries``:
``run_point`` turns any failure of the point into a failed result, and only a
worker that dies mid-point (killed, out of memory, machine lost) makes the
engine run the point again elsewhere (Dask: ``distributed.scheduler.allowed-failures``
times, 3 by default; the local pool: as many), after which it is ``lost``. What comes back from a worker
is not trusted: each result goes through ``point.check_result`` (names its
point and bundle, every KPI a finite float) or the point is failed with the
reason. Results are handed to ``on_result`` as they complete,
in completion order; callers that need the submission order sort by task.
Ctrl-C (KeyboardInterrupt) cancels what has not finished and stops the workers
(closes the cluster); the caller keeps what ``on_result`` received.
"""
from __future__ import annotations

import logging
import os
import shutil
import uuid
from typing import Callable, Iterable

from ..archive import scratch_dir, temp_dir_env
from .point import (STATUS_FAILED, STATUS_LOST, Bundle, PointTask, check_result, error_line,
                    release_worker_folders, reuse_worker_folders, run_point)

WORKER_CONFIG = {"distributed.worker.profile.enabled": False, "distributed.admin.system-monitor.interval": "2s"}
"""Dask settings for the LocalCluster's workers; for a cluster's own workers, set them in their
environment: DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False (docs/sweeps.md)."""
NO_HTTP = {"distributed.scheduler.http.routes": [], "distributed.worker.http.routes": []}
"""Without a dashboard the LocalCluster's HTTP servers serve nothing (no health, metrics or JSON pages)."""


class EngineError(RuntimeError):
    """The engine cannot start as asked (a TLS scheduler without credentials, say): one line."""


def tls_security(ca_file: str | None = None, cert: str | None = None, key: str | None = None):
    """A ``distributed.Security`` requiring TLS from CA, certificate and key files; None if none is given
    (then the Dask configuration's ``distributed.comm.tls.*`` applies). EngineError names what is missing."""
    given = {"--tls-ca-file": ca_file, "--tls-cert": cert, "--tls-key": key}
    if not any(given.values()):
        return None
    missing = [name for name, value in given.items() if not value]
    if missing:
        raise EngineError(f"TLS needs all of --tls-ca-file, --tls-cert and --tls-key; missing {', '.join(missing)}")
    for name, value in given.items():
        if not os.path.isfile(value):
            raise EngineError(f"{name} {value}: no such file")
    from distributed.security import Security
    return Security(require_encryption=True, tls_ca_file=ca_file, tls_client_cert=cert, tls_client_key=key)


def insecure(address: str) -> bool:
    """True for a scheduler address without TLS (tcp://, or no protocol: Dask's default is tcp)."""
    return not address.startswith("tls://")


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:   # macOS, Windows
        return os.cpu_count() or 1


class Engine:
    """Context manager around the chosen way of running points (see the module docstring)."""

    def __init__(self, workers: int | None = None, scheduler: str | None = None, *, client=None,
                 cluster: bool | str = False, security=None, dashboard: bool = False):
        self.scheduler = scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS") or None
        self.workers = int(workers) if workers else default_workers()
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers!r}")
        self.security = security     # for ``scheduler``; None: the Dask configuration's
        self.dashboard = dashboard   # the LocalCluster's, on 127.0.0.1:8787
        if cluster not in (False, True, "dask", "pool"):
            raise ValueError(f"cluster must be False, True, 'dask' or 'pool', got {cluster!r}")
        # True or "dask": a LocalCluster, "pool": the local pool, even for one worker (tests, benchmarks)
        self.force_cluster = bool(cluster)
        self.client = client
        self._own_client = client is None
        self._cluster = None
        self._pool = None      # the local worker processes (local.LocalPool)
        self._scratch = None   # the local workers' temp dir (pool or LocalCluster)
        self._shared: dict[str, object] = {}   # bundle digest -> its scattered future
        self._reusing = False   # in process: this engine asked for bundle folders to be reused
        self._plugin = None     # on workers: the name of this engine's BundleFolders plugin
        # this machine's worker processes of the standard library, not Dask (module docstring)
        self.local_pool = client is None and self.scheduler is None and not dashboard and (
            cluster == "pool" or not cluster and self.workers > 1)

    @property
    def in_process(self) -> bool:
        return self.client is None and self.scheduler is None and self.workers == 1 and not self.force_cluster

    def describe(self) -> str:
        if self.in_process:
            return "in this process"
        if self.local_pool:
            return f"{self.workers} local worker processes"
        if self.client is not None and not self._own_client:
            return f"the given Dask client ({len(self.client.scheduler_info()['workers'])} workers)"
        if self.scheduler:
            return f"the Dask scheduler at {self.scheduler}"
        return f"a local Dask cluster of {self.workers} worker processes"

    def worker_pids(self) -> list[int]:
        """The process ids of the workers (this process's own when in process; a remote cluster's are another
        machine's): for benchmarks and tests that watch or kill them."""
        if self.in_process:
            return [os.getpid()]
        if self._pool is not None:
            return self._pool.pids()
        return sorted(self.client.run(os.getpid).values())

    def __enter__(self) -> "Engine":
        if self.in_process:
            reuse_worker_folders()   # one bundle folder for every point of this engine (point.worker_folder)
            self._reusing = True
            return self
        if self.client is not None:
            self._reuse_on_workers()
            return self
        if self.local_pool:
            from .local import LocalPool
            self._scratch = str(scratch_dir("mrcosim-engine-"))   # names its owner: a kill -9's is removed later
            try:
                with temp_dir_env(self._scratch):   # the workers' TMPDIR from before their interpreter starts
                    self._pool = LocalPool(self.workers, self._scratch)
            except BaseException:
                self.close()
                raise
            return self
        import dask
        from distributed import Client, LocalCluster
        if self.scheduler:
            self.client = self._connect(Client)
        else:
            # the nannies hand this configuration to their workers: no statistical profiler sampling
            # the point's stack every 10 ms, a slower system monitor (both CPU taken from the points)
            # the workers' temp dir is the engine's own: whatever a worker extracts there (FMUs, bundles) goes
            # when the engine closes, also when a worker was killed mid-point or Ctrl-C stopped it
            # (TMPDIR set while the worker processes are spawned: they inherit it before Python starts)
            from distributed.security import Security
            self._scratch = str(scratch_dir("mrcosim-engine-"))   # names its owner: a kill -9's is removed later
            config = WORKER_CONFIG if self.dashboard else {**WORKER_CONFIG, **NO_HTTP}
            with temp_dir_env(self._scratch), dask.config.set(config):
                self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                             protocol="tls://", host="127.0.0.1", security=Security.temporary(),
                                             dashboard_address="127.0.0.1:8787" if self.dashboard else None,
                                             scheduler_kwargs=None if self.dashboard else
                                             {"dashboard_address": "127.0.0.1:0"},
                                             silence_logs=logging.ERROR, local_directory=self._scratch)
            if not self.dashboard:
                # the scheduler listens for HTTP even without a dashboard (on 8787 unless told another port): a
                # random port, closed at once, so that nothing but the TLS ports of this cluster is open
                self._cluster.scheduler.http_server.stop()
            self.client = Client(self._cluster)
            if not self.dashboard:
                from .cluster import NoHttp
                self.client.register_plugin(NoHttp())
        self._reuse_on_workers()
        return self

    def _reuse_on_workers(self) -> None:
        """Each worker writes and extracts a bundle once, not once per point (point.worker_folder)."""
        from .cluster import BundleFolders
        self._plugin = f"mrcosim-bundle-folders-{uuid.uuid4().hex[:12]}"
        self.client.register_plugin(BundleFolders(self._plugin))

    def _connect(self, Client):
        from distributed.security import Security
        security = self.security if self.security is not None else Security()   # the Dask configuration's
        if not insecure(self.scheduler) and not (security.tls_ca_file and security.tls_client_cert):
            raise EngineError(f"the scheduler at {self.scheduler} speaks TLS: give --tls-ca-file, --tls-cert and "
                              f"--tls-key (or distributed.comm.tls.* in the Dask configuration; docs/sweeps.md)")
        try:
            return Client(self.scheduler, timeout="30s", security=security)
        except (OSError, TimeoutError) as exc:
            raise EngineError(f"cannot connect to the Dask scheduler at {self.scheduler}: "
                              + " ".join(str(exc).split())) from None

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._shared and self.client is not None:
            self.client.cancel(list(self._shared.values()))
        self._shared.clear()
        if self._reusing:
            self._reusing = False
            release_worker_folders()
        if self._plugin is not None and self.client is not None:
            if self._cluster is None:   # a cluster's workers outlive the engine: they remove its folders now
                self.client.unregister_worker_plugin(self._plugin)
            self._plugin = None   # the LocalCluster's go with its workers and its scratch dir
        if self._own_client and self.client is not None:
            self.client.close()
            self.client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None
        if self._pool is not None:
            self._pool.close()
            self._pool = None
        if self._scratch is not None:
            shutil.rmtree(self._scratch, ignore_errors=True)
            self._scratch = None

    def map(self, tasks: Iterable[PointTask], bundle: Bundle, on_result: Callable[[PointTask, dict], None],
            progress=None) -> None:
        """Run every task; ``on_result(task, result)`` as each finishes; ``progress.update(1)`` too."""
        tasks = list(tasks)
        if not tasks:
            return
        if self.in_process:
            expected: dict[str, tuple[str, ...]] = {}
            for task in tasks:
                on_result(task, check_result(task, bundle, run_point(task, bundle), expected_kpis(task, expected)))
                if progress is not None:
                    progress.update(1)
            return
        if self._pool is not None:
            expected = {}

            def outcome(index: int, kind: str, value) -> None:
                task = tasks[index]
                if kind == "result":
                    result = check_result(task, bundle, value, expected_kpis(task, expected))
                else:
                    result = _failure(task, kind, value)
                on_result(task, result)
                if progress is not None:
                    progress.update(1)
            from .local import StartError
            try:
                self._pool.run(run_point, tasks, bundle, outcome)
            except StartError as exc:   # a broken install: no point can run anywhere
                raise EngineError(str(exc)) from None
            return
        from distributed import as_completed
        client = self.client
        shared = self._shared.get(bundle.digest)
        if shared is None:   # once per engine: tune calls map once per Nelder-Mead candidate
            try:
                shared = self._shared[bundle.digest] = client.scatter(bundle, broadcast=True, hash=False)
            except TimeoutError:   # a scheduler without workers (none started, or none with the certificates)
                raise EngineError(f"no workers joined {self.describe()}; nothing ran") from None
        batch = uuid.uuid4().hex[:8]   # task keys unique per call: equal points may come twice
        futures = client.map(run_point, tasks, bundle=shared,
                             key=[f"mrcosim-point-{t.key}-{batch}-{i}" for i, t in enumerate(tasks)],
                             pure=False)
        by_key = {f.key: t for f, t in zip(futures, tasks)}
        expected: dict[str, tuple[str, ...]] = {}
        try:
            for future in as_completed(futures):
                task = by_key[future.key]
                result = _outcome(future, task, bundle, expected)
                future.release()
                on_result(task, result)
                if progress is not None:
                    progress.update(1)
        except BaseException:
            client.cancel(futures)
            raise


def _outcome(future, task: PointTask, bundle: Bundle, expected: dict) -> dict:
    """The checked result of a finished task; a task that raised failed (it would raise again); lost only when
    the workers running it died more often than the scheduler allows (KilledWorker)."""
    from distributed import KilledWorker
    if future.status == "finished":
        try:
            result = future.result()
        except Exception as exc:   # noqa: BLE001 - a result that cannot even be read is the worker's failure
            return _failure(task, "rejected", f"unreadable: {error_line(exc)}")
        return check_result(task, bundle, result, expected_kpis(task, expected))
    exc = future.exception()
    return _failure(task, "lost" if isinstance(exc, KilledWorker) else "raised", error_line(exc))


def _failure(task: PointTask, kind: str, reason: str) -> dict:
    """The result of a point no checked result came back for, on either engine: ``kind`` is "raised",
    "rejected" or "lost" (local.LocalPool's outcomes, and what ``_outcome`` makes of Dask's)."""
    what = {"raised": "the point raised", "rejected": "rejected the worker's result",
            "lost": "the engine could not run the point"}[kind]
    return {"key": task.key, "kpis": {}, "status": STATUS_LOST if kind == "lost" else STATUS_FAILED,
            "wall_time": 0.0, "error": f"{what}: {reason}"}


def expected_kpis(task: PointTask, cache: dict) -> tuple[str, ...]:
    """The KPIs an ok result of the task carries: the quarter car's if its system has a Vehicle, else none."""
    path = str(task.scenario.system_path)
    if path not in cache:
        from ..master.results import KPI_UNITS
        from ..master.ssp import read_ssd
        names = {c.name for c in read_ssd(task.scenario.system_path).components}
        cache[path] = tuple(KPI_UNITS) if "Vehicle" in names else ()
    return cache[path]
