"""Each FMU is extracted once per run() (range checks and every run), never shared by two live instances,
never taken from disk, and nothing is left when the scope closes (master/unpacked.py, issue 17)."""
from __future__ import annotations

import contextlib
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


# ----------------------------------------------------------------- what a run extracts and instantiates (issue 17)

ONE_CASE = ["experiment.stop_time=0.05", "experiment.warmup=0.0"]


def _fuzzy(overrides):
    import copy
    from mrcosim.master.scenario import load_scenario
    scenario = load_scenario(SCENARIO, ONE_CASE + overrides)
    one = copy.copy(scenario)
    one.cases = [c for c in scenario.cases if c.name == "fuzzy"]
    return one


@pytest.fixture
def instances(monkeypatch):
    """The component of every FMU instance made (cosim.fmu_instance) during the test."""
    from mrcosim.master import cosim
    made = []
    real = cosim.fmu_instance

    def counting(slave, *args, **kwargs):
        made.append(slave.name)
        return real(slave, *args, **kwargs)
    monkeypatch.setattr(cosim, "fmu_instance", counting)
    return made


# a lone run whose FMUs initialize apart goes on with its range check's instances; the transfer couplings
# exchange values in initialization mode, so their runs make new ones; several runs check, then run each
@pytest.mark.parametrize("coupling, seeds, made", [("jacobi", [2], 4), ("gauss-seidel", [2], 4),
                                                   ("jacobi-transfer", [2], 8), ("sequential-transfer", [2], 8),
                                                   ("jacobi", [2, 3], 4 + 1 + 2 * 4)])
@pytest.mark.parametrize("engine", ["compiled", "master"])
def test_a_lone_run_instantiates_each_fmu_once_for_its_range_check_and_its_run(native_fmu_dir, instances, extractions,
                                                                               coupling, seeds, made, engine):
    calls, scratch = extractions
    result = run(_fuzzy([f'experiment.coupling="{coupling}"', f"experiment.seeds={seeds}",
                         f'experiment.engine="{engine}"']), fmu_dir=native_fmu_dir)
    assert result.complete and len(result.runs) == len(seeds)
    assert len(instances) == made, instances
    assert len(calls) == 4 and list(scratch.iterdir()) == [] and unpacked.held_folders() == 0


@pytest.mark.parametrize("coupling", ["jacobi", "gauss-seidel"])
@pytest.mark.parametrize("engine", ["compiled", "master"])
def test_going_on_with_the_checked_instances_gives_the_same_bits(native_fmu_dir, monkeypatch, coupling, engine):
    from mrcosim.master.cosim import CoSimulation
    scenario = _fuzzy([f'experiment.coupling="{coupling}"', "experiment.seeds=[2]", f'experiment.engine="{engine}"'])
    reused = run(scenario, fmu_dir=native_fmu_dir)
    monkeypatch.setattr(CoSimulation, "initializes_apart", lambda self: False)   # every FMU made anew for its run
    fresh = run(scenario, fmu_dir=native_fmu_dir)
    (a,), (b,) = reused.runs, fresh.runs
    assert a.complete and b.complete and a.kpis == b.kpis and list(a.columns) == list(b.columns)
    for name in a.columns:
        assert a.columns[name].tobytes() == b.columns[name].tobytes(), name


@pytest.mark.parametrize("failed", [True, False])
def test_checked_instances_no_run_took_are_freed(native_fmu_dir, extractions, monkeypatch, failed):
    import importlib
    run_module = importlib.import_module("mrcosim.master.run")   # the package exports the function as ``run``
    calls, scratch = extractions
    freed = []

    def boom(*args, **kwargs):
        raise RuntimeError("boom")
    if failed:   # between the check and the run: the output lock, say, or Ctrl-C before the first step
        monkeypatch.setattr(run_module, "_run_plans", boom)
    real_free = run_module.release_checked

    def watching(plans):
        freed.extend(s.name for *_, cosim, _ in plans for s in cosim.slaves.values() if s.ready)
        real_free(plans)
        assert all(s.fmu is None for *_, cosim, _ in plans for s in cosim.slaves.values())
    monkeypatch.setattr(run_module, "release_checked", watching)
    with pytest.raises(RuntimeError, match="boom") if failed else contextlib.nullcontext():
        run(_fuzzy(["experiment.seeds=[2]"]), fmu_dir=native_fmu_dir)
    assert sorted(freed) == (["Controller", "Damper", "Road", "Vehicle"] if failed else [])   # else the run took them
    assert list(scratch.iterdir()) == [] and unpacked.held_folders() == 0


