"""Output you can trust (issue 11): ``--out`` checked before anything runs, results moved into place whole
(a ``kill -9`` leaves the old complete folder or the new complete one), a manifest so that stale files of
an earlier run go and user files are never deleted, a lock against two runs into one folder, Ctrl-C that
keeps what finished and exits 130, FMU parameter ranges checked before the first step, and disk errors as
one-line messages.

Faults are injected: ``os.mkdir`` or a writer raising OSError (ENOSPC, EACCES, EROFS; the tests run as
root, where permissions cannot make a folder read-only), a subprocess ``mrcosim run`` killed with SIGKILL
in the middle of writing, two subprocess runs into one folder, SIGINT sent to a subprocess run.
"""
from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

import importlib

import mrcosim.master.results as results
from mrcosim.build import REPO
from mrcosim.cli import main
from mrcosim.master.cosim import CoSimulationError

master_run = importlib.import_module("mrcosim.master.run")   # the package's `run` attribute is the function
SCENARIOS = REPO / "scenarios"
SRC = REPO / "src"
BUMP = SCENARIOS / "bump.toml"
BUMP_CASES = ["passive-0A", "passive-0.3A", "skyhook_onoff", "fuzzy"]
SHORT = ["--stop-time", "0.01"]          # 40 steps of 0.25 ms per case


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def leftovers(out: Path) -> list[str]:
    return sorted(p.name for p in out.parent.iterdir() if ".mrcosim-tmp-" in p.name or ".mrcosim-old-" in p.name)


@pytest.fixture
def count_runs(monkeypatch):
    """Counts the runs that start stepping in this process (run_loop calls) and the sweep engines started
    for ``mrcosim run --jobs N`` (the default: its runs step in worker processes, where run_loop is not
    seen from here)."""
    from mrcosim.sweep import engine as sweep_engine
    calls = []
    original = master_run.run_loop

    def counting(*args, **kwargs):
        calls.append("run_loop")
        return original(*args, **kwargs)
    monkeypatch.setattr(master_run, "run_loop", counting)
    engine_init = sweep_engine.Engine.__init__

    def counting_engine(self, *args, **kwargs):
        calls.append("engine")
        engine_init(self, *args, **kwargs)
    monkeypatch.setattr(sweep_engine.Engine, "__init__", counting_engine)
    return calls


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_count_runs_sees_the_runs_of_either_path(fmu_dir, tmp_path, count_runs, jobs):
    # the guard of the tests below: it must see a run start, in process or on the engine
    assert cli_run(tmp_path / "out", fmu_dir, "--jobs", jobs) == 0
    assert count_runs and set(count_runs) == {"run_loop" if jobs == "1" else "engine"}


def cli_run(out, fmu_dir, *extra, jobs: str | None = "1") -> int:
    """``mrcosim run`` of the short bump scenario: in this process (``--jobs 1``), where a run must finish;
    ``jobs=None`` is the command's default (the engine on every core), used where the run must be
    refused before anything starts, so that the check is seen on the default path."""
    if jobs is not None and "--jobs" not in extra:
        extra = (*extra, "--jobs", jobs)
    return main(["run", str(BUMP), "--out", str(out), "--fmu-dir", str(fmu_dir), *SHORT, *extra])


@pytest.fixture
def earlier(fmu_dir, tmp_path):
    """A complete earlier result in tmp_path/out/bump, and its bytes."""
    out = tmp_path / "out" / "bump"
    assert cli_run(out, fmu_dir) == 0
    return out, snapshot(out)


# ----------------------------------------------------------------- --out checked before anything runs

def test_out_that_is_a_file_fails_before_anything_runs(fmu_dir, tmp_path, capsys, count_runs):
    out = tmp_path / "results.txt"
    out.write_text("mine")
    assert cli_run(out, fmu_dir, jobs=None) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"mrcosim: error: --out {out}: is a file, not a folder"
    assert count_runs == [] and out.read_text() == "mine"


def test_out_below_a_file_cannot_be_created_and_fails_before_anything_runs(fmu_dir, tmp_path, capsys, count_runs):
    (tmp_path / "file").write_text("x")
    assert cli_run(tmp_path / "file" / "sub" / "out", fmu_dir, jobs=None) == 2
    assert "is a file, not a folder" in capsys.readouterr().err and count_runs == []


