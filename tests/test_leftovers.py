"""Nothing left behind (issue 16, items 10 and 12): scratch folders of a process killed with SIGKILL are
removed at the next start (never another user's, never a live process's, a reused pid told apart by the
process's start time); a full disk leaves no temporary file beside the output, tried on a real tmpfs where
this process may mount one and by injecting ENOSPC at the write call; written files follow the umask."""
from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

import mrcosim
from mrcosim import archive, cli

REPO = Path(__file__).resolve().parents[1]
SRC = Path(mrcosim.__file__).resolve().parents[1]   # the mrcosim under test, for child processes
BUMP = REPO / "scenarios" / "bump.toml"
SCENARIO = REPO / "scenarios" / "paper-table4.toml"


ENGINE = """
import sys, time
from mrcosim.sweep.engine import Engine
with Engine(workers=1, cluster=True) as engine:
    print(engine._scratch, flush=True)
    time.sleep(120)
"""


def test_the_engine_folder_of_a_killed_sweep_is_removed_at_the_next_start(own_tmpdir):
    from mrcosim.sweep.engine import Engine
    proc = subprocess.Popen([sys.executable, "-c", ENGINE], stdout=subprocess.PIPE, text=True,
                            start_new_session=True, env=dict(os.environ, PYTHONPATH=str(SRC)))
    try:
        killed = Path(proc.stdout.readline().strip())
        assert killed.is_dir() and killed.name.startswith("mrcosim-engine-")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)   # the process and its workers, as kill -9 of the session
        proc.communicate()
    assert killed.is_dir()                      # what kill -9 leaves
    with Engine(workers=1, cluster=True) as engine:
        assert not killed.exists()
        assert Path(engine._scratch).is_dir()
    assert [p for p in own_tmpdir.iterdir() if p.name.startswith("mrcosim-")] == []   # (dask purges its own)


EXTRACT = """
import sys, time
from mrcosim.archive import extract_temp
print(extract_temp(sys.argv[1]), flush=True)
time.sleep(120)
"""


def test_the_fmu_extraction_of_a_killed_run_is_removed_at_the_next_load(own_tmpdir, fmu_dir):
    from mrcosim.master.cosim import Slave
    proc = subprocess.Popen([sys.executable, "-c", EXTRACT, str(fmu_dir / "Damper.fmu")], stdout=subprocess.PIPE,
                            text=True, env=dict(os.environ, PYTHONPATH=str(SRC)))
    try:
        killed = Path(proc.stdout.readline().strip())
        assert (killed / "modelDescription.xml").is_file()
    finally:
        proc.kill()
        proc.communicate()
    slave = Slave("Damper", fmu_dir / "Damper.fmu")
    slave.load()
    slave.instantiate(0.0, 1.0)
    try:
        assert not killed.exists() and Path(slave.unzipdir).is_dir()
    finally:
        slave.free()
    assert list(own_tmpdir.iterdir()) == []


def _note(folder: Path, **changes) -> None:
    note = json.loads((folder / archive.OWNER_NOTE).read_text())
    (folder / archive.OWNER_NOTE).write_text(json.dumps({**note, **changes}))


def test_scratch_folders_of_live_processes_and_other_users_are_kept(own_tmpdir):
    live = archive.scratch_dir("mrcosim-x-")                  # this process's: alive
    other_user = archive.scratch_dir("mrcosim-x-")
    _note(other_user, pid=2 ** 22 + 1, uid=os.getuid() + 1)
    no_note = Path(tempfile.mkdtemp(prefix="mrcosim-x-"))
    reused = archive.scratch_dir("mrcosim-x-")                # a live pid (ours) that started at another time
    _note(reused, started=json.loads((reused / archive.OWNER_NOTE).read_text())["started"] - 3600.0)
    gone = archive.scratch_dir("mrcosim-x-")
    _note(gone, pid=2 ** 22 + 1)                      # above Linux's pid_max: no such process
    other_prefix = archive.scratch_dir("mrcosim-y-")
    _note(other_prefix, pid=2 ** 22 + 1)
    kept = [live, other_user, no_note, other_prefix]
    if os.getuid() == 0:                              # a folder another user owns, whatever its note says
        foreign = archive.scratch_dir("mrcosim-x-")
        _note(foreign, pid=2 ** 22 + 1)
        os.chown(foreign, 12345, 12345)
        kept.append(foreign)
    new = archive.scratch_dir("mrcosim-x-")
    assert sorted(own_tmpdir.iterdir()) == sorted([*kept, new])
    assert not reused.exists() and not gone.exists()


