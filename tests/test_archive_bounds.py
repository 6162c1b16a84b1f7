"""Archives are bounded before anything is extracted, and an extraction that fails leaves nothing
(issue 16, item 9): the total size and the ratio an archive declares are checked by the one entry check
(``mrcosim.archive``) that every extraction goes through: SSPs, the FMUs inside them, FMUs loaded by the
master (fmpy's extract is not used), ``mrcosim libcosim``. A disk that fills while extracting is one
``ArchiveError`` line and the partial extraction goes."""
from __future__ import annotations

import errno
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import mrcosim
from mrcosim import archive
from mrcosim.archive import ArchiveError, check_archive, extract

REPO = Path(__file__).resolve().parents[1]
SRC = Path(mrcosim.__file__).resolve().parents[1]   # the mrcosim under test, for child processes
SCENARIOS = REPO / "scenarios"
BOMB = 20 << 20   # 20 MiB of zeros: about 20 KB deflated, a ratio near 1000


def bombed(base: Path, out: Path, name: str = "resources/zeros.bin") -> Path:
    """A copy of ``base`` with one more entry: ``BOMB`` zero bytes, deflated."""
    out.write_bytes(base.read_bytes())
    with zipfile.ZipFile(out, "a", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(name, bytes(BOMB))
    return out


@pytest.fixture(scope="module")
def exported_ssp(fmu_dir, tmp_path_factory):
    from mrcosim.exchange.ssp_export import export_ssp
    return export_ssp(SCENARIOS / "paper-table4.toml", "passive", out=tmp_path_factory.mktemp("ssp") / "ok.ssp",
                      seed=2, fmu_dir=fmu_dir, stop_time=0.01, overrides=["experiment.warmup=0.0"])


def test_a_zip_bomb_is_refused_by_its_ratio_naming_archive_and_bound(fmu_dir, tmp_path):
    bomb = bombed(fmu_dir / "Damper.fmu", tmp_path / "Damper.fmu")
    with pytest.raises(ArchiveError) as info:
        check_archive(bomb)
    message = str(info.value)
    assert message.startswith(f"archive {bomb}: entry 'resources/zeros.bin' expands ") and f"the bound of {archive.MAX_RATIO} times" in message
    with pytest.raises(ArchiveError):
        extract(bomb, tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_the_total_size_is_bounded_whatever_the_ratio(fmu_dir, tmp_path, monkeypatch):
    monkeypatch.setattr(archive, "MAX_TOTAL", 1 << 16)
    with pytest.raises(ArchiveError) as info:
        check_archive(fmu_dir / "Damper.fmu")
    assert "more than the bound of 64.0 KiB" in str(info.value) and "Damper.fmu" in str(info.value)


def test_our_fmus_and_ssps_are_within_the_bounds(fmu_dir, exported_ssp):
    for path in [*sorted(fmu_dir.glob("*.fmu")), exported_ssp]:
        check_archive(path)


def cli(*args, cwd) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "mrcosim.cli", *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("command", ["run", "libcosim"])
@pytest.mark.parametrize("where", ["ssp", "nested-fmu"])
def test_run_and_libcosim_refuse_a_bomb_in_one_line_and_leave_nothing(exported_ssp, tmp_path, own_tmpdir,
                                                                      command, where):
    if where == "ssp":
        hostile = bombed(exported_ssp, tmp_path / "bomb.ssp")
    else:   # the SSP itself is small: its Damper.fmu is the bomb, stored as it is
        fmu = bombed(Path(extract(exported_ssp, tmp_path / "ssp")) / "resources" / "Damper.fmu",
                     tmp_path / "Damper.fmu")
        hostile = tmp_path / "bomb.ssp"
        with zipfile.ZipFile(exported_ssp) as zin, zipfile.ZipFile(hostile, "w") as zout:
            for info in zin.infolist():
                zout.writestr(info, fmu.read_bytes() if info.filename == "resources/Damper.fmu" else zin.read(info))
    proc = cli(command, hostile, "--out", tmp_path / "out", cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert "Traceback" not in proc.stderr and len(lines) == 1, proc.stderr
    assert "expands" in lines[0] and f"bound of {archive.MAX_RATIO} times" in lines[0]
    assert ("Damper.fmu" if where == "nested-fmu" else str(hostile)) in lines[0]
    assert list(own_tmpdir.iterdir()) == []   # no extraction left behind
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []   # libcosim makes it first


def _failing_extract(after: int):
    """zipfile's extract, filling the disk at the ``after``-th entry (half of it written)."""
    real = zipfile.ZipFile.extract
    calls = []

    def extract_(self, member, path=None, pwd=None):
        calls.append(member)
        if len(calls) == after:
            target = Path(path) / member.filename
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(b"half")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(target))
        return real(self, member, path, pwd)
    return extract_


@pytest.mark.parametrize("dest", ["new", "existing"])
def test_a_full_disk_while_extracting_is_one_line_and_leaves_nothing(fmu_dir, tmp_path, monkeypatch, dest):
    target = tmp_path / "x"
    if dest == "existing":
        target.mkdir()
        (target / "mine.txt").write_text("mine")
    monkeypatch.setattr(zipfile.ZipFile, "extract", _failing_extract(3))
    with pytest.raises(ArchiveError) as info:
        extract(fmu_dir / "Damper.fmu", target)
    assert str(info.value) == f"cannot extract archive {fmu_dir / 'Damper.fmu'} into {target}: No space left on device"
    if dest == "new":
        assert not target.exists()
    else:
        assert [p.name for p in target.rglob("*")] == ["mine.txt"]


def test_the_master_loads_fmus_through_the_bounded_extraction(fmu_dir, tmp_path, own_tmpdir, monkeypatch):
    """The master's FMU load is the bounded extraction: a full disk there is a CoSimulationError line
    naming the FMU, and the temporary folder goes."""
    from mrcosim.master.cosim import CoSimulationError, Slave
    monkeypatch.setattr(zipfile.ZipFile, "extract", _failing_extract(2))
    slave = Slave("Damper", fmu_dir / "Damper.fmu")
    with pytest.raises(CoSimulationError) as info:
        slave.instantiate(0.0, 1.0)
    assert str(info.value).startswith(f"FMU 'Damper': cannot extract archive {fmu_dir / 'Damper.fmu'}")
    assert "No space left on device" in str(info.value)
    assert list(own_tmpdir.iterdir()) == []


def test_extract_temp_gives_a_new_folder_and_removes_it_on_failure(fmu_dir, own_tmpdir, monkeypatch):
    folder = archive.extract_temp(fmu_dir / "Damper.fmu")
    assert (folder / "modelDescription.xml").is_file() and folder.parent == own_tmpdir
    monkeypatch.setattr(zipfile.ZipFile, "extract", _failing_extract(1))
    with pytest.raises(ArchiveError):
        archive.extract_temp(fmu_dir / "Damper.fmu")
    assert list(own_tmpdir.iterdir()) == [folder]
