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
