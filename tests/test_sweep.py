"""Sweeps on Dask (docs/sweeps.md): engine, determinism, resume, failures, killed workers, bad files.

One 2-worker LocalCluster serves the session (``dask_client``); one test runs
against a scheduler and workers started as separate processes (127.0.0.1,
bounded time, always torn down). Points are 0.5 s of the paper-table4 quarter
car (warm-up 0.1 s) so that each costs a fraction of a second.
"""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mrcosim import cli
from mrcosim.master import run as master_run
from mrcosim.sweep.definition import SweepError, load_sweep
from mrcosim.sweep.study import pareto_front, run_sweep

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "scenarios" / "paper-table4.toml"
SHORT = {"experiment.stop_time": 0.5, "experiment.warmup": 0.1}
MS = "components.Vehicle.parameters.ms"
C0 = "components.Damper.parameters.tanh.c0_0"


def sweep_file(tmp_path: Path, *, cases=("passive", "fuzzy"), seeds=(2, 3), grid=None, fixed=None, sample=None,
               name="s.toml") -> Path:
    lines = ["[sweep]", f'scenario = "{SCENARIO}"', f"cases = {json.dumps(list(cases))}",
             f"seeds = {json.dumps(list(seeds))}", "[sweep.set]"]
    lines += [f'"{k}" = {json.dumps(v)}' for k, v in {**SHORT, **(fixed or {})}.items()]
    lines.append("[sweep.grid]")
    lines += [f'"{k}" = {json.dumps(v)}' for k, v in (grid if grid is not None else {MS: [350.0, 450.0]}).items()]
    if sample:
        lines.append("[sweep.sample]")
        lines += [sample]
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def sweep_tasks(path: Path, fmu_dir) -> tuple[list, object]:
    """The resolved points (tasks) of a sweep file, in order, and their bundle."""
    from mrcosim.sweep.study import bundle_for, make_tasks
    sweep = load_sweep(path)
    bundle, system_file = bundle_for(sweep.scenario, fmu_dir)
    return [t for _, t in make_tasks(sweep, bundle, system_file, False)], bundle


def kpi_rows(rows):
    """The rows without wall times (the only column allowed to differ between runs)."""
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]


@pytest.fixture(scope="session")
def dask_client():
    # the engine's own LocalCluster: its workers' temp dir goes with it, also what a killed worker left
    from mrcosim.sweep.engine import Engine
    with Engine(workers=2, cluster=True) as engine:
        yield engine.client


@pytest.fixture(scope="module")
def reference(tmp_path_factory, fmu_dir):
    """The standard 8-point sweep run in this process: the rows every engine must reproduce."""
    tmp = tmp_path_factory.mktemp("ref")
    sweep = load_sweep(sweep_file(tmp))
    outcome = run_sweep(sweep, tmp / "out", workers=1, progress=False, fmu_dir=fmu_dir, plots=False)
    assert outcome.count("ok") == 8
    return tmp, outcome.rows


def test_two_worker_cluster_gives_bit_identical_kpis_in_the_same_order(reference, dask_client, fmu_dir, tmp_path):
    _, rows = reference
    sweep = load_sweep(sweep_file(tmp_path))
    outcome = run_sweep(sweep, tmp_path / "out", client=dask_client, progress=False, fmu_dir=fmu_dir)
    assert kpi_rows(outcome.rows) == kpi_rows(rows)
    assert [r["index"] for r in outcome.rows] == list(range(8))


def test_engine_spreads_points_over_both_workers(dask_client, fmu_dir, tmp_path):
    from mrcosim.sweep.engine import Engine
    from mrcosim.sweep.study import bundle_for, make_tasks
    sweep = load_sweep(sweep_file(tmp_path, cases=["passive"], seeds=[2, 3]))
    bundle, system_file = bundle_for(sweep.scenario, fmu_dir)
    tasks = [t for _, t in make_tasks(sweep, bundle, system_file, False)]
    seen = []
    with Engine(client=dask_client) as engine:
        engine.map(tasks, bundle, lambda task, result: seen.append(result["worker"]))
    worker_pids = {f"{__import__('socket').gethostname()}:{pid}" for pid in dask_client.run(os.getpid).values()}
    assert len(seen) == 4 and set(seen) == worker_pids and len(worker_pids) == 2


