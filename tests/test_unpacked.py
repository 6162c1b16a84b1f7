"""Each FMU is extracted once per run() (range checks and every run), never shared by two live instances,
never taken from disk, and nothing is left when the scope closes (master/unpacked.py, issue 17)."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from mrcosim import archive
from mrcosim.master import unpacked
from mrcosim.master.run import run

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper-table4.toml"
SHORT = ["experiment.stop_time=0.05", "experiment.warmup=0.0", "experiment.seeds=[2, 3]"]


@pytest.fixture
def extractions(monkeypatch, tmp_path):
    """Every archive.extract_temp call of the test (the FMU paths), into a temp dir of the test's own."""
    calls = []
    real = archive.extract_temp
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))

    def counting(path, *args, **kwargs):
        calls.append(Path(path).name)
        return real(path, *args, **kwargs)
    monkeypatch.setattr(archive, "extract_temp", counting)
    return calls, tmp_path


@pytest.mark.parametrize("engine", ["compiled", "master"])
def test_a_run_extracts_each_fmu_once_for_its_range_checks_and_all_its_runs(native_fmu_dir, extractions, engine):
    calls, scratch = extractions
    result = run(SCENARIO, overrides=SHORT + [f'experiment.engine="{engine}"'], fmu_dir=native_fmu_dir)
    assert result.complete and len(result.runs) == 6   # three cases x two seeds, each run with four FMUs
    assert sorted(calls) == ["Controller.fmu", "Damper.fmu", "Road.fmu", "Vehicle.fmu"]
    assert list(scratch.iterdir()) == [] and unpacked.held_folders() == 0


def test_the_same_results_as_without_reuse(native_fmu_dir, monkeypatch):
    reused = run(SCENARIO, overrides=SHORT, fmu_dir=native_fmu_dir)
    monkeypatch.setattr(unpacked, "_DEPTH", {os.getpid(): -10 ** 9})   # never inside a scope: fresh extractions
    fresh = run(SCENARIO, overrides=SHORT, fmu_dir=native_fmu_dir)
    for a, b in zip(reused.runs, fresh.runs):
        assert a.kpis == b.kpis
        for name in a.columns:
            assert a.columns[name].tobytes() == b.columns[name].tobytes(), (a.label, name)


def test_two_live_instances_of_one_fmu_get_their_own_folders(native_fmu_dir, extractions):
    calls, scratch = extractions
    path = native_fmu_dir / "Road.fmu"
    with unpacked.scope():
        first, end_first = unpacked.lease(path)
        second, end_second = unpacked.lease(path)
        assert first != second   # each instance its own copy of the library
        end_second()
        assert not Path(second).exists()   # the extra one goes at once
        end_first()
        again, end_again = unpacked.lease(path)
        assert again == first and len(calls) == 2   # the first one is reused once it is free
        end_again()
    assert not Path(first).exists() and list(scratch.iterdir()) == []


def test_outside_a_scope_every_lease_extracts_and_removes(native_fmu_dir, extractions):
    calls, scratch = extractions
    for _ in range(2):
        folder, end = unpacked.lease(native_fmu_dir / "Road.fmu")
        assert (Path(folder) / "modelDescription.xml").is_file()
        end()
    assert len(calls) == 2 and list(scratch.iterdir()) == []


def test_an_fmu_only_instantiable_once_per_process_is_never_shared(native_fmu_dir, extractions):
    calls, _ = extractions
    with unpacked.scope():
        for _ in range(2):
            folder, end = unpacked.lease(native_fmu_dir / "Road.fmu", shareable=False)
            end()
    assert len(calls) == 2


def test_a_folder_replaced_on_disk_is_not_reused(native_fmu_dir, extractions):
    calls, _ = extractions
    with unpacked.scope():
        folder, end = unpacked.lease(native_fmu_dir / "Road.fmu")
        end()
        planted = Path(folder)
        shutil.rmtree(planted)
        planted.mkdir(mode=0o700)   # same path, same mode, another inode: not the folder this process made
        (planted / "modelDescription.xml").write_text("planted")
        again, end = unpacked.lease(native_fmu_dir / "Road.fmu")
        assert again != folder and len(calls) == 2
        end()
        assert (planted / "modelDescription.xml").read_text() == "planted"   # not ours: never removed
        shutil.rmtree(planted)


