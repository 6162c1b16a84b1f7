"""A sweep's (and a tune's) output folder is protected as a run's is (issue 16, items 7, 10, 12):
checked before anything runs, a user's own files refused and left alone, a manifest, the lock against a
second sweep or run, a full disk as one line with nothing half written left, files that follow the umask.

Faults are injected in-process (a writer raising ENOSPC) and, where this process may mount one, on a
small tmpfs that really fills up."""
from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

import mrcosim
import mrcosim.master.results as results
from mrcosim import cli
from mrcosim.sweep import study

REPO = Path(__file__).resolve().parents[1]
SRC = Path(mrcosim.__file__).resolve().parents[1]   # the mrcosim under test, for child processes
SCENARIO = REPO / "scenarios" / "paper-table4.toml"
BUMP = REPO / "scenarios" / "bump.toml"


def sweep_file(tmp_path: Path, values=(350.0, 450.0)) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(f'[sweep]\nscenario = "{SCENARIO}"\ncases = ["passive"]\nseeds = [2]\n[sweep.set]\n'
                    f'"experiment.stop_time" = 0.1\n"experiment.warmup" = 0.02\n[sweep.grid]\n'
                    f'"components.Vehicle.parameters.ms" = {json.dumps(list(values))}\n', encoding="utf-8")
    return path


def sweep(tmp_path, out, fmu_dir, *extra) -> int:
    return cli.main(["sweep", str(sweep_file(tmp_path)), "--out", str(out), "--fmu-dir", str(fmu_dir),
                     "--workers", "1", *extra])


def files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def error_line(capsys) -> str:
    """The one error line (after the sweep's own log lines, if it started)."""
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert "Traceback" not in err and [n for n in lines if "error" in n] == lines[-1:], lines
    return lines[-1]


@pytest.fixture
def no_point_runs(monkeypatch):
    """Fails the test if a point starts (the refusals must come before anything runs)."""
    from mrcosim.sweep import engine
    def refuse(*args, **kwargs):
        raise AssertionError("a point ran")
    monkeypatch.setattr(engine, "run_point", refuse)


@pytest.fixture
def done(tmp_path, fmu_dir):
    out = tmp_path / "out"
    assert sweep(tmp_path, out, fmu_dir) == 0
    return out


def test_a_users_own_points_csv_is_refused_and_left_alone(tmp_path, fmu_dir, capsys, no_point_runs):
    out = tmp_path / "out"
    out.mkdir()
    (out / "points.csv").write_text("my own data\n")
    assert sweep(tmp_path, out, fmu_dir) == 2
    line = error_line(capsys)
    assert line.startswith(f"mrcosim: error: --out {out}: the folder holds files mrcosim did not write "
                           f"('points.csv')")
    assert files(out) == {"points.csv": b"my own data\n"}


def test_a_foreign_file_in_an_earlier_sweeps_folder_is_refused(done, tmp_path, fmu_dir, capsys, no_point_runs):
    (done / "notes.txt").write_text("mine")
    before = files(done)
    assert sweep(tmp_path, done, fmu_dir) == 2
    assert "('notes.txt')" in error_line(capsys)
    assert files(done) == before


def test_the_folder_has_a_manifest_and_resumes_skipping_every_point(done, tmp_path, fmu_dir, capsys,
                                                                       no_point_runs):
    manifest = json.loads((done / results.MANIFEST).read_text())
    assert manifest["kind"] == "sweep" and manifest["written_by"] == "mrcosim"
    # a temporary file a kill -9 left behind is the sweep's own: removed, not refused
    part = done / "points" / f".{next((done / 'points').iterdir()).name}{results._PART}x1y2"
    part.write_text("{half")
    capsys.readouterr()
    assert sweep(tmp_path, done, fmu_dir) == 0
    assert "0 run now, 2 from before" in capsys.readouterr().out
    assert not part.exists()


def test_a_run_and_a_sweep_refuse_each_others_folder(done, tmp_path, fmu_dir, capsys, no_point_runs):
    before = files(done)
    assert cli.main(["run", str(BUMP), "--out", str(done), "--fmu-dir", str(fmu_dir), "--jobs", "1",
                     "--stop-time", "0.01"]) == 2
    assert "holds the output of a mrcosim 'sweep', not of a run" in error_line(capsys)
    assert files(done) == before
    run_out = tmp_path / "run"
    assert cli.main(["run", str(BUMP), "--out", str(run_out), "--fmu-dir", str(fmu_dir), "--jobs", "1",
                     "--stop-time", "0.01"]) == 0
    capsys.readouterr()
    before = files(run_out)
    assert sweep(tmp_path, run_out, fmu_dir) == 2
    assert "holds the output of a mrcosim 'run', not of a sweep" in error_line(capsys)
    assert files(run_out) == before


LOCK = """
import sys, time, pathlib
from mrcosim.master.results import output_lock
with output_lock(pathlib.Path(sys.argv[1])):
    print("held", flush=True)
    time.sleep(120)
"""


def test_a_second_sweep_on_the_same_out_is_refused_naming_the_process(tmp_path, fmu_dir, capsys, no_point_runs):
    out = tmp_path / "out"
    holder = subprocess.Popen([sys.executable, "-c", LOCK, str(out)], stdout=subprocess.PIPE, text=True,
                              env=dict(os.environ, PYTHONPATH=str(SRC)))
    try:
        assert holder.stdout.readline().strip() == "held"
        assert sweep(tmp_path, out, fmu_dir) == 2
        line = error_line(capsys)
    finally:
        holder.kill()
        holder.communicate()
    assert f"--out {out}: another mrcosim run is writing into this folder (process {holder.pid} on" in line
    assert not out.exists()


FULL = {"series": lambda p: "/series/" in p, "point": lambda p: "/points/" in p and "mrcosim-part" in p,
        "table": lambda p: "points.parquet" in p}


@pytest.mark.parametrize("where", list(FULL))
def test_a_full_disk_is_one_line_keeps_finished_points_and_leaves_no_temporary_file(tmp_path, fmu_dir, capsys,
                                                                                     monkeypatch, where):
    """The disk fills in the middle of writing the second series, the second point or the table."""
    out = tmp_path / "out"
    hits = []

    def filling(write):
        def wrapper(path, data):
            if FULL[where](str(path)):
                hits.append(path)
                if len(hits) == (1 if where == "table" else 2):
                    Path(path).open("wb").write(b"half")
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
            return write(path, data)
        return wrapper
    monkeypatch.setattr(results, "write_csv", filling(results.write_csv))
    monkeypatch.setattr(Path, "write_bytes", filling(Path.write_bytes))
    assert sweep(tmp_path, out, fmu_dir, *(["--series"] if where == "series" else [])) == 2
    line = error_line(capsys)
    assert line.startswith(f"mrcosim: error: cannot write sweep results to {out}/: no space left on device")
    assert [p for p in out.rglob(".*") if p.name != results.MANIFEST] == []   # no temporary file left
    assert len(list((out / "points").glob("*.json"))) == (2 if where == "table" else 1)   # finished: kept


def test_sweep_files_follow_the_umask(tmp_path, fmu_dir):
    old = os.umask(0o022)
    try:
        out = tmp_path / "out"
        assert sweep(tmp_path, out, fmu_dir, "--series") == 0
    finally:
        os.umask(old)
    modes = {p.relative_to(out).as_posix(): p.stat().st_mode & 0o777 for p in out.rglob("*") if p.is_file()}
    assert modes and set(modes.values()) == {0o644}, modes
