"""Shared fixtures: FMUs built once per test session, the C host compiled once."""
from __future__ import annotations

import os
import shutil
import stat
import sys
import sysconfig
import tempfile
from pathlib import Path

import pytest

from mrcosim.build import all_specs, build_all
from mrcosim.build_fmi3 import build_versions

HERE = Path(__file__).resolve().parent
SPECS = all_specs()
FMU_NAMES = sorted(SPECS)


def _shared_folder(tmp_path_factory) -> Path:
    """A folder every pytest-xdist worker of this run shares, readable by this user only.

    Under xdist each worker's base temp dir is ``<run>/popen-gwN``; ``<run>`` (pytest's own per-run
    folder under a 0700 ``pytest-of-<user>``) is common to the workers. Serial runs use the base temp dir.
    Nothing in it is trusted that another user could have put there: it must be ours, a real folder, 0700.
    """
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    folder = root / "fmus-shared"
    folder.mkdir(mode=0o700, exist_ok=True)
    info = folder.lstat()
    if not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid() or stat.S_IMODE(info.st_mode) & 0o077:
        pytest.fail(f"{folder}: the shared FMU folder must be a folder of this user's, mode 0700 "
                    f"(mode {oct(stat.S_IMODE(info.st_mode))}, owner {info.st_uid})")
    return folder


def _built_once(tmp_path_factory, kind: str) -> Path:
    """Every FMU of ``kind``, built once per test run however many xdist workers ask.

    The first worker builds under the lock; the next one runs the same build, which finds every binary's
    build key matching (build.py ``_previous_binaries``) and so compiles nothing; its archives are the
    same bytes, each put in place by one rename.
    """
    from filelock import FileLock
    shared = _shared_folder(tmp_path_factory)
    out = shared / kind
    with FileLock(str(shared / f"{kind}.lock")):
        build_all(out, kind=kind)
    return out


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    """The Python flavour of every FMU (the pythonfmu runtime behind the FMI 2.0 guard)."""
    return _built_once(tmp_path_factory, "python")


@pytest.fixture(scope="session")
def native_fmu_dir(tmp_path_factory) -> Path:
    """The native flavour of every FMU, binaries for linux64, win64 and darwin64 (cross-compiled once)."""
    return _built_once(tmp_path_factory, "native")


@pytest.fixture(scope="session")
def native_fmi3_fmu_dir(tmp_path_factory) -> Path:
    """The native flavour as FMI 3.0 co-simulation, x86_64-linux binaries only (every tuple: the
    slow tests of tests/test_fmi3_native.py and its build --fmi 3 test of one FMU)."""
    out = tmp_path_factory.mktemp("fmus-native-fmi3")
    build_versions(out, kind="native", fmi="3", platforms=("x86_64-linux",))
    return out


@pytest.fixture(scope="session")
def fmu_dirs(fmu_dir, native_fmu_dir) -> dict[str, Path]:
    """kind -> folder with that kind's <Name>.fmu."""
    return {"python": fmu_dir, "native": native_fmu_dir}


@pytest.fixture
def own_tmpdir(tmp_path, monkeypatch) -> Path:
    """A TMPDIR of the test's own (child processes, and tempfile in this one): what is left there, was left."""
    folder = tmp_path / "tmpdir"
    folder.mkdir()
    monkeypatch.setenv("TMPDIR", str(folder))
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


@pytest.fixture(scope="session")
def c_host(tmp_path_factory) -> Path:
    # src/mrcosim/native/fmu_host.c: `mrcosim validate` compiles and runs it too
    from mrcosim.exchange.compliance import compile_c_host
    if (shutil.which("cc") or shutil.which("gcc")) is None:
        pytest.fail("no C compiler on this machine: the non-Python host test needs cc")
    return compile_c_host(tmp_path_factory.mktemp("c_host"))


@pytest.fixture(scope="session")
def libpython_env() -> dict:
    """Environment for a non-Python host: where the dynamic loader finds libpython."""
    import os
    env = dict(os.environ)
    libdir = sysconfig.get_config_var("LIBDIR")
    env["LD_LIBRARY_PATH"] = libdir + (":" + env["LD_LIBRARY_PATH"] if env.get("LD_LIBRARY_PATH") else "")
    return env


def extracted_fmu_folders(root: Path) -> list[str]:
    """Folders directly under ``root`` that hold an extracted FMU (fmpy's extract(): modelDescription.xml)."""
    return sorted(p.name for p in Path(root).iterdir() if p.is_dir() and (p / "modelDescription.xml").is_file())


def _model_name(folder: Path) -> str:
    import re
    head = (folder / "modelDescription.xml").read_text(encoding="utf-8", errors="replace")[:2000]
    match = re.search(r'modelName="([^"]*)"', head)
    return match.group(1) if match else "?"


@pytest.fixture(scope="session", autouse=True)
def no_extracted_fmus_left_behind():
    """The suite leaves no extracted FMU in the temp dir (issue 11: one make test left 588 folders, 599 MB).

    The session's temp dir is a private folder (also for subprocesses, through TMPDIR), so that other
    processes on the machine do not count; at the end it must hold no extracted FMU.
    """
    private = Path(tempfile.mkdtemp(prefix="mrcosim-test-tmp-"))
    saved_dir, saved_env = tempfile.tempdir, os.environ.get("TMPDIR")
    tempfile.tempdir = str(private)
    os.environ["TMPDIR"] = str(private)
    try:
        yield private
        left = extracted_fmu_folders(private)
        models = sorted({_model_name(private / name) for name in left})
        assert not left, f"{len(left)} extracted FMU folder(s) left in the temp dir: {left[:10]} (models {models})"
    finally:
        tempfile.tempdir = saved_dir
        if saved_env is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = saved_env
        if list(private.glob("pymp-*")) and "multiprocessing.util" in sys.modules:
            # multiprocessing removes its pymp-* folder at exit (priority -100): remove ours after it
            from multiprocessing import util
            util.Finalize(None, shutil.rmtree, args=(str(private),), kwargs={"ignore_errors": True},
                          exitpriority=-200)
        else:
            shutil.rmtree(private, ignore_errors=True)