def test_the_owner_note_names_pid_user_and_start_time(own_tmpdir):
    import psutil
    note = json.loads((archive.scratch_dir("mrcosim-x-") / archive.OWNER_NOTE).read_text())
    assert note["pid"] == os.getpid() and note["uid"] == os.getuid()
    assert note["started"] == psutil.Process().create_time()


# ----------------------------------------------------------------- a full disk beside the output

def test_a_failed_owner_note_leaves_no_part_file(tmp_path, fmu_dir, monkeypatch):
    real = Path.write_text

    def full(self, *args, **kwargs):
        if ".mrcosim.owner" in self.name:
            real(self, "{")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self))
        return real(self, *args, **kwargs)
    monkeypatch.setattr(Path, "write_text", full)
    out = tmp_path / "out"
    assert cli.main(["run", str(BUMP), "--out", str(out), "--fmu-dir", str(fmu_dir), "--jobs", "1",
                     "--stop-time", "0.01"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir() if "owner" in p.name or "part" in p.name) == []


@pytest.fixture
def full_disk(tmp_path):
    """A 512 KiB tmpfs, filled up (skipped where mounting is refused); unmounted afterwards."""
    mount = tmp_path / "full"
    mount.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(mount)], capture_output=True,
                          text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip() or proc.returncode}")
    try:
        fd = os.open(mount / "filler", os.O_WRONLY | os.O_CREAT)
        try:
            while os.write(fd, bytes(4096)):
                pass
        except OSError as exc:
            assert exc.errno == errno.ENOSPC
        finally:
            os.close(fd)
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mrcosim.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=300, env=dict(os.environ, PYTHONPATH=str(SRC)))


def sweep_file(tmp_path: Path) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(f'[sweep]\nscenario = "{SCENARIO}"\ncases = ["passive"]\nseeds = [2]\n[sweep.set]\n'
                    f'"experiment.stop_time" = 0.1\n"experiment.warmup" = 0.02\n[sweep.grid]\n'
                    f'"components.Vehicle.parameters.ms" = [350.0, 450.0]\n', encoding="utf-8")
    return path


@pytest.mark.parametrize("command", ["run", "sweep"])
def test_a_really_full_disk_is_one_line_and_leaves_nothing(full_disk, tmp_path, fmu_dir, command):
    out = full_disk / "out"
    args = (["run", BUMP, "--stop-time", "0.01", "--jobs", "1"] if command == "run"
            else ["sweep", sweep_file(tmp_path), "--workers", "1", "--series"])
    proc = _cli(*args, "--out", out, "--fmu-dir", fmu_dir)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    errors = [line for line in proc.stderr.splitlines() if "error" in line]
    assert "Traceback" not in proc.stderr and len(errors) == 1, proc.stderr
    assert "no space left on device" in errors[0]
    left = sorted(p.relative_to(full_disk).as_posix() for p in full_disk.rglob("*")
                  if p.is_file() and p.name not in ("filler", ".out.mrcosim.lock"))
    assert left == []   # the (empty) lock file stays, as filelock keeps it; nothing else, not even empty


def test_run_results_follow_the_umask(tmp_path, fmu_dir):
    old = os.umask(0o027)
    try:
        out = tmp_path / "out"
        assert cli.main(["run", str(BUMP), "--out", str(out), "--fmu-dir", str(fmu_dir), "--jobs", "1",
                         "--stop-time", "0.01"]) == 0
    finally:
        os.umask(old)
    modes = {p.stat().st_mode & 0o777 for p in out.rglob("*") if p.is_file()}
    assert modes == {0o640}
    assert {p.stat().st_mode & 0o777 for p in [out, *out.rglob("*")] if p.is_dir()} == {0o750}
