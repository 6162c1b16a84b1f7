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

It also bounds what the archive expands to, from the sizes its central
directory declares (Python's zipfile never writes more than an entry
declares: a lying entry fails its CRC check instead): at most ``MAX_ENTRIES``
entries, ``MAX_TOTAL`` bytes in all (our FMUs expand to about 1 MB, an SSP's
nested FMUs are extracted one by one, each checked again), and, once it
expands to more than ``RATIO_FLOOR``, at most ``MAX_RATIO`` times its
compressed size, and so is each entry of more than ``ENTRY_RATIO_FLOOR`` (a
bomb hidden beside real content); a 1.7 MB zip bomb that expands to 1 GiB is
refused before a byte is written.

``extract(path, dest)`` checks first, then extracts into ``dest`` (created if
missing) and returns it; on any failure (a full disk, a corrupt entry) what it
wrote is removed and the error is one ``ArchiveError`` line naming the archive.
It checks the entries it read from the same open archive it extracts from, so
what is checked is what is written. ``only`` (a tuple of entry names and of
folder prefixes ending in ``/``) extracts those entries alone, after every
entry of the archive, extracted or not, was checked: a run needs an FMU's
modelDescription.xml, its binaries for this platform and its resources, not
the other platforms' binaries, its sources and documentation (issue 17).
``extract_temp(path)`` does the same into a new ``scratch_dir`` (what
``fmpy.extract`` did: every extraction of the project goes through here).
``entry_problems(path)`` gives every unsafe entry as text (for ``mrcosim
validate``, which reports all of them) instead of raising at the first.

Messages name entries with ``repr`` so that control characters cannot forge
the output; they never show the content of any file.