@pytest.mark.parametrize("code", [errno.EROFS, errno.EACCES], ids=["read-only", "permission"])
def test_out_in_a_read_only_place_fails_before_anything_runs(fmu_dir, tmp_path, capsys, count_runs, monkeypatch,
                                                             code):
    locked = tmp_path / "ro"
    locked.mkdir()
    real_mkdir = os.mkdir

    def mkdir(path, *args, **kwargs):
        if str(path).startswith(str(locked)):
            raise OSError(code, os.strerror(code), str(path))
        return real_mkdir(path, *args, **kwargs)
    monkeypatch.setattr(os, "mkdir", mkdir)
    assert cli_run(locked / "out", fmu_dir, jobs=None) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and results._REASONS[code] in err and str(locked / "out") in err
    assert len(err.strip().splitlines()) == 1 and count_runs == []


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes into read-only folders")
def test_out_in_a_really_read_only_folder_fails_before_anything_runs(fmu_dir, tmp_path, capsys, count_runs):
    locked = tmp_path / "ro"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        assert cli_run(locked / "out", fmu_dir, jobs=None) == 2
    finally:
        locked.chmod(0o755)
    assert "permission denied" in capsys.readouterr().err and count_runs == []


# ----------------------------------------------------------------- manifest, stale and unknown files

def test_manifest_lists_exactly_the_files_written_and_summary_marks_complete(earlier):
    out, files = earlier
    manifest = json.loads((out / results.MANIFEST).read_text())
    assert sorted(manifest["files"]) == sorted(set(files) - {results.MANIFEST})
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is True and summary["interrupted"] is False


def test_files_of_an_earlier_run_that_this_one_does_not_write_are_removed(fmu_dir, tmp_path):
    out = tmp_path / "out"
    master_run.run(SCENARIOS / "passive-linear.toml", fmu_dir=fmu_dir, out=out,
                   overrides=["experiment.stop_time=0.02", "experiment.warmup=0.0", "experiment.seeds=[1, 2]"])
    assert (out / "passive-linear-seed2" / "results.csv").is_file()
    master_run.run(SCENARIOS / "passive-linear.toml", fmu_dir=fmu_dir, out=out,
                   overrides=["experiment.stop_time=0.02", "experiment.warmup=0.0", "experiment.seeds=[1]"])
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["passive-linear-seed1"]
    assert sorted(json.loads((out / results.MANIFEST).read_text())["files"]) == \
        sorted(set(snapshot(out)) - {results.MANIFEST})
    assert leftovers(out) == []


def test_a_folder_with_files_mrcosim_did_not_write_is_refused_and_left_alone(earlier, fmu_dir, capsys, count_runs):
    out, files = earlier
    (out / "passive-0A" / "my-notes.txt").write_text("keep me")
    assert cli_run(out, fmu_dir, jobs=None) == 2
    err = capsys.readouterr().err
    assert "passive-0A/my-notes.txt" in err and "did not write" in err and count_runs == []
    assert (out / "passive-0A" / "my-notes.txt").read_text() == "keep me"
    assert snapshot(out) == {**files, "passive-0A/my-notes.txt": b"keep me"}


def test_a_folder_of_an_older_mrcosim_without_manifest_is_replaced(earlier, fmu_dir):
    out, files = earlier
    (out / results.MANIFEST).unlink()
    (out / "stale-case").mkdir()
    (out / "stale-case" / "results.csv").write_text("old")
    assert cli_run(out, fmu_dir) == 0
    assert not (out / "stale-case").exists() and (out / results.MANIFEST).is_file()


# ----------------------------------------------------------------- disk and permission errors while writing

@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EACCES, errno.EROFS], ids=["ENOSPC", "EACCES", "EROFS"])
def test_a_disk_error_while_writing_is_one_line_keeps_the_earlier_results_and_prints_the_kpis(earlier, fmu_dir, capsys,
                                                                              monkeypatch, code):
    out, files = earlier
    calls = []
    real = results.write_mat

    def failing(path, columns, meta):
        calls.append(path)
        if len(calls) == 2:   # the first run's files are written, then the disk fills
            raise OSError(code, os.strerror(code), str(path))
        return real(path, columns, meta)
    monkeypatch.setattr(results, "write_mat", failing)
    capsys.readouterr()
    assert cli_run(out, fmu_dir, "--stop-time", "0.02", jobs=None) == 2
    printed = capsys.readouterr()
    assert all(case in printed.out for case in BUMP_CASES) and "rms_body_acceleration" in printed.out  # KPIs kept
    err = printed.err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith(f"mrcosim: error: cannot write results to {out}/: {results._REASONS[code]}")
    assert snapshot(out) == files and leftovers(out) == []


# ----------------------------------------------------------------- kill -9, two runs at once, Ctrl-C (subprocesses)

