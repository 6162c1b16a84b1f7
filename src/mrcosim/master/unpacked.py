"""Extracted FMUs, reused within one process while a ``scope`` is open.

Every FMU instance used to get a fresh extraction of its archive, and a 10 s run extracted each FMU
twice (range check, run): about 0.1 s of a 0.6 s ``mrcosim run`` (issue 17), and 15 times for the
15 runs of paper-table4. Inside ``scope()`` (``run()`` opens one; a sweep worker holds one while it
reuses its bundle folders) an archive is extracted once per process and content: ``lease(path)``
reads the archive's bytes, hashes them (SHA-256) and hands out the folder extracted from those bytes
before, if

- this process made it (the key holds the pid, the table lives in memory only: nothing found on disk
  is ever looked up, a forked child never takes its parent's),
- it is still the directory made then (same inode, held open by a descriptor, mode 0700, not a link),
- no live instance holds it: two instances at once each get their own extraction and so their own copy
  of the library, as before (an FMU's globals are never shared between live instances),
- the FMU does not declare ``canBeInstantiatedOnlyOncePerProcess``.

Otherwise it extracts those very bytes (``archive.extract_temp``: every entry checked, bounded; what is
hashed is what is extracted, whatever the file holds by then) into a new private folder. Inside a scope
the extractions share one scratch folder of the process (``archive.scratch_dir``, with its owner note:
a kill -9's goes later), made at the first extraction and checked like the extractions before each use,
so the temp dir is listed once per scope, not once per FMU. Outside a scope, and for a second live
instance, a lease extracts into a scratch folder of its own that goes when the lease ends.

It extracts what an instance can use (``run_entries``): the modelDescription.xml, the binaries of this
platform (fmpy's folder names for FMI 2.0 and FMI 3.0) and the resources folder, not the other
platforms' binaries, the sources, the documentation and the extra folder (our Damper built for this
platform: 2 of its 22 entries, 87 of 785 KB). When the last scope closes, every folder no live
instance holds is removed, the others when their lease ends; nothing is left in the temp dir.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import stat
import threading
from dataclasses import dataclass
from pathlib import Path


@dataclass
class _Entry:
    folder: Path
    fd: int          # the folder held open: its inode cannot be freed and reused by a folder planted at its path
    users: int = 0   # live instances using it


_LOCK = threading.Lock()
_ENTRIES: dict[tuple[int, str], _Entry] = {}   # (pid, SHA-256 of the archive) -> its extraction
_DEPTH: dict[int, int] = {}                     # pid -> open scopes
_SCRATCH: dict[int, _Entry] = {}                # pid -> the scratch folder its scopes extract into
_PREFIX = "mrcosim-fmu-"


def hold() -> None:
    """Open a scope (``scope``, or paired with ``release`` by hand)."""
    with _LOCK:
        _DEPTH[os.getpid()] = _DEPTH.get(os.getpid(), 0) + 1


def release() -> None:
    """Close a scope; when the last one closes, remove every extraction no live instance holds (the others go
    when their lease ends)."""
    pid = os.getpid()
    with _LOCK:
        left = max(_DEPTH.get(pid, 0) - 1, 0)
        if left:
            _DEPTH[pid] = left
            return
        _DEPTH.pop(pid, None)
        for key in [k for k, e in _ENTRIES.items() if k[0] == pid and not e.users]:
            _drop(key)
        _tidy(pid)


@contextlib.contextmanager
def scope():
    hold()
    try:
        yield
    finally:
        release()


def _still_ours(entry: _Entry) -> bool:
    try:
        st, held = os.lstat(entry.folder), os.fstat(entry.fd)
    except OSError:
        return False
    return ((st.st_dev, st.st_ino) == (held.st_dev, held.st_ino) and stat.S_ISDIR(st.st_mode)
            and stat.S_IMODE(st.st_mode) == 0o700)


def _forget(entry: _Entry) -> None:
    if _still_ours(entry):   # never remove what is not the folder made here
        shutil.rmtree(entry.folder, ignore_errors=True)
    os.close(entry.fd)


def _drop(key) -> None:
    _forget(_ENTRIES.pop(key))


def _tidy(pid: int) -> None:
    """Remove the scratch folder of ``pid`` once no scope is open and it holds no extraction (under _LOCK)."""
    if pid in _SCRATCH and not _DEPTH.get(pid) and not any(k[0] == pid for k in _ENTRIES):
        _forget(_SCRATCH.pop(pid))


def _held(folder: Path) -> _Entry:
    fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    return _Entry(folder, fd)


def _scratch(pid: int) -> Path:
    """This process's scratch folder for its scopes' extractions, made if missing or no longer the one made."""
    from ..archive import scratch_dir
    with _LOCK:
        entry = _SCRATCH.get(pid)
        if entry is not None and _still_ours(entry):
            return entry.folder
    folder = scratch_dir(_PREFIX)
    try:
        made = _held(folder)
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    with _LOCK:
        old = _SCRATCH.get(pid)
        if old is not None and _still_ours(old):   # another thread made one meanwhile: keep that one
            _forget(made)
            return old.folder
        if old is not None:   # replaced on disk: not ours any more, never removed, only let go
            os.close(old.fd)
        _SCRATCH[pid] = made
    return folder


def run_entries() -> tuple[str, ...]:
    """The entries of an FMU an instance may read (module docstring), as ``archive.extract``'s ``only``."""
    from fmpy import platform, platform_tuple   # the folders fmpy loads FMI 2.0 and FMI 3.0 binaries from
    return ("modelDescription.xml", f"binaries/{platform}/", f"binaries/{platform_tuple}/", "resources/")