def test_table_has_a_column_per_axis_and_kpi_and_parquet_equals_csv(reference, fmu_dir):
    import pyarrow.parquet as pq
    tmp, rows = reference
    out = tmp / "out"
    table = pq.read_table(out / "points.parquet").to_pylist()
    assert [r["rms_body_acceleration_wk"] for r in table] == [r["rms_body_acceleration_wk"] for r in rows]
    with open(out / "points.csv", encoding="utf-8") as f:
        text = list(csv.DictReader(f))
    assert [float(r["rms_dynamic_tyre_load"]) for r in text] == [r["rms_dynamic_tyre_load"] for r in rows]
    for column in ("case", "seed", MS, "rms_body_acceleration_wk", "rms_dynamic_tyre_load", "wall_time", "status",
                   "error"):
        assert column in table[0]
    assert {(r["case"], r["seed"], r[MS]) for r in table} == {
        (c, s, m) for c in ("passive", "fuzzy") for s in (2, 3) for m in (350.0, 450.0)}
    resolved = json.loads((out / "sweep.json").read_text())
    assert resolved["points"] == 8 and resolved["grid"] == {MS: [350.0, 450.0]}


def test_plots_and_pareto_front_are_written(dask_client, reference, tmp_path, fmu_dir):
    tmp, rows = reference
    sweep = load_sweep(sweep_file(tmp))
    outcome = run_sweep(sweep, tmp / "out", workers=1, progress=False, fmu_dir=fmu_dir)   # all skipped
    assert outcome.ran == 0 and outcome.skipped == 8
    names = {p.name for p in outcome.written}
    assert {"pareto.png", f"kpis_vs_{MS}.png", "pareto.csv"} <= names
    with open(tmp / "out" / "pareto.csv", encoding="utf-8") as f:
        front = list(csv.DictReader(f))
    assert 1 <= len(front) <= 4 and all(r["seeds"] == "2" for r in front)


def test_pareto_front_keeps_exactly_the_non_dominated_points():
    pts = [(1.0, 5.0), (2.0, 2.0), (3.0, 3.0), (5.0, 1.0), (2.0, 2.0), (4.0, 1.0)]
    # (3, 3) is beaten by (2, 2); (5, 1) by (4, 1); the two equal (2, 2) do not beat each other
    assert pareto_front(pts) == [0, 1, 4, 5]


def test_point_equals_mrcosim_run_of_the_same_point(reference, fmu_dir):
    _, rows = reference
    row = next(r for r in rows if r["case"] == "fuzzy" and r["seed"] == 3 and r[MS] == 450.0)
    result = master_run(SCENARIO, fmu_dir=fmu_dir, overrides=[
        "experiment.stop_time=0.5", "experiment.warmup=0.1", "experiment.seeds=[3]",
        "cases.fuzzy.components.Vehicle.parameters.ms=450.0"])
    run = next(r for r in result.runs if r.name == "fuzzy")
    assert {k: row[k] for k in run.kpis} == run.kpis


def test_resume_skips_finished_points_and_reruns_a_missing_one(reference, tmp_path, fmu_dir):
    import shutil
    tmp, rows = reference
    out = tmp_path / "out"
    shutil.copytree(tmp / "out", out)
    removed = sorted((out / "points").glob("*.json"))[3]
    removed.unlink()
    sweep = load_sweep(sweep_file(tmp_path))
    outcome = run_sweep(sweep, out, workers=1, progress=False, fmu_dir=fmu_dir, plots=False)
    assert (outcome.ran, outcome.skipped) == (1, 7)
    assert removed.is_file()
    assert kpi_rows(outcome.rows) == kpi_rows(rows)