HOOK = r"""
import importlib, os, signal, sys, time, pathlib
R, M = importlib.import_module("mrcosim.master.results"), importlib.import_module("mrcosim.master.run")
flag, mode = pathlib.Path(os.environ["HOOK_FLAG"]), os.environ["HOOK_MODE"]
if mode == "stall-writing":            # stall after the first results.csv, inside the write
    real_csv = R.write_csv
    def write_csv(path, columns):
        real_csv(path, columns)
        flag.write_text("writing")
        time.sleep(120)
    R.write_csv = write_csv
else:
    real_loop, started = M.run_loop, []
    def run_loop(cosim, recorder, n_steps, progress=None):
        started.append(1)
        if mode == "stall-running" and len(started) == 1:
            flag.write_text("running")
            time.sleep(120)
        if mode == "sigint-second-run" and len(started) == 2:
            flag.write_text("second run started")
            def paced(n):   # at least 4 s for the 4000 steps, so the SIGINT lands inside the run on any machine
                time.sleep(0.001)
                if progress is not None:
                    progress(n)
            return real_loop(cosim, recorder, n_steps, progress=paced)
        if mode == "self-sigint-second-run" and len(started) == 2:
            steps = []
            def counting(n):
                steps.append(n)
                if len(steps) == 100:
                    os.kill(os.getpid(), signal.SIGINT)
                if progress is not None:
                    progress(n)
            return real_loop(cosim, recorder, n_steps, progress=counting)
        return real_loop(cosim, recorder, n_steps, progress=progress)
    M.run_loop = run_loop
from mrcosim.cli import main
sys.exit(main(sys.argv[1:]))
"""


