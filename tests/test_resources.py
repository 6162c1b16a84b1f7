"""Resources (issue 11): extracted FMU folders removed, no per-instance leak, a clean process exit.

- The master removes the folder fmpy extracts for every FMU instance when the run ends, also when
  it fails (conftest.py checks the same around the whole suite).
- An instantiate/free cycle of a Python-flavour FMU leaves no slave class, no module-dict reference
  and no sys.path entry behind (pythonfmu 0.7.0's class lookup, worked around in fmi_slave.py).
- A process that loaded and freed our FMUs exits cleanly: pythonfmu 0.7.0 touches its freed PyState
  after the exit handlers (worked around in native/fmi2_guard.c). The test makes the use-after-free
  deterministic with a preloaded ``operator delete`` that fills freed blocks with the 32-bit word 1:
  a read of the freed reference count then sees 1 and releases the block again through a garbage
  vtable, a segfault; without it the abort depends on the heap's state (4 of 7 runs in the issue).
"""
from __future__ import annotations

import gc
import inspect
import subprocess
import sys
import tempfile
import tracemalloc
from pathlib import Path

import pytest
from conftest import FMU_NAMES, extracted_fmu_folders

from mrcosim.master.run import run

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture
def private_tmp(tmp_path, monkeypatch) -> Path:
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def test_a_run_removes_the_folders_it_extracted(fmu_dir, private_tmp):
    result = run(SCENARIOS / "passive-linear.toml", overrides=["experiment.stop_time=0.05", "experiment.warmup=0.0"], fmu_dir=fmu_dir)
    assert result.complete
    assert extracted_fmu_folders(private_tmp) == []
    assert list(private_tmp.iterdir()) == []


def test_a_run_that_fails_in_initialization_removes_its_folders(fmu_dir, private_tmp):
    # an FMU-checked range fails before the first step (master.run.check_parameter_ranges), folders removed
    from mrcosim.master.cosim import ConfigurationError
    with pytest.raises(ConfigurationError, match="ms"):
        run(SCENARIOS / "passive-linear.toml",
            overrides=["experiment.stop_time=0.05", "experiment.warmup=0.0", "components.Vehicle.parameters.ms=-1.0"],
            fmu_dir=fmu_dir)
    assert list(private_tmp.iterdir()) == []


def test_a_run_that_fails_mid_run_removes_its_folders(fmu_dir, private_tmp):
    # the bump at 10 ms jacobi-transfer diverges mid-run (test_plausibility.py)
    result = run(SCENARIOS / "bump.toml", overrides=['experiment.coupling="jacobi-transfer"', "experiment.step=0.01",
                                                   "experiment.output_interval=0.01"], fmu_dir=fmu_dir)
    assert any(r.error and r.error.startswith("diverged at") for r in result.runs)
    assert list(private_tmp.iterdir()) == []


# ------------------------------------------------------------------ per-instance leak

def _cycle(md, folder, name):
    from fmpy.fmi2 import FMU2Slave
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.doStep(0.0, 1e-3)
    fmu.terminate()
    fmu.freeInstance()


@pytest.mark.alone   # the Python heap of the whole process is measured: other tests' objects count too
@pytest.mark.parametrize("name", ["Vehicle", "Road"])
def test_instantiate_free_cycles_leave_no_slave_class_behind(fmu_dir, tmp_path, name):
    """Measured through fmpy, 200 cycles of the Vehicle: before, 7.7 KB and one slave class per cycle;
    after, 2.8 KB (pythonfmu's own lists and strings of its class lookup) and no class."""
    from fmpy import extract, read_model_description
    path = str(fmu_dir / f"{name}.fmu")
    md = read_model_description(path)
    folder = extract(path, unzipdir=str(tmp_path / name))
    _cycle(md, folder, "leak")
    module_name = (Path(folder) / "resources" / "slavemodule.txt").read_text().strip()
    module = sys.modules[module_name]

    def slave_classes():
        gc.collect()
        return sum(1 for o in gc.get_objects() if isinstance(o, type) and o.__name__ == name
                   and o.__module__ == module_name)
    before = (slave_classes(), sys.getrefcount(module.__dict__), len(sys.path))
    tracemalloc.start()
    start = tracemalloc.take_snapshot()
    cycles = 40
    for _ in range(cycles):
        _cycle(md, folder, "leak")
    gc.collect()
    growth = sum(s.size_diff for s in tracemalloc.take_snapshot().compare_to(start, "filename")) / cycles
    tracemalloc.stop()
    assert (slave_classes(), sys.getrefcount(module.__dict__), len(sys.path)) == before
    assert growth < 5000, f"{growth:.0f} bytes per instantiate/free cycle"


# ------------------------------------------------------------------ clean exit

_EXIT_SCRIPT = """
import sys
from fmpy import extract, read_model_description
""" + inspect.getsource(_cycle) + """
for path in sys.argv[1:]:
    _cycle(read_model_description(path), extract(path), "exit")
print("freed", len(sys.argv) - 1)
"""

_POISON = r"""
#include <malloc.h>
#include <stddef.h>
#include <stdint.h>
/* operator delete that never frees and fills the block with the 32-bit word 1 (module docstring) */
static void poison(void *p) {
    if (!p) return;
    uint32_t *w = p;
    for (size_t i = 0, n = malloc_usable_size(p) / sizeof *w; i < n; i++) w[i] = 1u;
}
void _ZdlPv(void *p) { poison(p); }
void _ZdlPvm(void *p, size_t size) { (void)size; poison(p); }
"""


@pytest.fixture(scope="module")
def poisoned_delete(tmp_path_factory) -> Path:
    import shutil
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.fail("no C compiler on this machine: the exit test needs cc")
    folder = tmp_path_factory.mktemp("poison")
    (folder / "poison.c").write_text(_POISON)
    subprocess.run([cc, "-shared", "-fPIC", "-O1", "-Wall", "-Wextra", "-Werror", "-o", str(folder / "poison.so"),
                    str(folder / "poison.c")], check=True)
    return folder / "poison.so"


def _exit_run(fmu_dir, tmp_path, env_extra):
    import os
    env = dict(os.environ, **env_extra)
    env["TMPDIR"] = str(tmp_path)
    paths = [str(fmu_dir / f"{n}.fmu") for n in FMU_NAMES]
    return subprocess.run([sys.executable, "-c", _EXIT_SCRIPT, *paths], capture_output=True, text=True,
                          env=env, timeout=120)


def test_a_process_that_freed_fmus_exits_cleanly_with_freed_memory_poisoned(fmu_dir, tmp_path, poisoned_delete):
    proc = _exit_run(fmu_dir, tmp_path, {"LD_PRELOAD": str(poisoned_delete)})
    assert f"freed {len(FMU_NAMES)}" in proc.stdout, proc.stderr[-2000:]
    assert proc.returncode == 0, f"exit code {proc.returncode}: {proc.stderr[-2000:]}"


@pytest.mark.parametrize("attempt", range(3))
def test_a_process_that_freed_fmus_exits_cleanly(fmu_dir, tmp_path, attempt):
    proc = _exit_run(fmu_dir, tmp_path, {})
    assert proc.returncode == 0, f"exit code {proc.returncode}: {proc.stderr[-2000:]}"
    assert "corrupted" not in proc.stderr and "double free" not in proc.stderr