def test_changing_a_point_changes_its_key_and_reruns_only_that(reference, tmp_path, fmu_dir):
    import shutil
    tmp, _ = reference
    out = tmp_path / "out"
    shutil.copytree(tmp / "out", out)
    sweep = load_sweep(sweep_file(tmp_path, grid={MS: [350.0, 451.0]}))
    outcome = run_sweep(sweep, out, workers=1, progress=False, fmu_dir=fmu_dir, plots=False)
    assert (outcome.ran, outcome.skipped) == (4, 4)


def test_failing_point_is_recorded_with_its_error_and_the_rest_go_on(tmp_path, dask_client, fmu_dir):
    sweep = load_sweep(sweep_file(tmp_path, cases=["passive"], seeds=[2], grid={C0: [1000.0, 1e7]}))
    outcome = run_sweep(sweep, tmp_path / "out", client=dask_client, progress=False, fmu_dir=fmu_dir, plots=False)
    by_c0 = {r[C0]: r for r in outcome.rows}
    assert by_c0[1000.0]["status"] == "ok" and by_c0[1000.0]["error"] == ""
    bad = by_c0[1e7]
    # c0 = 1e7 N.s/m makes the held-force coupling blow up: the master's plausibility check stops it
    assert bad["status"] == "failed" and bad["error"].startswith("diverged at t = ") and "\n" not in bad["error"]
    # a failed simulation is a result: the same sweep again does not re-run it
    again = run_sweep(sweep, tmp_path / "out", workers=1, progress=False, fmu_dir=fmu_dir, plots=False)
    assert (again.ran, again.skipped) == (0, 2)


def test_cli_sweep_exits_1_naming_the_failed_point(tmp_path, fmu_dir, capsys):
    path = sweep_file(tmp_path, cases=["passive"], seeds=[2], grid={C0: [1e7]})
    code = cli.main(["sweep", str(path), "--out", str(tmp_path / "o"), "--workers", "1", "--fmu-dir", str(fmu_dir)])
    captured = capsys.readouterr()
    assert code == 1
    assert "point 0 (passive, seed 2): failed:" in captured.err


def test_killed_worker_costs_a_retry_not_a_result(dask_client, tmp_path, fmu_dir):
    sweep = load_sweep(sweep_file(tmp_path, cases=["fuzzy"], fixed={"experiment.stop_time": 1.5}))
    ref = run_sweep(sweep, tmp_path / "ref", workers=1, progress=False, fmu_dir=fmu_dir, plots=False)
    pids_before = dask_client.run(os.getpid)
    box = {}
    thread = threading.Thread(target=lambda: box.setdefault("outcome", run_sweep(
        sweep, tmp_path / "out", client=dask_client, progress=False, fmu_dir=fmu_dir, plots=False)))
    thread.start()
    deadline = time.monotonic() + 60
    victim = None
    while time.monotonic() < deadline and victim is None:   # a worker busy with a point
        busy = [w for w, tasks in dask_client.processing().items() if tasks]
        if busy and list((tmp_path / "out" / "points").glob("*.json")) == []:
            time.sleep(0.3)
            victim = busy[0]
        time.sleep(0.05)
    assert victim is not None, "no worker started a point within 60 s"
    os.kill(pids_before[victim], signal.SIGKILL)
    thread.join(timeout=180)
    assert not thread.is_alive()
    outcome = box["outcome"]
    assert [r["status"] for r in outcome.rows] == ["ok"] * 4
    assert kpi_rows(outcome.rows) == kpi_rows(ref.rows)
    dask_client.wait_for_workers(2, timeout=60)
    assert pids_before[victim] not in dask_client.run(os.getpid).values()


def make_certificates(folder: Path) -> Path:
    """The CA, node and client keys and certificates, made by the openssl commands docs/sweeps.md shows."""
    import shlex
    docs = (REPO / "docs" / "sweeps.md").read_text(encoding="utf-8")
    commands = [line.strip() for line in docs.splitlines() if line.startswith("    openssl ")]
    assert len(commands) == 5, commands
    folder.mkdir()
    for command in commands:
        subprocess.run(shlex.split(command), cwd=folder, check=True, capture_output=True, timeout=120)
    return folder


