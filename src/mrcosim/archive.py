"""Zip archives (FMUs, SSPs) checked before anyone extracts them: ours or a third party's.

``check_archive(path)`` reads only the central directory and raises an
``ArchiveError`` (one line, naming the archive and the entry) if any entry
could land outside the folder it is extracted into or is not a plain file
or folder:

* an absolute name (``/etc/x``), a drive letter or any ``:`` (``C:x``, ``a:stream``),
  a UNC or backslash name (``\\\\server\\x``, ``..\\x``; the zip format's
  separator is ``/``, and a backslash is a separator on Windows, so any
  backslash is refused);
* a ``..`` component anywhere (``a/../../x``);
* a symbolic link, a device, a FIFO or a socket, as declared by a Unix
  creator in the external attributes (``S_IFLNK`` ...): extractors that
  honour them (libcosim's, ``unzip``, ``bsdtar``) would follow a link later;
* an empty name, a NUL or other control character, or the same name twice
  (two entries of one name: a checker may read one while an extractor writes
  the other).

``extract(path, dest)`` checks first, then extracts into ``dest`` (created if
missing) and returns it. ``entry_problems(path)`` gives every unsafe entry as
text (for ``mrcosim validate``, which reports all of them) instead of raising
at the first.

Messages name entries with ``repr`` so that control characters cannot forge
the output; they never show the content of any file.

``temp_dir_env(folder)``: while inside, the environment's TMPDIR is
``folder``, restored afterwards, for what unpacks into the temp dir of its own
accord and never cleans up (libcosim unpacks every FMU there) or hands the
variable to processes it spawns (Dask's worker processes): give it a folder of
its own and remove that folder afterwards. Python's own ``tempfile`` caches
its directory at first use and does not see the change.
"""
from __future__ import annotations

import contextlib
import os
import re
import stat
import zipfile
from pathlib import Path

_DRIVE = re.compile(r"^[A-Za-z]:")
_UNIX_CREATOR = 3   # ZipInfo.create_system of archives made on Unix-like systems
_BAD_TYPES = {stat.S_IFLNK: "a symbolic link", stat.S_IFCHR: "a character device", stat.S_IFBLK: "a block device",
              stat.S_IFIFO: "a FIFO", stat.S_IFSOCK: "a socket"}


class ArchiveError(ValueError):
    """The archive is unreadable or has an entry that must not be extracted."""


def entry_problem(info: zipfile.ZipInfo) -> str | None:
    """Why this entry must not be extracted, or None when it is a plain relative file or folder."""
    name = info.filename
    if not name:
        return "has an empty name"
    if any(ord(c) < 0x20 for c in name):
        return "has a control character in its name"
    if "\\" in name:
        return "has a backslash in its name (separators must be '/')"
    if name.startswith("/"):
        return "is an absolute path"
    if _DRIVE.match(name):
        return "starts with a drive letter"
    if ":" in name:
        return "has a ':' in its name (a device or an NTFS stream on Windows)"
    if ".." in name.split("/"):
        return "has a '..' component (it would land outside the extraction folder)"
    if info.create_system == _UNIX_CREATOR:
        kind = _BAD_TYPES.get(stat.S_IFMT(info.external_attr >> 16))
        if kind is not None:
            return f"is {kind}"
    return None


def _entries(path) -> list[zipfile.ZipInfo]:
    try:
        with zipfile.ZipFile(path) as zf:
            return zf.infolist()
    except FileNotFoundError:
        raise ArchiveError(f"archive {path} not found") from None
    except OSError as exc:
        raise ArchiveError(f"cannot read archive {path}: {exc.strerror or type(exc).__name__}") from None
    except (zipfile.BadZipFile, ValueError, EOFError):
        raise ArchiveError(f"cannot read archive {path}: not a zip archive") from None


def entry_problems(path) -> list[str]:
    """Every unsafe entry of the archive at ``path``, one line each (empty: safe to extract)."""
    problems, seen = [], set()
    for info in _entries(path):
        why = entry_problem(info)
        if why is None and info.filename in seen:
            why = "appears twice"
        seen.add(info.filename)
        if why is not None:
            problems.append(f"entry {info.filename!r} {why}")
    return problems


def check_archive(path) -> None:
    """Raise ArchiveError naming the archive and the first unsafe entry (module docstring)."""
    problems = entry_problems(path)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise ArchiveError(f"archive {path}: {problems[0]}{more}; refusing to extract it")


def extract(path, dest) -> Path:
    """Check the archive's entries, then extract it into ``dest``; returns ``dest``."""
    check_archive(path)
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    root = dest.resolve()
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            target = (root / info.filename).resolve()
            if target != root and root not in target.parents:   # a symlink already in dest, say
                raise ArchiveError(f"archive {path}: entry {info.filename!r} would be written outside {dest}")
            zf.extract(info, root)
    return dest


@contextlib.contextmanager
def temp_dir_env(folder):
    """TMPDIR set to ``folder`` while inside, then as it was (unset if it was unset); module docstring."""
    saved = os.environ.get("TMPDIR")
    os.environ["TMPDIR"] = str(folder)
    try:
        yield Path(folder)
    finally:
        if saved is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = saved
