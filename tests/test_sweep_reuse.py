"""A worker writes and extracts a bundle once, not once per point, without trusting the disk (issue 17 item 3).

``point.worker_folder``: a private folder (0700, ``mkdtemp`` by this process) per (process, thread, bundle),
each file read back against its SHA-256 and each FMU extracted once; reused only while it is the directory
this process made, removed at the engine's close. ``check_parameter_ranges`` runs once per distinct
(component, FMU, values) on a worker. Everything here runs in this process (points of 0.5 s, as in
test_sweep_trust.py); the same code runs on the LocalCluster's workers through ``cluster.BundleFolders``.
"""
from __future__ import annotations

import dataclasses
import os
import shutil
import stat
import sys
from pathlib import Path

import pytest

from mrcosim.sweep import point as point_module
from mrcosim.sweep.engine import Engine
from mrcosim.sweep.point import run_point

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from test_sweep import MS, sweep_file, sweep_tasks  # noqa: E402


@pytest.fixture(scope="module")
def points(fmu_dir, tmp_path_factory):
    """Three points of one bundle (two body masses and a mass the Vehicle FMU refuses) and their bundle."""
    return sweep_tasks(sweep_file(tmp_path_factory.mktemp("reuse"), cases=["passive"], seeds=[2],
                                  grid={MS: [400.0, 410.0, -1.0]}), fmu_dir)


@pytest.fixture(scope="module")
def fresh(points):
    """The KPIs of each point with a folder of its own per point (no reuse): what reuse must reproduce."""
    tasks, bundle = points
    return [run_point(task, bundle) for task in tasks]


@pytest.fixture
def reusing(tmp_path, monkeypatch):
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    point_module.reuse_worker_folders()
    yield tmp_path
    point_module.release_worker_folders()


def _folders(tmp: Path) -> list[Path]:
    return sorted(tmp.glob("mrcosim-worker-*"))


def test_points_of_a_bundle_share_one_private_folder_and_give_the_same_kpis(points, fresh, reusing):
    tasks, bundle = points
    results = [run_point(task, bundle) for task in tasks[:2]]
    assert [r["kpis"] for r in results] == [r["kpis"] for r in fresh[:2]]
    assert all(r["status"] == "ok" for r in results)
    folder, = _folders(reusing)
    assert stat.S_IMODE(os.lstat(folder).st_mode) == 0o700
    assert (folder / "fmus" / "Vehicle.fmu" / "modelDescription.xml").is_file()   # extracted once, beside
    assert sorted(p.name for p in (folder / "files").iterdir()) == sorted(name for name, _ in bundle.files)


def test_a_refused_value_still_fails_after_other_values_passed(points, fresh, reusing):
    tasks, bundle = points
    assert run_point(tasks[0], bundle)["status"] == "ok"
    bad = run_point(tasks[2], bundle)
    assert bad["status"] == "failed" and bad["error"] == fresh[2]["error"]
    assert "checked before any run started" in bad["error"]


def test_the_range_check_runs_once_per_distinct_parameter_set(points, reusing, monkeypatch):
    import importlib
    run_module = importlib.import_module("mrcosim.master.run")   # the package exports the function as ``run``
    tasks, bundle = points
    calls = []
    real = run_module.check_parameter_ranges

    def counting(plans, checked=None):
        before = len(checked)
        real(plans, checked)
        calls.append(len(checked) - before)
    monkeypatch.setattr(run_module, "check_parameter_ranges", counting)
    run_point(tasks[0], bundle)
    run_point(tasks[1], bundle)   # only the Vehicle's mass differs
    run_point(tasks[0], bundle)
    components = len(calls) and calls[0]
    assert components >= 2 and calls == [components, 1, 0]


def test_a_folder_replaced_on_disk_is_not_reused(points, fresh, reusing):
    tasks, bundle = points
    run_point(tasks[0], bundle)
    folder, = _folders(reusing)
    shutil.rmtree(folder)
    (folder / "fmus").mkdir(parents=True)   # same path, another directory, planted content
    os.chmod(folder, 0o700)
    (folder / "fmus" / "Vehicle.fmu").write_bytes(b"planted")
    result = run_point(tasks[0], bundle)
    assert result["status"] == "ok" and result["kpis"] == fresh[0]["kpis"]
    assert (folder / "fmus" / "Vehicle.fmu").read_bytes() == b"planted"   # neither used nor removed
    assert len(_folders(reusing)) == 2


def test_a_bundle_file_that_reads_back_different_fails_the_point(points, reusing, monkeypatch):
    tasks, bundle = points
    real = Path.read_bytes
    with monkeypatch.context() as m:
        m.setattr(Path, "read_bytes", lambda self: b"x" + real(self) if self.name == "Road.fmu" else real(self))
        result = run_point(tasks[0], bundle)
    assert result["status"] == "failed" and "read back differs" in result["error"]
    assert _folders(reusing) == []   # nothing half written is kept


def test_another_process_does_not_take_this_processs_folder(points, reusing, monkeypatch):
    tasks, bundle = points
    run_point(tasks[0], bundle)
    with monkeypatch.context() as m:
        m.setattr(os, "getpid", lambda: 2 ** 22 + 1)   # a forked child: its own pid, the parent's memory
        assert not point_module._REUSING.get(2 ** 22 + 1)
        r = run_point(tasks[0], bundle)
        assert r["status"] == "ok", r["error"]   # a folder of its own for the point, removed
    assert len(_folders(reusing)) == 1


def test_the_in_process_engine_removes_its_folder_at_close(points, fresh, tmp_path, monkeypatch):
    tasks, bundle = points
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    got = []
    with Engine(workers=1) as engine:
        engine.map(tasks[:2], bundle, lambda task, r: got.append(r["kpis"]))
        assert len(_folders(tmp_path)) == 1
    assert got == [r["kpis"] for r in fresh[:2]]
    assert list(tmp_path.iterdir()) == []


def test_the_range_check_leaves_an_unpacked_fmu_folder_alone(points, tmp_path):
    from mrcosim.archive import extract
    from mrcosim.master.run import run
    tasks, bundle = points
    for name, data in bundle.files:
        (tmp_path / ("src-" + name)).write_bytes(data)
        if name.endswith(".fmu"):
            extract(tmp_path / ("src-" + name), tmp_path / name)
        else:
            (tmp_path / name).write_bytes(data)
    scenario = tasks[0].scenario
    result = run(dataclasses.replace(scenario, system_path=tmp_path / tasks[0].system_file), fmu_dir=tmp_path)
    assert result.complete
    assert (tmp_path / "Vehicle.fmu" / "modelDescription.xml").is_file()