@pytest.mark.skipif(__import__("shutil").which("openssl") is None, reason="needs the openssl command")
def test_tls_scheduler_and_workers_as_separate_processes(reference, tmp_path, fmu_dir):
    """`dask scheduler` + `dask worker` with TLS as docs/sweeps.md shows them (on 127.0.0.1); the CLI finds the
    scheduler through DASK_SCHEDULER_ADDRESS and connects with the client's certificate; without it, or with a
    certificate another CA signed, nobody connects."""
    from distributed import Client
    from distributed.security import Security
    _, rows = reference
    certs = make_certificates(tmp_path / "certs")
    node = ["--tls-ca-file", str(certs / "ca.pem"), "--tls-cert", str(certs / "node.pem"),
            "--tls-key", str(certs / "node.key")]
    client = ["--tls-ca-file", str(certs / "ca.pem"), "--tls-cert", str(certs / "client.pem"),
              "--tls-key", str(certs / "client.key")]
    bin_dir = Path(sys.executable).parent
    sched_file = tmp_path / "scheduler.json"
    env = {k: v for k, v in os.environ.items() if k != "DASK_SCHEDULER_ADDRESS"}
    procs = []
    try:
        procs.append(subprocess.Popen([str(bin_dir / "dask"), "scheduler", "--protocol", "tls", "--host", "127.0.0.1",
                                       "--port", "0", "--no-dashboard", *node, "--scheduler-file", str(sched_file)],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                                      start_new_session=True))
        deadline = time.monotonic() + 60
        while not sched_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tls://127.0.0.1:")
        procs.append(subprocess.Popen([str(bin_dir / "dask"), "worker", address, "--nworkers", "2", "--nthreads",
                                       "1", "--host", "127.0.0.1", "--no-dashboard", *node,
                                       "--local-directory", str(tmp_path / "workers")],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                                      start_new_session=True))
        path = sweep_file(tmp_path)
        mrcosim = [str(bin_dir / "mrcosim"), "sweep", str(path), "--out", str(tmp_path / "out"),
                   "--fmu-dir", str(fmu_dir)]
        env_sched = {**env, "DASK_SCHEDULER_ADDRESS": address}
        refused = subprocess.run(mrcosim, env=env_sched, capture_output=True, text=True, timeout=120)
        assert refused.returncode != 0
        assert "speaks TLS: give --tls-ca-file, --tls-cert and --tls-key" in refused.stderr
        assert "Traceback" not in refused.stderr and not (tmp_path / "out" / "points").exists()
        with pytest.raises(Exception):   # a certificate, but one another CA signed
            Client(address, timeout=3, security=Security.temporary())
        with pytest.raises((OSError, TimeoutError)):   # plain TCP to the TLS port
            Client("tcp://" + address.split("://", 1)[1], timeout=3)
        done = subprocess.run([*mrcosim, *client], env=env_sched, capture_output=True, text=True, timeout=240)
        assert done.returncode == 0, done.stderr[-2000:]
        assert f"on the Dask scheduler at {address}" in done.stderr and "warning" not in done.stderr
        # the same credentials from the Dask configuration instead of the options (one point)
        config = {"DASK_DISTRIBUTED__COMM__REQUIRE_ENCRYPTION": "True",
                  "DASK_DISTRIBUTED__COMM__TLS__CA_FILE": str(certs / "ca.pem"),
                  "DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT": str(certs / "client.pem"),
                  "DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY": str(certs / "client.key")}
        one = sweep_file(tmp_path, cases=["passive"], seeds=[2], grid={MS: [400.0]}, name="one.toml")
        by_config = subprocess.run([str(bin_dir / "mrcosim"), "sweep", str(one), "--out", str(tmp_path / "one"),
                                    "--fmu-dir", str(fmu_dir)], env={**env_sched, **config},
                                   capture_output=True, text=True, timeout=240)
        assert by_config.returncode == 0, by_config.stderr[-2000:]
    finally:
        for p in reversed(procs):
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=30)
    with open(tmp_path / "out" / "points.csv", encoding="utf-8") as f:
        got = [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(f)]
    with open(reference[0] / "out" / "points.csv", encoding="utf-8") as f:
        want = [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(f)]
    assert got == want


