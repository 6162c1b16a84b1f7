"""What the engine installs on the LocalCluster's workers (imported only when a cluster starts: distributed)."""
from __future__ import annotations

from distributed.diagnostics.plugin import WorkerPlugin


class NoHttp(WorkerPlugin):
    """Closes the worker's HTTP server: without a dashboard it would still listen on a random port (and it
    runs on every worker the nanny restarts too, as every registered plugin does)."""

    name = "mrcosim-no-http"

    def setup(self, worker) -> None:
        if getattr(worker, "http_server", None) is not None:
            worker.http_server.stop()


class BundleFolders(WorkerPlugin):
    """Points on this worker reuse one private folder per bundle (``point.worker_folder``): FMUs written and
    extracted once per worker process, not once per point; removed when the plugin goes (the engine's close)
    or the worker does. One name per engine, so that two engines on one cluster each hold their own."""

    def __init__(self, name: str):
        self.name = name

    def setup(self, worker) -> None:
        from .point import reuse_worker_folders
        reuse_worker_folders()

    def teardown(self, worker) -> None:
        from .point import release_worker_folders
        release_worker_folders()
