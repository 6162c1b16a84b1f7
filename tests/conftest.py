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


SHARED_ENV = "MRCOSIM_TEST_SHARED"   # `make test`: one folder for both of its pytest passes (Makefile)


def _private_folder(folder: Path, what: str) -> None:
    """Fail unless ``folder`` is a real folder of this user's that no one else can write into or read."""
    info = folder.lstat()
    if not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid() or stat.S_IMODE(info.st_mode) & 0o077:
        pytest.fail(f"{folder}: {what} must be a folder of this user's, mode 0700 "
                    f"(mode {oct(stat.S_IMODE(info.st_mode))}, owner {info.st_uid})")


def _shared_folder(tmp_path_factory) -> Path:
    """A folder every pytest-xdist worker of this run shares, readable by this user only.

    Under xdist each worker's base temp dir is ``<run>/popen-gwN``; ``<run>`` (pytest's own per-run
    folder under a 0700 ``pytest-of-<user>``) is common to the workers. Serial runs use the base temp dir.
    ``make test`` names one folder for its parallel and its serial pass in MRCOSIM_TEST_SHARED (made by
    mktemp, removed after both), so that the serial pass does not build every FMU again.
    Nothing in it is trusted that another user could have put there: it must be ours, a real folder, 0700.
    """
    given = os.environ.get(SHARED_ENV)
    if given:
        root = Path(given)
        if not root.is_absolute() or not root.is_dir():
            pytest.fail(f"{SHARED_ENV}={given!r}: must name an existing folder by its absolute path")
        _private_folder(root, SHARED_ENV)
    else:
        base = tmp_path_factory.getbasetemp()
        root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    folder = root / "fmus-shared"
    folder.mkdir(mode=0o700, exist_ok=True)
    _private_folder(folder, "the shared FMU folder")
    return folder


def _built_once(tmp_path_factory, kind: str, build=None) -> Path:
    """Every FMU of ``kind``, built once per test run however many xdist workers ask.

    One lock per FMU: a worker first builds the FMUs no other worker is building, then waits for the
    others' (two workers that start on the same kind build half of it each, instead of one waiting for
    the whole build). ``build(out, name)`` defaults to ``build_all``: the worker that comes second to an
    FMU runs the same build, which finds every binary's build key matching (build.py
    ``_previous_binaries``) and so compiles nothing; its archive is the same bytes, put in place by one
    rename.
    """
    from filelock import FileLock, Timeout
    build = build or (lambda out, name: build_all(out, [name], kind=kind))
    shared = _shared_folder(tmp_path_factory)
    out = shared / kind
    todo = list(FMU_NAMES)
    for wait in (False, True):
        for name in list(todo):
            try:
                with FileLock(str(shared / f"{kind}-{name}.lock"), timeout=-1 if wait else 0):
                    build(out, name)
            except Timeout:
                continue
            todo.remove(name)
    return out


def _fmi3_build_once(out: Path, name: str) -> None:
    """build_fmi3 compiles every binary anew (no build keys): under the FMU's lock, the worker that comes
    second finds the marker the first one wrote after its archive was in place, and builds nothing."""
    done = out / f".{name}.built"
    if not done.is_file():
        build_versions(out, [name], kind="native", fmi="3", platforms=("x86_64-linux",))
        done.touch()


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
    return _built_once(tmp_path_factory, "native-fmi3", _fmi3_build_once)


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


# ------------------------------------------------------------------ the order of the xdist work units

# Seconds each test module costs in the parallel pass of `make test` (setup, call and teardown of its
# tests, summed), the modules of 20 s or more; the others count DEFAULT_TEST_SECONDS a test, their mean
# in the same run. Only the order of handing out modules comes from these, never a result: a stale or
# missing figure costs balance, not correctness (tests/test_suite_order.py fails on a module that is
# gone). From one parallel pass of 05ac354 at a load average of 12-19 (59 min; only the ratios count):
# `pytest -n 2 --dist loadscope -m "not slow and not alone" --junitxml=run.xml`, then
# `python tools/test_costs.py run.xml --table`.
MODULE_SECONDS: dict[str, float] = {
    "tests/test_sweep.py": 689, "tests/test_native_fmus.py": 614, "tests/test_native_sanitize.py": 545,
    "tests/test_convergence.py": 478, "tests/test_reference.py": 419, "tests/test_paper_reproduction.py": 266,
    "tests/test_fmi3_me.py": 262, "tests/test_output_safety.py": 214, "tests/test_fmi3_native.py": 213,
    "tests/test_build_cli.py": 194, "tests/test_identify.py": 167, "tests/test_me_hosts.py": 158,
    "tests/test_golden.py": 156, "tests/test_property.py": 148, "tests/test_passive_linear_spectral.py": 139,
    "tests/test_bench.py": 136, "tests/test_compliance.py": 134, "tests/test_validate_any.py": 133,
    "tests/test_cengine.py": 132, "tests/test_source_fmu.py": 120, "tests/test_physics_control.py": 114,
    "tests/test_master.py": 111, "tests/test_engines.py": 106, "tests/test_native_me.py": 89,
    "tests/test_tune.py": 88, "tests/test_exchange.py": 87, "tests/test_hosts.py": 79,
    "tests/test_fmus.py": 76, "tests/test_sweep_output.py": 65, "tests/test_rig.py": 61,
    "tests/test_road_clock.py": 61, "tests/test_resources.py": 51, "tests/test_scenarios.py": 51,
    "tests/test_leftovers.py": 39, "tests/test_ssd_bindings.py": 38, "tests/test_native_binaries.py": 35,
    "tests/test_physics_damper.py": 35, "tests/test_sweep_trust.py": 34, "tests/test_physics_road.py": 32,
    "tests/test_me_loop.py": 30, "tests/test_native_parity.py": 30, "tests/test_plot.py": 28,
    "tests/test_master_plan.py": 26, "tests/test_sweep_reuse.py": 23, "tests/test_layers.py": 23,
    "tests/test_native_physics_damper.py": 22, "tests/test_plausibility.py": 22,
}
DEFAULT_TEST_SECONDS = 0.19


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config, log):
    """``--dist loadscope`` with the costliest modules handed out first.

    xdist's own order is by number of tests, so a module of few costly tests (tools/bench.py's smoke
    test, the property tests, the convergence study's fixtures) came last and ran alone on one worker
    while the other had nothing left: the longest-first order ends both workers at about the same time.
    """
    if config.getvalue("dist") != "loadscope":
        return None
    from xdist.scheduler import LoadScopeScheduling

    class CostliestFirst(LoadScopeScheduling):
        def _assign_work_unit(self, node):
            # the queue is complete when the first unit is handed out (LoadScopeScheduling.schedule)
            if not getattr(self, "_ordered", False):
                units = sorted(self.workqueue.items(), key=lambda unit: -scope_seconds(*unit))
                self.workqueue.clear()
                self.workqueue.update(units)
                self._ordered = True
            super()._assign_work_unit(node)

    return CostliestFirst(config, log)


def scope_seconds(scope: str, tests: dict) -> float:
    """What a loadscope work unit (a module, or a class in one) is expected to cost."""
    module = scope.split("::", 1)[0]
    return MODULE_SECONDS.get(module, DEFAULT_TEST_SECONDS * len(tests))