def test_interrupt_keeps_finished_points_and_exits_130(tmp_path, fmu_dir, monkeypatch, capsys):
    """Ctrl-C arrives as KeyboardInterrupt in the result loop: kept points, a table, exit code 130."""
    from mrcosim.sweep import engine as engine_module
    real = engine_module.run_point
    calls = []

    def interrupting(task, bundle):
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append(task.key)
        return real(task, bundle)
    monkeypatch.setattr(engine_module, "run_point", interrupting)
    path = sweep_file(tmp_path)
    code = cli.main(["sweep", str(path), "--out", str(tmp_path / "o"), "--workers", "1", "--fmu-dir", str(fmu_dir)])
    assert code == 130
    assert "interrupted" in capsys.readouterr().err
    assert len(list((tmp_path / "o" / "points").glob("*.json"))) == 2
    with open(tmp_path / "o" / "points.csv", encoding="utf-8") as f:
        assert len(list(csv.DictReader(f))) == 2
    monkeypatch.setattr(engine_module, "run_point", real)
    outcome = run_sweep(load_sweep(path), tmp_path / "o", workers=1, progress=False, fmu_dir=fmu_dir, plots=False)
    assert (outcome.ran, outcome.skipped) == (6, 2)


def test_series_only_on_request(tmp_path, fmu_dir):
    path = sweep_file(tmp_path, cases=["passive"], seeds=[2], grid={MS: [391.0]})
    out = tmp_path / "o"
    run_sweep(load_sweep(path), out, workers=1, progress=False, fmu_dir=fmu_dir, plots=False)
    assert not (out / "series").exists()
    outcome = run_sweep(load_sweep(path), out, workers=1, progress=False, fmu_dir=fmu_dir, plots=False, series=True)
    assert outcome.ran == 1   # the point is re-run for its series
    (series,) = (out / "series").glob("*.csv")
    header = series.read_text().splitlines()[0]
    assert header.startswith('"time","Road.road_height"')
    assert len(series.read_text().splitlines()) == 1 + 501


@pytest.mark.parametrize("method, n", [("sobol", 4), ("lhs", 3)])
def test_sample_points_are_seeded_and_inside_the_ranges(tmp_path, fmu_dir, method, n):
    sample = f'method = "{method}"\nn = {n}\nseed = 7\nranges = {{ "components.Vehicle.parameters.ks" = [40000.0, 80000.0] }}'
    path = sweep_file(tmp_path, sample=sample)
    a, b = load_sweep(path).points(), load_sweep(path).points()
    assert len(a) == 2 * 2 * 2 * n   # cases x seeds x grid x sample
    assert a == b
    ks = {p.axes["components.Vehicle.parameters.ks"] for p in a}
    assert len(ks) == n and all(40000.0 <= v <= 80000.0 for v in ks)


def test_parameter_names_with_dots_need_no_quotes(tmp_path, fmu_dir):
    key = "components.Controller.parameters.fuzzy.output_gain"
    sweep = load_sweep(sweep_file(tmp_path, cases=["fuzzy"], seeds=[2], grid={key: [0.1, 0.2]}))
    outcome = run_sweep(sweep, tmp_path / "o", workers=1, progress=False, fmu_dir=fmu_dir, plots=False)
    low, high = (r["rms_body_acceleration_wk"] for r in outcome.rows)
    assert low != high   # the axis reaches the FMU (the case's own tuned set does not shadow it)


