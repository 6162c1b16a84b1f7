"""The local engine: N worker processes of the standard library on anonymous pipes (no Dask, no port).

Why not a LocalCluster (issue 17 item 3): its start costs 3.7-4.2 s of CPU on two workers (nannies,
worker processes importing distributed, TLS credentials, a scheduler), about four times what the
points of a small sweep cost together; ``multiprocessing.Pool`` starts in a fraction of that but has
no answer for a worker that dies (its task's result never comes, or the whole pool is broken, as in
``concurrent.futures``). So this is a small pool of its own:

* workers are ``multiprocessing`` processes of the "spawn" context on every platform: a fresh
  interpreter that inherits no thread, lock, loaded FMU or open file of the parent (a fork would), and
  that imports only what a point needs (``mrcosim.master.run``, started at once so that it overlaps
  the parent's work); "forkserver" would import once for all workers but listens on a Unix socket in
  the temp dir and outlives the engine with the first engine's TMPDIR (docs/sweeps.md, "The engine");
* each worker talks to the parent over its own ``Pipe`` (an anonymous socket pair): nothing listens,
  so no other process, of this user or another, can connect, submit or read (docs/sweeps.md,
  "Security"); the bundle crosses each pipe once per worker, then tasks name it by digest;
* one task at a time per worker, handed out as workers become free, so the split over workers
  depends on timing, never the results (each is keyed by its task; callers sort);
* what comes back is read with an unpickler that resolves no global at all (``_plain``): a result is
  plain data (dict, list, str, float, bool, None) or it is rejected, before ``point.check_result``
  checks its contents;
* a worker that dies mid-point (killed, out of memory) is replaced and the point runs again on another,
  ``ALLOWED_FAILURES`` times at most (Dask's ``distributed.scheduler.allowed-failures`` default), then it
  is lost with a one-line reason; the other points go on. A point that raises is failed once, not retried;
* a worker that cannot import what a point needs (``POINT_IMPORTS``: a broken install) says so in one
  line and exits; the run stops with ``StartError`` naming the import, instead of every point dying
  four times;
* the workers ignore SIGINT (a terminal's Ctrl-C reaches the whole process group): the parent, on
  KeyboardInterrupt, stops them (SIGTERM, then SIGKILL) and removes their temp dir; a worker whose
  parent is gone sees its pipe close and exits;
* every worker's TMPDIR is the engine's scratch folder (``archive.scratch_dir``), set in the worker
  before it imports anything, removed when the engine closes, whatever the workers left there.
"""
from __future__ import annotations

import contextlib
import io
import os
import pickle
import signal
from collections import deque

from .point import error_line

ALLOWED_FAILURES = 3
"""Deaths of the workers running a point before it is lost: Dask's ``allowed-failures`` default."""
STOP_GRACE_S = 5.0
"""How long a worker asked to stop (or sent SIGTERM) may take before it is killed."""
POINT_IMPORTS = ("mrcosim.master.run",)
"""What a worker imports as it starts: what a point needs, no more."""


class StartError(RuntimeError):
    """A worker could not start (it could not import what a point needs): no point can run; one line."""


class _NoGlobals(pickle.Unpickler):
    def find_class(self, module, name):
        raise pickle.UnpicklingError(f"it names {module}.{name}; a result is plain data")


def _plain(data: bytes):
    """A worker's message, unpickled without resolving any class or function: plain data or an error."""
    return _NoGlobals(io.BytesIO(data)).load()


