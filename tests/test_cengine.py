"""The compiled engine (master/cengine.py, native/engine/engine.c): the Python master's numbers and errors.

Oracle: the Python master itself (``experiment.engine = "master"``), run on the same FMUs: every golden
entry (every scenario, coupling and step multiples, every output of every FMU at every step) with the
native FMUs, compared with ``np.array_equal``; tests/test_golden.py compares both engines with the
goldens files on the Python flavour. Then the errors (an FMU's failure, a divergence: same message, same
rows kept), Ctrl-C, an FMU that is not ours, and the library's trust rules (digest, private cache).
"""
from __future__ import annotations

import importlib
import os
import signal
import threading
from pathlib import Path

import numpy as np
import pytest

from mrcosim.master import cengine
from mrcosim.master.run import RunInterrupted, run

from test_golden import RUNS, _id, make_golden   # the goldens' entries and their runner (tools/make_golden.py)

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture(scope="module", autouse=True)
def engine_loads():
    assert cengine.available() is None, cengine.available()   # no silent fallback in these tests


def _same(a: dict, b: dict) -> list[str]:
    assert sorted(a) == sorted(b)
    return [k for k in a if np.asarray(a[k]).shape != np.asarray(b[k]).shape or not np.array_equal(a[k], b[k])]


@pytest.mark.parametrize("entry", RUNS, ids=_id)
def test_the_compiled_engine_gives_the_python_masters_bits_on_the_native_fmus(entry, native_fmu_dir):
    compiled = make_golden.compute(*entry, native_fmu_dir, engine="compiled")
    master = make_golden.compute(*entry, native_fmu_dir, engine="master")
    assert not _same(compiled, master), _same(compiled, master)[:8]
    assert len(compiled) > 3 and any(np.ptp(v) > 0 for k, v in compiled.items() if np.ndim(v) and "time" not in k)


def _both(path, overrides, fmu_dir):
    out = []
    for engine in ("compiled", "master"):
        out.append(run(path, overrides=overrides + [f'experiment.engine="{engine}"'], fmu_dir=fmu_dir).runs)
    return out


def test_an_fmu_failure_gives_the_masters_message_and_rows(native_fmu_dir):
    # the Vehicle refuses a state that left its bounds (tests/test_master.py, DIVERGE), checks off
    overrides = ['components.Damper.parameters."linear.c"=2e5', "components.Vehicle.parameters.max_internal_step=1.0",
                 "experiment.stop_time=1.0", "experiment.warmup=0.0", "experiment.check_plausibility=false"]
    (mine,), (theirs,) = _both(SCENARIOS / "passive-linear.toml", overrides, native_fmu_dir)
    assert not mine.complete and mine.error == theirs.error and "FMU 'Vehicle'" in mine.error
    assert not _same(mine.columns, theirs.columns) and mine.columns["time"].size > 100


def test_a_divergence_gives_the_masters_message_and_rows(native_fmu_dir):
    overrides = ['experiment.coupling="jacobi-transfer"', "experiment.step=0.01", "experiment.output_interval=0.01"]
    mine, theirs = _both(SCENARIOS / "bump.toml", overrides, native_fmu_dir)
    diverged = [r for r in mine if not r.complete]
    assert diverged and diverged[0].error.startswith("diverged at t = ")
    for a, b in zip(mine, theirs):
        assert (a.complete, a.error, a.kpis) == (b.complete, b.error, b.kpis)
        assert not _same(a.columns, b.columns)


def test_the_checks_read_what_the_recorder_does_not_record(native_fmu_dir):
    # record nothing of the Vehicle: every bound is checked by the checks' own reads in C
    overrides = ['experiment.coupling="jacobi-transfer"', "experiment.step=0.01", "experiment.output_interval=0.01",
                 'record=["Controller.current"]']
    mine, theirs = _both(SCENARIOS / "bump.toml", overrides, native_fmu_dir)
    assert [r.error for r in mine] == [r.error for r in theirs] and any(not r.complete for r in mine)
    for a, b in zip(mine, theirs):
        assert not _same(a.columns, b.columns)