BAD = [
    ("[sweep]\n", "sweep.scenario", "expected the path of a scenario file"),
    ('[sweep]\nscenario = "nope.toml"\n', "sweep.scenario", "not found"),
    ('[sweep]\nscenario = "{S}"\ncolour = 1\n', "sweep.colour", "unknown key"),
    ('[sweep]\nscenario = "{S}"\ncases = ["fuzy"]\n', "sweep.cases", "no case named 'fuzy'"),
    ('[sweep]\nscenario = "{S}"\nseeds = [1, 1]\n', "sweep.seeds", "repeated seed"),
    ('[sweep]\nscenario = "{S}"\nseeds = "1"\n', "sweep.seeds", "list of integers"),
    ('[sweep]\nscenario = "{S}"\n[sweep.grid]\n"components.Vehicle.parameters.ms" = []\n',
     "sweep.grid.components.Vehicle.parameters.ms", "non-empty list"),
    ('[sweep]\nscenario = "{S}"\n[sweep.grid]\n"components.Vehicle.parameters.mss" = [1.0]\n',
     "sweep.grid.components.Vehicle.parameters.mss", "mss"),
    ('[sweep]\nscenario = "{S}"\n[sweep.grid]\n"components.Vehicle.parameters.ms" = [350.0, "heavy"]\n',
     "sweep.grid.components.Vehicle.parameters.ms", "is Real, got 'heavy'"),
    ('[sweep]\nscenario = "{S}"\n[sweep.grid]\n"components.Wing.parameters.span" = [1.0]\n',
     "sweep.grid.components.Wing.parameters.span", "no component 'Wing'"),
    ('[sweep]\nscenario = "{S}"\n[sweep.grid]\n"experiment.seeds" = [[1]]\n', "sweep.grid.experiment.seeds",
     "sweep.seeds"),
    ('[sweep]\nscenario = "{S}"\n[sweep.grid]\n"experiment.step" = [0.0]\n', "sweep.grid.experiment.step",
     "expected a number > 0"),
    ('[sweep]\nscenario = "{S}"\n[sweep.grid]\n"components.Vehicle.parameters.ms" = [1.0, 1.0]\n',
     "sweep.grid.components.Vehicle.parameters.ms", "repeated value"),
    ('[sweep]\nscenario = "{S}"\n[sweep.sample]\nmethod = "halton"\nn = 4\nseed = 1\n'
     'ranges = {{ "components.Vehicle.parameters.ks" = [1.0, 2.0] }}\n', "sweep.sample.method", "sobol, lhs"),
    ('[sweep]\nscenario = "{S}"\n[sweep.sample]\nn = 5\nseed = 1\n'
     'ranges = {{ "components.Vehicle.parameters.ks" = [1.0, 2.0] }}\n', "sweep.sample.n", "power of 2"),
    ('[sweep]\nscenario = "{S}"\n[sweep.sample]\nn = 4\n'
     'ranges = {{ "components.Vehicle.parameters.ks" = [1.0, 2.0] }}\n', "sweep.sample.seed", "seeded"),
    ('[sweep]\nscenario = "{S}"\n[sweep.sample]\nn = 4\nseed = 1\n'
     'ranges = {{ "components.Vehicle.parameters.ks" = [2.0, 1.0] }}\n',
     "sweep.sample.ranges.components.Vehicle.parameters.ks", "low < high"),
    ('[sweep]\nscenario = "{S}"\n[sweep.set]\n"experiment.stop_time" = -1.0\n', "sweep.scenario",
     "experiment.stop_time"),
    ('[sweep\n', "", "not valid TOML"),
]


@pytest.mark.parametrize("text, key, fragment", BAD, ids=[f"{i}-{b[1] or 'toml'}" for i, b in enumerate(BAD)])
def test_bad_sweep_file_gives_one_line_naming_file_and_key(tmp_path, fmu_dir, capsys, text, key, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(text.replace("{S}", str(SCENARIO)).replace("{{", "{").replace("}}", "}"), encoding="utf-8")
    code = cli.main(["sweep", str(path), "--out", str(tmp_path / "o"), "--fmu-dir", str(fmu_dir)])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"mrcosim: error: {path}")
    if key:
        assert f"key '{key}'" in lines[0]
    assert fragment in lines[0]
    assert not (tmp_path / "o").exists()   # nothing ran, nothing written