def test_a_value_the_fmu_refuses_in_a_lone_run_frees_the_instances_checked_before(native_fmu_dir, extractions):
    from mrcosim.master.cosim import ConfigurationError
    calls, scratch = extractions
    with pytest.raises(ConfigurationError, match=r"case 'fuzzy-seed2': FMU 'Vehicle'.*checked before any run"):
        run(_fuzzy(["experiment.seeds=[2]", "cases.fuzzy.components.Vehicle.parameters.ms=-1"]),
            fmu_dir=native_fmu_dir)
    assert list(scratch.iterdir()) == [] and unpacked.held_folders() == 0


def test_a_lease_extracts_the_description_and_this_platforms_binaries_only(native_fmu_dir, extractions):
    import zipfile
    from fmpy import platform
    path = native_fmu_dir / "Damper.fmu"
    names = zipfile.ZipFile(path).namelist()
    assert any(n.startswith("binaries/win64/") for n in names) and any(n.startswith("sources/") for n in names)
    with unpacked.scope():
        folder, end = unpacked.lease(path)
        got = sorted(str(p.relative_to(folder)) for p in Path(folder).rglob("*") if p.is_file())
        end()
    assert got == ["binaries/" + platform + "/Damper.so", "modelDescription.xml"]


def test_an_unsafe_entry_the_run_would_not_extract_still_refuses_the_archive(native_fmu_dir, extractions, tmp_path):
    import zipfile
    bad = tmp_path / "work" / "Damper.fmu"
    bad.parent.mkdir()
    shutil.copy(native_fmu_dir / "Damper.fmu", bad)
    with zipfile.ZipFile(bad, "a") as zf:
        zf.writestr("sources/../../escape.c", "int x;")
    calls, scratch = extractions
    with unpacked.scope(), pytest.raises(archive.ArchiveError, match=r"'sources/\.\./\.\./escape\.c' has a '\.\.'"):
        unpacked.lease(bad)
    assert [p for p in scratch.iterdir() if p.name != "work"] == [] and not (tmp_path / "escape.c").exists()


def test_a_scopes_extractions_share_one_scratch_folder_that_goes_with_the_scope(native_fmu_dir, extractions):
    calls, scratch = extractions
    with unpacked.scope():
        leases = [unpacked.lease(native_fmu_dir / f"{name}.fmu") for name in ("Road", "Vehicle")]
        parents = {Path(folder).parent for folder, _ in leases}
        assert len(parents) == 1 and list(scratch.iterdir()) == list(parents)
        (parent,) = parents
        assert (parent / archive.OWNER_NOTE).is_file() and os.stat(parent).st_mode & 0o777 == 0o700
        for _, end in leases:
            end()
    assert list(scratch.iterdir()) == []


def test_the_extracted_bytes_are_the_hashed_ones(native_fmu_dir, extractions, tmp_path, monkeypatch):
    """The archive replaced between reading and extracting: the folder holds what was hashed."""
    copy = tmp_path / "work" / "Road.fmu"
    copy.parent.mkdir()
    shutil.copy(native_fmu_dir / "Road.fmu", copy)
    real = archive.read_archive

    def then_replaced(path):
        data = real(path)
        shutil.copy(native_fmu_dir / "Vehicle.fmu", copy)
        return data
    monkeypatch.setattr(archive, "read_archive", then_replaced)
    with unpacked.scope():
        folder, end = unpacked.lease(copy)
        assert "Road" in (Path(folder) / "modelDescription.xml").read_text()
        end()


# ----------------------------------------------------------------- model descriptions once per content

def test_a_model_description_is_parsed_once_per_content(native_fmu_dir, tmp_path, monkeypatch):
    import fmpy
    from mrcosim.master import fmpyload
    parsed = []
    real = fmpy.read_model_description

    def counting(source, *args, **kwargs):
        parsed.append(source)
        return real(source, *args, **kwargs)
    monkeypatch.setattr(fmpy, "read_model_description", counting)
    monkeypatch.setattr(fmpyload, "_DESCRIPTIONS", {})
    copy = tmp_path / "Road.fmu"
    shutil.copy(native_fmu_dir / "Road.fmu", copy)
    first = fmpyload.model_description(str(copy))
    assert fmpyload.model_description(str(native_fmu_dir / "Road.fmu")) is first and len(parsed) == 1
    shutil.copy(native_fmu_dir / "Vehicle.fmu", copy)   # other bytes at the same path
    assert fmpyload.model_description(str(copy)).modelName == "Vehicle" and len(parsed) == 2


def test_an_unreadable_model_description_is_refused_every_time(tmp_path):
    import zipfile
    from mrcosim.master.cosim import ConfigurationError, Slave
    bad = tmp_path / "Bad.fmu"
    with zipfile.ZipFile(bad, "w") as zf:
        zf.writestr("modelDescription.xml", "<fmiModelDescription fmiVersion='2.0'><oops")
    for _ in range(2):
        with pytest.raises(ConfigurationError, match=f"component 'Bad': cannot read {bad}: "):
            Slave("Bad", bad).load()