``temp_dir_env(folder)``: while inside, the environment's TMPDIR is
``folder``, restored afterwards, for what unpacks into the temp dir of its own
accord and never cleans up (libcosim unpacks every FMU there) or hands the
variable to processes it spawns (Dask's worker processes): give it a folder of
its own and remove that folder afterwards. Python's own ``tempfile`` caches
its directory at first use and does not see the change.

``scratch_dir(prefix)``: a new private folder ``<TMPDIR>/<prefix>*`` (the
engine's workers, the container engine, libcosim, extracted FMUs and SSPs) that records its owner in
``.mrcosim-owner.json``: pid, the process's start time (a pid can be reused)
and the user. Each call first removes the folders of that prefix whose
process is gone, which a ``kill -9`` left behind: only folders of this user
(the folder's owner and the note agree), never one whose process still runs
(same pid, same start time), never one without a readable note.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import re
import shutil
import stat
import tempfile
import zipfile
import zlib
from pathlib import Path

_DRIVE = re.compile(r"^[A-Za-z]:")
_CONTROL = re.compile(r"[\x00-\x1f]")
_UNIX_CREATOR = 3   # ZipInfo.create_system of archives made on Unix-like systems
_BAD_TYPES = {stat.S_IFLNK: "a symbolic link", stat.S_IFCHR: "a character device", stat.S_IFBLK: "a block device",
              stat.S_IFIFO: "a FIFO", stat.S_IFSOCK: "a socket"}


MAX_ENTRIES = 65_536
MAX_TOTAL = 1 << 29          # 512 MiB expanded
MAX_RATIO = 100              # expanded / compressed, over the whole archive
RATIO_FLOOR = 1 << 24        # 16 MiB: an archive expanding to less cannot fill a disk, whatever its ratio
ENTRY_RATIO_FLOOR = 1 << 20  # 1 MiB: a smaller entry may compress as well as it likes (text, tables of zeros)


class ArchiveError(ValueError):
    """The archive is unreadable or has an entry that must not be extracted."""


def entry_problem(info: zipfile.ZipInfo) -> str | None:
    """Why this entry must not be extracted, or None when it is a plain relative file or folder."""
    name = info.filename
    if not name:
        return "has an empty name"
    if _CONTROL.search(name):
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
    with _open(path) as zf:
        return zf.infolist()


def read_archive(path) -> bytes:
    """The bytes of the archive at ``path`` (to hash and extract the same bytes); ArchiveError as ``_open``."""
    try:
        with open(path, "rb") as f:
            return f.read()
    except FileNotFoundError:
        raise ArchiveError(f"archive {path} not found") from None
    except OSError as exc:
        raise ArchiveError(f"cannot read archive {path}: {exc.strerror or type(exc).__name__}") from None


def _open(path, data: bytes | None = None) -> zipfile.ZipFile:
    """The archive (``data``: its bytes, read before) opened for reading; ArchiveError (one line naming it) if
    it cannot be read as a zip."""
    try:
        return zipfile.ZipFile(path if data is None else io.BytesIO(data))
    except FileNotFoundError:
        raise ArchiveError(f"archive {path} not found") from None
    except OSError as exc:
        raise ArchiveError(f"cannot read archive {path}: {exc.strerror or type(exc).__name__}") from None
    except (zipfile.BadZipFile, ValueError, EOFError):
        raise ArchiveError(f"cannot read archive {path}: not a zip archive") from None


def _mib(n: int) -> str:
    return f"{n / (1 << 20):.1f} MiB" if n >= 1 << 20 else f"{n / 1024:.1f} KiB"


def _ratio(what: str, size: int, packed: int) -> str:
    return (f"{what} expands {size / max(packed, 1):.0f} times (to {_mib(size)} from {_mib(packed)}), more than "
            f"the bound of {MAX_RATIO} times")


def size_problem(infos: list[zipfile.ZipInfo]) -> str | None:
    """Why the archive must not be extracted for its size (module docstring), or None."""
    if len(infos) > MAX_ENTRIES:
        return f"has {len(infos):,} entries, more than the bound of {MAX_ENTRIES:,}"
    total = sum(i.file_size for i in infos)
    packed = sum(i.compress_size for i in infos)
    if total > MAX_TOTAL:
        return f"expands to {_mib(total)}, more than the bound of {_mib(MAX_TOTAL)}"
    if total > RATIO_FLOOR and total > MAX_RATIO * max(packed, 1):
        return _ratio("it", total, packed)
    bomb = next((i for i in infos if i.file_size > ENTRY_RATIO_FLOOR and i.file_size > MAX_RATIO * i.compress_size),
                None)
    return None if bomb is None else _ratio(f"entry {bomb.filename!r}", bomb.file_size, bomb.compress_size)


def entry_problems(path) -> list[str]:
    """Every unsafe entry of the archive at ``path``, one line each, and its size if unbounded (empty: safe
    to extract)."""
    return _problems(_entries(path))


def _problems(infos: list[zipfile.ZipInfo]) -> list[str]:
    size = size_problem(infos)
    problems, seen = [size] if size else [], set()
    for info in infos:
        why = entry_problem(info)
        if why is None and info.filename in seen:
            why = "appears twice"
        seen.add(info.filename)
        if why is not None:
            problems.append(f"entry {info.filename!r} {why}")
    return problems


def check_archive(path) -> None:
    """Raise ArchiveError naming the archive and the first unsafe entry (module docstring)."""
    _refuse(path, entry_problems(path))


def _refuse(path, problems: list[str]) -> None:
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise ArchiveError(f"archive {path}: {problems[0]}{more}; refusing to extract it")


def _wanted(name: str, only: tuple[str, ...]) -> bool:
    return any(name == o or (o.endswith("/") and name.startswith(o)) for o in only)


def extract(path, dest, only: tuple[str, ...] | None = None, data: bytes | None = None) -> Path:
    """Check the archive's entries and size, then extract it (``only``: those entries; module docstring) into
    ``dest``; returns ``dest``. ``data``: the archive's bytes, read before (``read_archive``), extracted
    instead of what the file holds now. On failure nothing it wrote is left (``dest`` itself goes if this
    call created it)."""
    with _open(path, data) as zf:
        infos = zf.infolist()
        _refuse(path, _problems(infos))
        if only is not None:
            infos = [i for i in infos if _wanted(i.filename, only)]
        return _extract(zf, infos, path, Path(dest))


def _extract(zf: zipfile.ZipFile, infos: list[zipfile.ZipInfo], path, dest: Path) -> Path:
    created = not dest.exists()
    before = None
    new: list[Path] = []   # what this call made, parents before children
    try:
        dest.mkdir(parents=True, exist_ok=True)
        before = _plain_private(dest)
        root = dest.resolve()
        if before is not None:
            # Nothing in dest can lead elsewhere (no other user can write there, plain files only), the names
            # are checked and zipfile writes no links: the per-entry resolve below, a third of the cost of
            # extracting an FMU, can only find what it finds here (issue 17).
            for info in infos:
                zf.extract(info, root)
        else:
            for info in infos:
                target = (root / info.filename).resolve()
                if target != root and root not in target.parents:   # a symlink already in dest, say
                    raise ArchiveError(f"archive {path}: entry {info.filename!r} would be written outside "
                                       f"{dest}")
                new += [p for p in [*reversed(target.relative_to(root).parents), target.relative_to(root)]
                        if p != Path(".") and not (root / p).exists()]
                zf.extract(info, root)
    except BaseException as exc:
        if created:
            shutil.rmtree(dest, ignore_errors=True)
        elif before is not None:   # all that is not one of the plain files found there is this call's
            for name in set(os.listdir(dest)) - before:
                _remove(dest / name)
        else:
            for rel in reversed(new):
                _remove(root / rel)
        if isinstance(exc, OSError):
            raise ArchiveError(f"cannot extract archive {path} into {dest}: "
                               f"{exc.strerror or type(exc).__name__}") from None
        if isinstance(exc, (zipfile.BadZipFile, EOFError, zlib.error)):
            raise ArchiveError(f"cannot extract archive {path}: {exc}") from None
        raise
    return dest


def _plain_private(folder: Path) -> set[str] | None:
    """The names in ``folder`` if no other user can write in it (this user's, not a link, no group or other
    write bit) and it holds regular files only (no folder or link an entry could be written through); else None."""
    try:
        st = os.lstat(folder)
        if not stat.S_ISDIR(st.st_mode) or st.st_uid != _uid() or st.st_mode & 0o022:
            return None
        names = os.listdir(folder)
        if not all(stat.S_ISREG(os.lstat(folder / n).st_mode) for n in names):
            return None
    except OSError:
        return None
    return set(names)


def extract_temp(path, prefix: str = "mrcosim-fmu-", only: tuple[str, ...] | None = None, data: bytes | None = None,
                 inside: Path | None = None) -> Path:
    """``extract`` into a new scratch folder (``scratch_dir``: a kill -9's is removed later; this one is
    removed again if the extraction fails); returns it. ``inside``: a new private folder in that folder
    instead (a scratch folder holding several extractions: master/unpacked.py)."""
    folder = Path(tempfile.mkdtemp(prefix=prefix, dir=inside)) if inside is not None else scratch_dir(prefix)
    try:
        return extract(path, folder, only, data)
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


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


OWNER_NOTE = ".mrcosim-owner.json"
_uid = getattr(os, "getuid", lambda: 0)   # no users to tell apart where there is no getuid


def _start_time(pid: int) -> float | None:
    """When process ``pid`` started (s since the epoch), None if there is no such process."""
    import psutil
    try:
        return psutil.Process(pid).create_time()
    except psutil.NoSuchProcess:
        return None
    except psutil.Error:   # exists, but cannot be read: treat as alive
        return -1.0


def _stale(folder: Path) -> bool:
    """A scratch folder of this user whose process is gone (module docstring)."""
    try:
        if folder.is_symlink() or not folder.is_dir() or folder.stat().st_uid != _uid():
            return False
        note = json.loads((folder / OWNER_NOTE).read_text(encoding="utf-8"))
        pid, uid, started = int(note["pid"]), int(note["uid"]), float(note["started"])
    except (OSError, ValueError, KeyError, TypeError):
        return False
    if uid != _uid():
        return False
    now = _start_time(pid)
    return now is None or (now >= 0 and abs(now - started) > 0.01)


def scratch_dir(prefix: str) -> Path:
    """A new temporary folder that names its owner; removes the folders of ``prefix`` that killed
    processes left (module docstring)."""
    base = Path(tempfile.gettempdir())
    with contextlib.suppress(OSError):
        for folder in base.glob(f"{prefix}*"):
            if _stale(folder):
                shutil.rmtree(folder, ignore_errors=True)
    folder = Path(tempfile.mkdtemp(prefix=prefix))
    try:
        import getpass
        try:
            user = getpass.getuser()
        except (KeyError, OSError):
            user = ""
        (folder / OWNER_NOTE).write_text(json.dumps({"pid": os.getpid(), "uid": _uid(), "user": user,
                                                     "started": _start_time(os.getpid())}), encoding="utf-8")
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    return folder