def lease(path, shareable: bool = True) -> tuple[str, object]:
    """(folder holding what an instance of the FMU ``path`` needs, a function that ends the lease).
    ArchiveError as ``archive.extract`` raises it."""
    from .. import archive
    pid = os.getpid()
    with _LOCK:
        reuse = shareable and bool(_DEPTH.get(pid))
    if not reuse:
        folder = archive.extract_temp(path, only=run_entries())
        return str(folder), lambda: shutil.rmtree(folder, ignore_errors=True)
    data = archive.read_archive(path)
    digest = hashlib.sha256(data).hexdigest()
    key = (pid, digest)
    with _LOCK:
        entry = _ENTRIES.get(key)
        if entry is not None and not entry.users and not _still_ours(entry):
            _drop(key)
            entry = None
        if entry is not None and entry.users:   # a live instance has it: this one gets its own library
            entry = False
        elif entry is not None:
            entry.users += 1
    if entry is not None and entry is not False:
        return str(entry.folder), _ender(pid, key, entry)
    if entry is False:   # a scratch folder of its own: it may outlive the scope and its scratch folder
        folder = archive.extract_temp(path, only=run_entries(), data=data)
        return str(folder), lambda: shutil.rmtree(folder, ignore_errors=True)
    folder = archive.extract_temp(path, only=run_entries(), data=data, inside=_scratch(pid))
    try:
        entry = _held(folder)
        entry.users = 1
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    with _LOCK:
        if key in _ENTRIES:   # another thread extracted the same bytes meanwhile: keep both apart
            other = entry
            entry = None
        else:
            _ENTRIES[key] = entry
    if entry is None:
        return str(other.folder), lambda: (os.close(other.fd), shutil.rmtree(other.folder, ignore_errors=True))
    return str(entry.folder), _ender(pid, key, entry)


def _ender(pid: int, key, entry: _Entry):
    def done():
        with _LOCK:
            entry.users -= 1
            if not entry.users and not _DEPTH.get(pid) and _ENTRIES.get(key) is entry:
                _drop(key)
                _tidy(pid)
    return done


def held_folders() -> int:
    """How many extractions this process keeps (for tests)."""
    with _LOCK:
        return sum(1 for k in _ENTRIES if k[0] == os.getpid())
