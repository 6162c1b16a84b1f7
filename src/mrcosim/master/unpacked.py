"""Extracted FMUs, reused within one process while a ``scope`` is open.

Every FMU instance used to get a fresh extraction of its archive, and a 10 s run extracted each FMU
twice (range check, run): about 0.1 s of a 0.6 s ``mrcosim run`` (issue 17), and 15 times for the
15 runs of paper-table4. Inside ``scope()`` (``run()`` opens one; a sweep worker holds one while it
reuses its bundle folders) an archive is extracted once per process and content: ``lease(path)``
hashes the archive's bytes (SHA-256) and hands out the folder extracted from those bytes before, if

- this process made it (the key holds the pid, the table lives in memory only: nothing found on disk
  is ever looked up, a forked child never takes its parent's),
- it is still the directory made then (same inode, held open by a descriptor, mode 0700, not a link),
- no live instance holds it: two instances at once each get their own extraction and so their own copy
  of the library, as before (an FMU's globals are never shared between live instances),
- the FMU does not declare ``canBeInstantiatedOnlyOncePerProcess``.

Otherwise it extracts into a fresh scratch folder (``archive.extract_temp``: entries checked, bounded)
that goes when the lease ends. When the last scope closes, every folder is removed; nothing is left
in the temp dir.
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


def _drop(key) -> None:
    entry = _ENTRIES.pop(key)
    if _still_ours(entry):   # never remove what is not the folder made here
        shutil.rmtree(entry.folder, ignore_errors=True)
    os.close(entry.fd)


def lease(path, shareable: bool = True) -> tuple[str, object]:
    """(folder holding the extracted FMU ``path``, a function that ends the lease). ArchiveError as
    ``archive.extract`` raises it."""
    from ..archive import extract_temp
    pid = os.getpid()
    with _LOCK:
        reuse = shareable and bool(_DEPTH.get(pid))
    if not reuse:
        folder = extract_temp(path)
        return str(folder), lambda: shutil.rmtree(folder, ignore_errors=True)
    digest = _digest(path)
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
    if entry is False:
        folder = extract_temp(path)
        return str(folder), lambda: shutil.rmtree(folder, ignore_errors=True)
    if entry is None:
        folder = extract_temp(path)
        if _digest(path) != digest:   # the file changed while it was extracted: used once, never reused
            return str(folder), lambda: shutil.rmtree(folder, ignore_errors=True)
        try:
            os.chmod(folder, 0o700)
            entry = _Entry(folder, os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0)), users=1)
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

    def done():
        with _LOCK:
            entry.users -= 1
            if not entry.users and not _DEPTH.get(pid) and _ENTRIES.get(key) is entry:
                _drop(key)
    return str(entry.folder), done


def _digest(path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def held_folders() -> int:
    """How many extractions this process keeps (for tests)."""
    with _LOCK:
        return sum(1 for k in _ENTRIES if k[0] == os.getpid())