def hooked(mode: str, flag: Path, *args) -> subprocess.Popen:
    if args and args[0] == "run":
        # the hooks patch the in-process loop (mrcosim run --jobs 1) and pace or count its progress calls, one
        # per macro step in the Python master (the compiled engine calls it once per stretch: test_cengine.py)
        args = (*args, "--jobs", "1", "--engine", "master")
    env = dict(os.environ, HOOK_MODE=mode, HOOK_FLAG=str(flag),
               PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-c", HOOK, *map(str, args)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def wait_for(flag: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not flag.exists():
        if proc.poll() is not None:
            pytest.fail(f"the run ended before the hook fired: {proc.communicate()}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail("the hook did not fire in time")
        time.sleep(0.05)


def test_kill_9_in_the_middle_of_writing_leaves_the_old_complete_result(earlier, fmu_dir, tmp_path):
    out, files = earlier
    flag = tmp_path / "flag"
    proc = hooked("stall-writing", flag, "run", BUMP, "--out", out, "--fmu-dir", fmu_dir, "--stop-time", "0.02")
    wait_for(flag, proc)
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    assert snapshot(out) == files                       # the old complete result, byte for byte
    # the next run replaces it whole, with the new stop time, and clears the killed run's temporary folder
    assert cli_run(out, fmu_dir, "--stop-time", "0.02") == 0
    assert leftovers(out) == []
    summary = json.loads((out / "summary.json").read_text())
    assert summary["experiment"]["stop_time"] == 0.02 and summary["complete"]
    for case in BUMP_CASES:
        assert read_csv(out / case / "results.csv")["time"].size == 81, case


def test_a_second_run_into_the_same_folder_is_refused_naming_folder_and_process(fmu_dir, tmp_path):
    out = tmp_path / "out"
    flag = tmp_path / "flag"
    first = hooked("stall-running", flag, "run", BUMP, "--out", out, "--fmu-dir", fmu_dir, *SHORT)
    try:
        wait_for(flag, first)
        second = subprocess.run([sys.executable, "-m", "mrcosim.cli", "run", str(BUMP), "--out", str(out),
                                 "--fmu-dir", str(fmu_dir), *SHORT], capture_output=True, text=True, timeout=300,
                                env=dict(os.environ, PYTHONPATH=str(SRC)))
    finally:
        first.kill()
        first.communicate()
    assert second.returncode == 2, second.stderr
    line = second.stderr.strip().splitlines()[-1]
    assert line.startswith(f"mrcosim: error: --out {out}: another mrcosim run is writing into this folder")
    assert f"process {first.pid}" in line and "Traceback" not in second.stderr
    assert not out.exists()                           # the refused run wrote nothing


def _interrupted_summary(out: Path, proc_out: tuple[str, str], returncode: int) -> dict:
    stdout, stderr = proc_out
    assert returncode == 130, stderr
    assert "Traceback" not in stderr and "fatal" not in stderr and "KeyboardInterrupt" not in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["complete"] is False
    cases = {c["name"]: c for c in summary["cases"]}
    assert cases["passive-0A"]["complete"] is True and cases["passive-0A"]["error"] is None
    assert cases["passive-0.3A"]["complete"] is False and \
        cases["passive-0.3A"]["error"].startswith("interrupted by the user at t = ")
    for name in ("skyhook_onoff", "fuzzy"):
        assert cases[name]["complete"] is False and cases[name]["error"].startswith("not run")
        assert not (out / name).exists()
    return summary


def test_ctrl_c_from_outside_keeps_finished_runs_marks_the_interrupted_one_and_exits_130(fmu_dir, tmp_path):
    out, flag = tmp_path / "out", tmp_path / "flag"
    # 1 s per case (4000 steps): SIGINT 0.3 s into the second run, mostly spent inside the FMUs' Python
    proc = hooked("sigint-second-run", flag, "run", BUMP, "--out", out, "--fmu-dir", fmu_dir, "--stop-time", "1.0")
    wait_for(flag, proc)
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    _interrupted_summary(out, proc.communicate(timeout=300), proc.returncode)
    assert read_csv(out / "passive-0A" / "results.csv")["time"].size == 4001
    # the rows recorded before the stop (none if it came while the run was still initializing)
    assert read_csv(out / "passive-0.3A" / "results.csv")["time"].size < 4001


def test_ctrl_c_stops_at_the_next_communication_point(fmu_dir, tmp_path):
    out, flag = tmp_path / "out", tmp_path / "flag"
    proc = hooked("self-sigint-second-run", flag, "run", BUMP, "--out", out, "--fmu-dir", fmu_dir,
                  "--stop-time", "0.1")
    _interrupted_summary(out, proc.communicate(timeout=300), proc.returncode)
    # SIGINT after step 100: the run stops at that communication point (rows of t_0 ... t_99 kept)
    rows = read_csv(out / "passive-0.3A" / "results.csv")
    assert rows["time"].size == 100 and rows["time"][-1] == pytest.approx(0.02475, abs=1e-12)
    assert read_csv(out / "passive-0A" / "results.csv")["time"].size == 401


@pytest.mark.alone   # its SIGINT comes 4 s after the workers are up: a busy core leaves no run finished
def test_ctrl_c_during_run_on_two_workers_keeps_finished_runs_and_leaves_no_worker(native_fmu_dir, tmp_path):
    """A real SIGINT to `mrcosim run --jobs 2` (the default path): exit 130, the runs that finished are
    written, the others marked, no worker process left."""
    from process_harness import interrupt_when, no_process_left
    out = tmp_path / "out"
    seeds = "experiment.seeds=[" + ", ".join(str(s) for s in range(2, 32)) + "]"   # 90 runs of about 0.25 s
    # SIGINT 4 s after both workers are up: some of the 90 runs (about 12 s on two idle workers at the
    # Python master's pace) have finished, not all (30 runs did finish within the 4 s once a run's set-up
    # got cheaper, issue 17); the compiled engine would finish them all before the SIGINT
    proc, children, err = interrupt_when(["run", SCENARIOS / "paper-table4.toml", "--jobs", "2", "--fmu-dir",
                                          native_fmu_dir, "--out", out, "--set", seeds, "--engine", "master"],
                                         lambda c: len(c) >= 2, settle=4.0)
    assert children, "no worker processes"
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["complete"] is False
    runs = {f"{c['name']}-seed{r['seed']}": r for c in summary["cases"] for r in c["seeds"]}
    assert len(runs) == 90
    done = sorted(label for label, r in runs.items() if r["complete"])
    assert done and len(done) < 90
    assert all(r["error"] for r in runs.values() if not r["complete"])   # marked, not silently missing
    for label in done:   # a finished run is written in full
        assert read_csv(out / label / "results.csv")["time"].size == 10001, label
    assert no_process_left(children)


def test_a_ctrl_c_while_a_parallel_run_writes_is_a_request_and_what_was_computed_is_written(
        native_fmu_dir, tmp_path, monkeypatch):
    """`mrcosim run --jobs 2`'s writing, like the in-process run's, is inside ``interruptible``: a first
    SIGINT while it writes only asks to stop, so nothing computed is lost (before, the KeyboardInterrupt
    landed inside write_results and the CLI wrote nothing)."""
    from mrcosim.master.scenario import load_scenario
    from mrcosim.sweep.runs import run_parallel
    write = results.write_results

    def interrupted_while_writing(result, out, plots=False):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)   # the handler runs here
        return write(result, out, plots)
    monkeypatch.setattr(results, "write_results", interrupted_while_writing)
    out = tmp_path / "out"
    result = run_parallel(load_scenario(BUMP, ["experiment.stop_time=0.01"]), jobs=2, fmu_dir=native_fmu_dir,
                          out=out)
    assert result.complete and not result.interrupted
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is True and len(summary["cases"]) == len(BUMP_CASES)


def test_an_fmu_error_caused_by_a_second_ctrl_c_is_an_interruption_not_an_fmu_failure(fmu_dir, monkeypatch):
    def interrupted_inside_the_fmu(cosim, recorder, n_steps, progress=None):
        os.kill(os.getpid(), signal.SIGINT)      # the first Ctrl-C: only a request
        time.sleep(0.05)
        raise CoSimulationError("FMU 'Vehicle' setReal at t = 0.01 s returned fatal: KeyboardInterrupt")
    monkeypatch.setattr(master_run, "run_loop", interrupted_inside_the_fmu)
    before = signal.getsignal(signal.SIGINT)   # pytest's, or SIG_IGN where the suite was started in the background
    with pytest.raises(master_run.RunInterrupted) as info:
        master_run.run(BUMP, overrides=["experiment.stop_time=0.01"], fmu_dir=fmu_dir)
    result = info.value.result
    assert [r.name for r in result.runs] == ["passive-0A"] and result.interrupted
    assert result.runs[0].error.startswith("interrupted by the user") and "fatal" not in result.runs[0].error
    assert signal.getsignal(signal.SIGINT) is before   # the handler of before the run is back


# ----------------------------------------------------------------- parameter ranges before the first step

def test_a_range_error_in_the_last_case_writes_nothing_and_runs_nothing(fmu_dir, tmp_path, capsys, count_runs):
    out = tmp_path / "out"
    assert cli_run(out, fmu_dir, "--set", "cases.fuzzy.components.Vehicle.parameters.ms=-1", jobs=None) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("mrcosim: error: case 'fuzzy': FMU 'Vehicle'") and "'ms'" in err
    assert count_runs == [] and not out.exists()


def test_range_checks_leave_no_extracted_fmu_folders(fmu_dir, tmp_path, monkeypatch):
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    plans = master_run.prepare(master_run.load_scenario(BUMP, ["experiment.stop_time=0.01"]), fmu_dir)[1]
    master_run.check_parameter_ranges(plans)
    assert list(tmp_path.iterdir()) == []
    assert all(s.fmu is None for *_, cosim, _ in plans for s in cosim.slaves.values())


def test_the_written_csv_reads_back_every_value_bit_for_bit(tmp_path):
    # the writer is Arrow's (shortest round-trip digits, its own notation: "0" where repr wrote "0.0");
    # what must hold is the exact value (tests/test_results_csv.py has the property test)
    rng = np.random.default_rng(3)
    columns = {"time": np.arange(5) * 1e-3, "A.x": rng.standard_normal(5) * 1e-7,
               "A.y": np.array([0.0, -0.0, 1e16, 123456789.125, 5e-324])}
    results.write_csv(tmp_path / "r.csv", columns)
    lines = (tmp_path / "r.csv").read_text().splitlines()
    assert lines[0] == '"time","A.x","A.y"'
    back = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    for j, name in enumerate(columns):
        assert back[:, j].tobytes() == np.asarray(columns[name], dtype=float).tobytes(), name


def test_without_an_atomic_exchange_two_renames_replace_the_folder(earlier, fmu_dir, monkeypatch):
    out, files = earlier                                  # as on file systems or systems without RENAME_EXCHANGE
    monkeypatch.setattr(results, "_exchange", lambda a, b: False)
    assert cli_run(out, fmu_dir, "--stop-time", "0.02") == 0
    assert json.loads((out / "summary.json").read_text())["experiment"]["stop_time"] == 0.02
    assert leftovers(out) == [] and sorted(snapshot(out)) == sorted(files)


def test_an_out_that_is_a_link_to_a_folder_keeps_the_link(earlier, fmu_dir, tmp_path):
    out, _ = earlier
    link = tmp_path / "latest"
    link.symlink_to(out, target_is_directory=True)
    assert cli_run(link, fmu_dir, "--stop-time", "0.02") == 0
    assert link.is_symlink() and link.resolve() == out.resolve()
    assert json.loads((out / "summary.json").read_text())["experiment"]["stop_time"] == 0.02
    assert leftovers(out) == []