def test_a_folder_whose_mode_changed_is_not_reused(native_fmu_dir, extractions):
    calls, _ = extractions
    with unpacked.scope():
        folder, end = unpacked.lease(native_fmu_dir / "Road.fmu")
        end()
        os.chmod(folder, 0o777)
        again, end = unpacked.lease(native_fmu_dir / "Road.fmu")
        assert again != folder and len(calls) == 2
        end()
        os.chmod(folder, 0o700)


def test_an_archive_changed_in_place_is_extracted_again(native_fmu_dir, extractions, tmp_path):
    calls, _ = extractions
    copy = tmp_path / "work" / "Road.fmu"
    copy.parent.mkdir()
    shutil.copy(native_fmu_dir / "Road.fmu", copy)
    with unpacked.scope():
        folder, end = unpacked.lease(copy)
        end()
        shutil.copy(native_fmu_dir / "Vehicle.fmu", copy)   # other bytes at the same path
        again, end = unpacked.lease(copy)
        assert again != folder and len(calls) == 2
        assert "Vehicle" in (Path(again) / "modelDescription.xml").read_text()
        end()


# ----------------------------------------------------------------- archive.extract's unchecked path (issue 17)

def test_a_private_folder_of_plain_files_is_extracted_into_and_keeps_its_files_on_failure(native_fmu_dir, tmp_path,
                                                                                           monkeypatch):
    import zipfile
    dest = tmp_path / "dest"
    dest.mkdir(mode=0o700)
    (dest / "note.json").write_text("{}")
    assert archive._plain_private(dest) == {"note.json"}
    archive.extract(native_fmu_dir / "Road.fmu", dest)
    assert (dest / "modelDescription.xml").is_file()
    shutil.rmtree(dest)
    dest.mkdir(mode=0o700)
    (dest / "note.json").write_text("{}")
    calls = []
    real = zipfile.ZipFile.extract

    def failing(self, member, path=None, pwd=None):
        calls.append(member)
        if len(calls) == 3:
            raise OSError(28, "No space left on device")
        return real(self, member, path, pwd)
    monkeypatch.setattr(zipfile.ZipFile, "extract", failing)
    with pytest.raises(archive.ArchiveError, match="No space left"):
        archive.extract(native_fmu_dir / "Road.fmu", dest)
    assert [p.name for p in dest.iterdir()] == ["note.json"]


@pytest.mark.parametrize("why", ["a link inside", "a folder inside", "group-writable"])
def test_a_folder_others_could_plant_in_takes_the_checked_path(tmp_path, why):
    dest = tmp_path / "dest"
    dest.mkdir(mode=0o700)
    if why == "a link inside":
        (dest / "lib").symlink_to(tmp_path)
    elif why == "a folder inside":
        (dest / "binaries").mkdir()
    else:
        os.chmod(dest, 0o770)
    assert archive._plain_private(dest) is None


# ----------------------------------------------------------------- fmpy's function table once per class

@pytest.mark.parametrize("name", ["Road", "Vehicle"])
def test_the_function_table_of_a_later_instance_is_fmpys_own(native_fmu_dir, name):
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave
    from mrcosim.master.fmpyload import fast
    md = read_model_description(str(native_fmu_dir / f"{name}.fmu"))
    with unpacked.scope():
        folder, end = unpacked.lease(native_fmu_dir / f"{name}.fmu")
        try:
            def make(cls):
                return cls(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                           instanceName="t")
            own, first, later = make(FMU2Slave), make(fast(FMU2Slave)), make(fast(FMU2Slave))
            assert fast(FMU2Slave)._table is not None
            for handle in (first, later):
                assert list(handle._functions) == list(own._functions)
                for fn, f in handle._functions.items():
                    g = own._functions[fn]
                    assert (f.argnames, f.argtypes, f.restype) == (g.argnames, g.argtypes, g.restype), fn
            later.instantiate()   # and it works: a whole instance through the table
            later.setupExperiment(startTime=0.0)
            later.enterInitializationMode()
            later.exitInitializationMode()
            later.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
            later.terminate()
            later.freeInstance()
        finally:
            end()
