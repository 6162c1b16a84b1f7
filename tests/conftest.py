"""Shared fixtures: FMUs built once per test session, the C host compiled once."""
from __future__ import annotations

import shutil
import sysconfig
from pathlib import Path

import pytest

from mrcosim.build import all_specs, build_all

HERE = Path(__file__).resolve().parent
SPECS = all_specs()
FMU_NAMES = sorted(SPECS)


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    """The Python flavour of every FMU (the pythonfmu runtime behind the FMI 2.0 guard)."""
    out = tmp_path_factory.mktemp("fmus")
    build_all(out, kind="python")
    return out


@pytest.fixture(scope="session")
def native_fmu_dir(tmp_path_factory) -> Path:
    """The native flavour of every FMU, binaries for linux64, win64 and darwin64 (cross-compiled once)."""
    out = tmp_path_factory.mktemp("fmus-native")
    build_all(out, kind="native")
    return out


@pytest.fixture(scope="session")
def fmu_dirs(fmu_dir, native_fmu_dir) -> dict[str, Path]:
    """kind -> folder with that kind's <Name>.fmu."""
    return {"python": fmu_dir, "native": native_fmu_dir}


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