@pytest.mark.parametrize("coupling", ["jacobi", "gauss-seidel", "jacobi-transfer", "sequential-transfer"])
def test_third_party_fmus_run_on_the_compiled_engine(coupling):
    folder = ROOT.parent / "shared" / "hosts" / "reference-fmus" / "2.0"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent (the Reference-FMUs corpus)")
    from mrcosim.master.cosim import CoSimulation, Recorder, run_loop
    from mrcosim.master.ssp import Component, Connection, SystemStructure
    # the ball's height through Feedthrough, with a linear transformation on the way
    system = SystemStructure("ball", (Component("Ball", "BouncingBall.fmu"), Component("Through", "Feedthrough.fmu")),
                             (Connection("Ball", "h", "Through", "Float64_continuous_input", 2.0, 1.0),))
    results = []
    for engine in ("compiled", "master"):
        cosim = CoSimulation(system, {"Ball": folder / "BouncingBall.fmu", "Through": folder / "Feedthrough.fmu"},
                             {}, 0.01, coupling=coupling, stop_time=3.0)
        if engine == "compiled":
            from mrcosim.master.cengine import run_compiled
            cosim.compiled = run_compiled
        recorder = Recorder([("Ball", "h"), ("Ball", "v"), ("Through", "Float64_continuous_output")], 1)
        run_loop(cosim, recorder, 300)
        results.append(recorder.columns())
    assert not _same(*results)
    assert np.ptp(results[0]["Ball.h"]) > 0.5 and np.ptp(results[0]["Through.Float64_continuous_output"]) > 1.0


def test_ctrl_c_stops_the_compiled_engine_at_a_communication_point(native_fmu_dir, monkeypatch):
    master_run = importlib.import_module("mrcosim.master.run")   # the module (the package exports run())
    real = master_run.run_loop

    def run_loop(cosim, recorder, n_steps, progress=None):   # SIGINT 0.3 s into the stepping
        threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT)).start()
        return real(cosim, recorder, n_steps, progress)
    monkeypatch.setattr(master_run, "run_loop", run_loop)
    with pytest.raises(RunInterrupted) as info:
        run(SCENARIOS / "passive-linear.toml", overrides=["experiment.stop_time=600.0"], fmu_dir=native_fmu_dir)
    (r,) = info.value.result.runs
    assert not r.complete and r.error.startswith("interrupted by the user at t = "), r.error
    t = float(r.error.split("t = ")[1].split(" s")[0])
    assert 0 < t < 600.0
    # the rows of t_0 ... t_k-1 kept: the stop came at t_k, between two macro steps
    assert r.columns["time"].size == round(t / 1e-3) and r.columns["time"][-1] == pytest.approx(t - 1e-3)


def test_where_the_engine_cannot_load_one_line_says_so_and_the_master_runs(native_fmu_dir, monkeypatch, capsys):
    overrides = ["experiment.seeds=[2]", "experiment.stop_time=0.2", "experiment.warmup=0.0"]
    want = run(SCENARIOS / "paper-table4.toml", overrides=overrides + ['experiment.engine="master"'],
               fmu_dir=native_fmu_dir)
    monkeypatch.setattr(cengine, "_LIBRARY", [cengine.EngineUnavailable("cannot build the compiled engine: test")])
    monkeypatch.setattr(cengine, "_SAID", [])
    got = run(SCENARIOS / "paper-table4.toml", overrides=overrides, fmu_dir=native_fmu_dir)
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["mrcosim: cannot build the compiled engine: test; running the Python master instead"]
    for a, b in zip(got.runs, want.runs):
        assert not _same(a.columns, b.columns) and a.kpis == b.kpis


def test_a_library_that_does_not_match_its_digest_is_not_loaded(tmp_path):
    built = cengine.build_engine(tmp_path)
    assert cengine._verified_bytes(built) == built.read_bytes()
    data = bytearray(built.read_bytes())
    data[len(data) // 2] ^= 0xFF
    built.write_bytes(bytes(data))
    with pytest.raises(cengine.EngineUnavailable, match=r"does not match its digest .*\.sha256; not loaded"):
        cengine._verified_bytes(built)


def test_the_same_source_builds_the_same_bytes(tmp_path):
    a = cengine.build_engine(tmp_path / "a")
    b = cengine.build_engine(tmp_path / "b")
    assert a.name == b.name == cengine.library_name() and a.read_bytes() == b.read_bytes()


def test_the_private_cache_is_made_0700_and_a_symlinked_one_is_refused(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    folder = cengine.private_cache()
    assert folder == tmp_path / "cache" / "mrcosim" / "engine"
    assert folder.stat().st_mode & 0o777 == 0o700
    os.chmod(folder, 0o777)
    assert cengine.private_cache().stat().st_mode & 0o777 == 0o700   # ours, made private again
    elsewhere = tmp_path / "shared"
    elsewhere.mkdir()
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "other"))
    (tmp_path / "other" / "mrcosim").mkdir(parents=True)
    (tmp_path / "other" / "mrcosim" / "engine").symlink_to(elsewhere)
    with pytest.raises(cengine.EngineUnavailable, match="not a folder"):
        cengine.private_cache()
