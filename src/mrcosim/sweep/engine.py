"""The engine: run point tasks in this process, on a LocalCluster, or on an existing Dask cluster.

One function runs every point (``point.run_point``), wherever it runs:

* ``Engine(workers=1)``: in this process, one point after the other (no Dask);
* ``Engine(workers=N)``: a ``distributed.LocalCluster`` of N worker processes
  with one thread each (the FMUs and the pure-Python physics hold the GIL, so
  threads would not run points side by side);
* ``Engine(scheduler="tcp://host:8786")`` or ``DASK_SCHEDULER_ADDRESS``: the
  workers of an existing cluster (``dask scheduler``, ``dask worker``,
  dask-jobqueue); nothing but the bundle's bytes and the tasks travel, so no
  shared filesystem is needed (the workers need mrcosim installed).

The bundle is scattered once to every worker (``broadcast=True``); each task
refers to it, so it crosses the network once per worker, not once per point.
Tasks are submitted with ``retries``: a worker that dies mid-point (killed,
out of memory, machine lost) costs a re-run of its points elsewhere, not a
result. Results are handed to ``on_result`` as they complete
(``as_completed``), in completion order; callers that need the submission
order sort by task. Ctrl-C (KeyboardInterrupt) cancels what has not finished
and closes the cluster; the caller keeps what ``on_result`` received.
"""
from __future__ import annotations

import logging
import os
import shutil
import uuid
from typing import Callable, Iterable

from ..archive import scratch_dir, temp_dir_env
from .point import STATUS_LOST, Bundle, PointTask, run_point

DEFAULT_RETRIES = 3
WORKER_CONFIG = {"distributed.worker.profile.enabled": False, "distributed.admin.system-monitor.interval": "2s"}
"""Dask settings for the LocalCluster's workers; for a cluster's own workers, set them in their
environment: DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False (docs/sweeps.md)."""


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:   # macOS, Windows
        return os.cpu_count() or 1


class Engine:
    """Context manager around the chosen way of running points (see the module docstring)."""

    def __init__(self, workers: int | None = None, scheduler: str | None = None, *, client=None,
                 retries: int = DEFAULT_RETRIES, cluster: bool = False):
        self.scheduler = scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS") or None
        self.workers = int(workers) if workers else default_workers()
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers!r}")
        self.retries = retries
        self.force_cluster = cluster   # a LocalCluster even for one worker (benchmarks of the engine itself)
        self.client = client
        self._own_client = client is None
        self._cluster = None
        self._scratch = None   # the LocalCluster workers' temp dir
        self._shared: dict[str, object] = {}   # bundle digest -> its scattered future

    @property
    def in_process(self) -> bool:
        return self.client is None and self.scheduler is None and self.workers == 1 and not self.force_cluster

    def describe(self) -> str:
        if self.in_process:
            return "in this process"
        if self.client is not None and not self._own_client:
            return f"the given Dask client ({len(self.client.scheduler_info()['workers'])} workers)"
        if self.scheduler:
            return f"the Dask scheduler at {self.scheduler}"
        return f"a local Dask cluster of {self.workers} worker processes"

    def __enter__(self) -> "Engine":
        if self.in_process or self.client is not None:
            return self
        import dask
        from distributed import Client, LocalCluster
        if self.scheduler:
            self.client = Client(self.scheduler, timeout="30s")
        else:
            # the nannies hand this configuration to their workers: no statistical profiler sampling
            # the point's stack every 10 ms, a slower system monitor (both CPU taken from the points)
            # the workers' temp dir is the engine's own: whatever a worker extracts there (FMUs, bundles) goes
            # when the engine closes, also when a worker was killed mid-point or Ctrl-C stopped it
            # (TMPDIR set while the worker processes are spawned: they inherit it before Python starts)
            self._scratch = str(scratch_dir("mrcosim-engine-"))   # names its owner: a kill -9's is removed later
            with temp_dir_env(self._scratch), dask.config.set(WORKER_CONFIG):
                self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                             host="127.0.0.1", dashboard_address=None,
                                             silence_logs=logging.ERROR, local_directory=self._scratch)
            self.client = Client(self._cluster)
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._shared and self.client is not None:
            self.client.cancel(list(self._shared.values()))
        self._shared.clear()
        if self._own_client and self.client is not None:
            self.client.close()
            self.client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None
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
            for task in tasks:
                on_result(task, run_point(task, bundle))
                if progress is not None:
                    progress.update(1)
            return
        from distributed import as_completed
        client = self.client
        shared = self._shared.get(bundle.digest)
        if shared is None:   # once per engine: tune calls map once per Nelder-Mead candidate
            shared = self._shared[bundle.digest] = client.scatter(bundle, broadcast=True, hash=False)
        batch = uuid.uuid4().hex[:8]   # task keys unique per call: equal points may come twice
        futures = client.map(run_point, tasks, bundle=shared,
                             key=[f"mrcosim-point-{t.key}-{batch}-{i}" for i, t in enumerate(tasks)],
                             retries=self.retries, pure=False)
        by_key = {f.key: t for f, t in zip(futures, tasks)}
        try:
            for future in as_completed(futures):
                task = by_key[future.key]
                if future.status == "finished":
                    result = future.result()
                else:
                    exc = future.exception()
                    result = {"key": task.key, "kpis": {}, "status": STATUS_LOST, "wall_time": 0.0,
                              "error": f"the engine could not run the point: {type(exc).__name__}: "
                                       + " ".join(str(exc).split())}
                future.release()
                on_result(task, result)
                if progress is not None:
                    progress.update(1)
        except BaseException:
            client.cancel(futures)
            raise