def _worker(conn, scratch: str, imports: tuple[str, ...]) -> None:
    """A worker's life: take messages from the parent, run points, send back plain results."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C is the parent's to handle: it stops us
    os.environ["TMPDIR"] = scratch
    import tempfile
    tempfile.tempdir = scratch
    from .point import release_worker_folders, reuse_worker_folders
    reuse_worker_folders()   # one folder per bundle for all this worker's points (point.worker_folder)
    import importlib
    try:
        for name in imports:   # now, while the parent is still sending the bundle
            importlib.import_module(name)
    except Exception as exc:   # noqa: BLE001 - a broken install: said once, in one line, instead of each point
        with contextlib.suppress(OSError):
            conn.send_bytes(pickle.dumps(("broken", -1, error_line(exc))))
        release_worker_folders()
        return
    bundles = {}
    try:
        while True:
            try:
                message = conn.recv()
            except (EOFError, OSError):   # the parent is gone
                return
            if message[0] == "stop":
                return
            if message[0] == "bundle":
                bundles[message[1].digest] = message[1]
                continue
            _, ident, function, task, digest = message
            try:
                reply = ("result", ident, function(task, bundles[digest]))
                data = pickle.dumps(reply, protocol=pickle.HIGHEST_PROTOCOL)
            except Exception as exc:   # noqa: BLE001 - the point's failure, reported in one line
                data = pickle.dumps(("raised", ident, error_line(exc)))
            try:
                conn.send_bytes(data)
            except OSError:   # the parent went while the point ran (kill -9): nobody to answer
                return
    finally:
        release_worker_folders()


class _Worker:
    def __init__(self, context, scratch: str, imports: tuple[str, ...]):
        self.conn, child = context.Pipe(duplex=True)
        self.process = context.Process(target=_worker, args=(child, scratch, imports), name="mrcosim-worker",
                                       daemon=True)
        self.process.start()
        child.close()   # the parent keeps only its end: the pipe closes when the worker dies
        self.bundles: set[str] = set()
        self.task: int | None = None   # index of the task it runs

    def send(self, message) -> None:
        self.conn.send(message)

    def stop(self, grace: float) -> None:
        """Ask to stop, then SIGTERM, then SIGKILL; always reaped."""
        if self.process.is_alive() and grace > 0:
            try:
                self.conn.send(("stop",))
            except OSError:
                pass
            self.process.join(grace)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(STOP_GRACE_S)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        self.conn.close()

    def died(self) -> str:
        """Why the worker ended, in words (its exit code or signal)."""
        self.process.join(STOP_GRACE_S)
        code = self.process.exitcode
        if code is not None and code < 0:
            try:
                how = f"killed by {signal.Signals(-code).name}"
            except ValueError:
                how = f"killed by signal {-code}"
        else:
            how = f"exited with code {code}"
        return f"worker process {self.process.pid} {how}"


class LocalPool:
    """``workers`` spawned processes running ``function(task, bundle)`` (module docstring)."""

    def __init__(self, workers: int, scratch: str, imports: tuple[str, ...] | None = None):
        import multiprocessing
        self.context = multiprocessing.get_context("spawn")
        self.scratch = scratch
        self.size, self.imports = workers, POINT_IMPORTS if imports is None else tuple(imports)
        self.workers = [self._new() for _ in range(workers)]

    def pids(self) -> list[int]:
        return [w.process.pid for w in self.workers]

    def close(self, grace: float = STOP_GRACE_S) -> None:
        for w in self.workers:   # every one asked first, so that they stop side by side
            if w.process.is_alive() and grace > 0:
                try:
                    w.send(("stop",))
                except OSError:
                    pass
        for w in self.workers:
            w.stop(grace)
        self.workers = []

    def run(self, function, tasks: list, bundle, on_outcome) -> None:
        """Run ``function`` on every task; ``on_outcome(index, kind, value)`` as each ends, where kind is
        "result" (value: what the function returned, plain data, still to be checked), "raised" (the function
        raised), "rejected" (the reply was not plain data) or "lost" (workers died); value: one line."""
        from multiprocessing.connection import wait
        while len(self.workers) < self.size:   # those an interrupted run stopped
            self.workers.append(self._new())
        pending = deque(range(len(tasks)))
        deaths = [0] * len(tasks)
        try:
            while pending or any(w.task is not None for w in self.workers):
                for w in self.workers:
                    if w.task is None and pending:
                        index = pending.popleft()
                        try:
                            if bundle.digest not in w.bundles:
                                w.send(("bundle", bundle))
                                w.bundles.add(bundle.digest)
                            w.send(("run", index, function, tasks[index], bundle.digest))
                        except (BrokenPipeError, ConnectionResetError):
                            pending.appendleft(index)   # it died idle: not the task's death
                            w.task = -1
                            continue
                        w.task = index
                busy = [w for w in self.workers if w.task is not None]
                ready = set(wait([w.conn for w in busy] + [w.process.sentinel for w in busy]))
                for w in busy:
                    if w.conn not in ready and w.process.sentinel not in ready:
                        continue
                    reply = None
                    if w.conn in ready:
                        try:
                            reply = w.conn.recv_bytes()
                        except (EOFError, OSError):
                            reply = None
                    if reply is not None:
                        index, w.task = w.task, None
                        kind, value = self._read(reply, index)
                        if kind == "broken":   # every worker would fail the same way: stop here, one line
                            raise StartError(f"a worker process of the engine cannot start: {value}")
                        on_outcome(index, kind, value)
                        continue
                    # the worker is gone (its pipe closed or its process ended): the point it ran goes again
                    reason = w.died()
                    index = w.task
                    self._replace(w)
                    if index is None or index < 0:
                        continue
                    deaths[index] += 1
                    if deaths[index] > ALLOWED_FAILURES:
                        on_outcome(index, "lost", f"{deaths[index]} workers died running it, the last: {reason}")
                    else:
                        pending.appendleft(index)
        except BaseException:
            # Ctrl-C or a caller's error: the busy workers' points are abandoned, their processes with them
            for w in self.workers:
                if w.task is not None:
                    w.stop(0)
            self.workers = [w for w in self.workers if w.task is None]
            raise

    def _read(self, data: bytes, index: int) -> tuple[str, object]:
        try:
            reply = _plain(data)
        except Exception as exc:   # noqa: BLE001 - whatever the bytes are, they are not a result
            return "rejected", f"unreadable: {error_line(exc)}"
        if isinstance(reply, tuple) and len(reply) == 3 and reply[0] == "broken" and isinstance(reply[2], str):
            return "broken", reply[2]
        if not (isinstance(reply, tuple) and len(reply) == 3 and reply[0] in ("result", "raised")
                and reply[1] == index and (reply[0] == "result" or isinstance(reply[2], str))):
            return "rejected", "a reply that is not the answer to the point it was given"
        return reply[0], reply[2]

    def _replace(self, dead: _Worker) -> None:
        dead.stop(0)
        self.workers[self.workers.index(dead)] = self._new()

    def _new(self) -> _Worker:
        return _Worker(self.context, self.scratch, self.imports)