def test_run_jobs_writes_the_same_files_as_a_sequential_run(tmp_path, fmu_dir, capsys):
    args = [str(SCENARIO), "--stop-time", "0.5", "--set", "experiment.warmup=0.1", "--set",
            "experiment.seeds=[2, 3]", "--fmu-dir", str(fmu_dir), "--plots"]   # the plots too: the same bytes
    assert cli.main(["run", *args, "--out", str(tmp_path / "seq"), "--jobs", "1"]) == 0
    assert cli.main(["run", *args, "--out", str(tmp_path / "par"), "--jobs", "2"]) == 0
    out = capsys.readouterr().out
    seq = sorted(p.relative_to(tmp_path / "seq") for p in (tmp_path / "seq").rglob("*") if p.is_file())
    par = sorted(p.relative_to(tmp_path / "par") for p in (tmp_path / "par").rglob("*") if p.is_file())
    assert seq == par and len(seq) == 6 * 2 + 4   # + summary.json, the manifest and two plots
    for rel in seq:
        assert (tmp_path / "seq" / rel).read_bytes() == (tmp_path / "par" / rel).read_bytes(), rel
    assert out.count("wrote 15 files") == 2


def test_run_jobs_result_equals_sequential_run_in_order(dask_client, fmu_dir):
    from mrcosim.master.scenario import load_scenario
    from mrcosim.sweep.runs import run_parallel
    sc = load_scenario(SCENARIO, ["experiment.stop_time=0.5", "experiment.warmup=0.1", "experiment.seeds=[2, 3]"])
    seq = master_run(sc, fmu_dir=fmu_dir)
    par = run_parallel(sc, client=dask_client, fmu_dir=fmu_dir)
    assert [r.label for r in par.runs] == [r.label for r in seq.runs]
    for a, b in zip(seq.runs, par.runs):
        assert a.kpis == b.kpis and a.complete == b.complete and a.parameters == b.parameters
        assert a.columns.keys() == b.columns.keys()
        assert all((a.columns[k] == b.columns[k]).all() for k in a.columns)
    assert (par.order, par.loop_breaks, par.warnings) == (seq.order, seq.loop_breaks, seq.warnings)


def test_sweep_error_class_is_a_value_error():
    assert issubclass(SweepError, ValueError)


@pytest.mark.parametrize("path", sorted((REPO / "scenarios" / "sweeps").glob("*.toml")), ids=lambda p: p.name)
def test_shipped_sweep_and_tune_files_load(path, fmu_dir):
    from mrcosim.sweep.tune import load_tune
    if path.name.startswith("tune-"):
        spec = load_tune(path, fmu_dir=fmu_dir)
        assert spec.parameters and not set(spec.train_seeds) & set(spec.test_seeds)
    else:
        sweep = load_sweep(path, fmu_dir=fmu_dir)
        assert len(sweep.points()) >= 2


@pytest.mark.parametrize("engine_args", [[], ["--dashboard"]], ids=["local-pool", "dask-local-cluster"])
def test_sigint_on_local_workers_stops_cleanly_keeps_points_and_exits_130(tmp_path, fmu_dir, engine_args):
    """A real SIGINT to `mrcosim sweep --workers 2`, on the local pool (the default) and on the LocalCluster
    (--dashboard): no worker left, points kept, 130."""
    from process_harness import interrupt_when, no_process_left
    path = sweep_file(tmp_path, cases=["passive", "fuzzy"], seeds=[2, 3, 4], fixed={"experiment.stop_time": 1.0},
                      grid={MS: [350.0, 400.0, 450.0]})
    out = tmp_path / "out"
    proc, children, err = interrupt_when(["sweep", path, "--out", out, "--workers", "2", "--fmu-dir", fmu_dir,
                                          *engine_args],
                                         lambda c: len(list((out / "points").glob("*.json"))) >= 2)
    assert children, "no worker processes"
    assert proc.returncode == 130, err[-2000:]
    assert "interrupted: the finished points are kept" in err
    kept = len(list((out / "points").glob("*.json")))
    assert 2 <= kept < 18
    with open(out / "points.csv", encoding="utf-8") as f:
        assert len(list(csv.DictReader(f))) == kept
    assert no_process_left(children)
