"""What crosses a boundary in a study is not trusted (issue 16, items 1-3 and 8; docs/sweeps.md, "Security").

* the temp dir: a same-size FMU planted where main cached bundles is never loaded; a point leaves nothing
  there (``point.materialized``);
* a worker's result: one that names another point or bundle, lacks a KPI or carries NaN is a failed point
  (``point.check_result``), also when it arrives from a worker of a real cluster;
* the LocalCluster: TLS with credentials of its own, so a client without them cannot connect; no HTTP
  server on 8787 (``Engine``);
* a KPI that cannot be computed: a failed KPI in a kept result, a failed point never retried.

One LocalCluster of one worker serves the module (``engine``); the points are 0.5 s of the paper-table4
quarter car, as in test_sweep.py.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
from pathlib import Path

import pytest

from mrcosim import cli
from mrcosim.sweep import engine as engine_module
from mrcosim.sweep.definition import load_sweep
from mrcosim.sweep import point as point_module
from mrcosim.sweep.point import Bundle, run_point
from mrcosim.sweep.study import bundle_for, make_tasks, run_sweep

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from test_sweep import MS, SCENARIO, SHORT, sweep_file  # noqa: E402

LINEAR = SCENARIO.parent / "passive-linear.toml"   # one case, no seeds: one run
SHORT_RUN = ["--stop-time", "0.5", "--set", "experiment.warmup=0.1"]
KPIS = tuple(__import__("mrcosim.master.results", fromlist=["KPI_UNITS"]).KPI_UNITS)
HUGE_MASS = 1e308   # passes the FMU's range check; (ms + mu) * g is inf, so the relative tyre load is not a number


@pytest.fixture(scope="module")
def point(fmu_dir, tmp_path_factory):
    """One resolved point (task) of the short quarter car and its bundle."""
    sweep = load_sweep(sweep_file(tmp_path_factory.mktemp("point"), cases=["passive"], seeds=[2], grid={MS: [400.0]}))
    bundle, system_file = bundle_for(sweep.scenario, fmu_dir)
    (_, task), = make_tasks(sweep, bundle, system_file, False)
    return task, bundle


@pytest.fixture(scope="module")
def good(point):
    task, bundle = point
    result = run_point(task, bundle)
    assert result["status"] == "ok", result["error"]
    return result


@pytest.fixture(scope="module")
def engine():
    from mrcosim.sweep.engine import Engine
    with Engine(workers=1, cluster=True) as e:
        yield e


# -- item 1: the temp dir ------------------------------------------------------------------------------------

def test_planted_same_size_fmu_in_the_old_bundle_cache_is_not_loaded(point, good, tmp_path, monkeypatch):
    task, bundle = point
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    planted = tmp_path / "mrcosim-bundles" / bundle.digest[:32]
    planted.mkdir(parents=True)
    os.chmod(planted, 0o777)   # another user's folder, open to all
    data = dict(bundle.files)["Road.fmu"]
    (planted / "Road.fmu").write_bytes(b"\0" * len(data))   # same size, other bytes
    result = run_point(task, bundle)
    assert result["status"] == "ok", result["error"]
    assert result["kpis"] == good["kpis"]
    assert (planted / "Road.fmu").read_bytes() == b"\0" * len(data)   # neither used nor "repaired"


def test_a_point_leaves_nothing_in_the_temp_dir(point, tmp_path, monkeypatch):
    task, bundle = point
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    assert run_point(task, bundle)["status"] == "ok"
    assert list(tmp_path.iterdir()) == []


def test_mrcosim_run_leaves_nothing_in_the_temp_dir(fmu_dir, tmp_path, monkeypatch, capsys):
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr("tempfile.tempdir", str(scratch))
    # one run and --jobs 2: the engine runs it in this process through run_point (main left its bundle here)
    code = cli.main(["run", str(LINEAR), *SHORT_RUN, "--out", str(tmp_path / "out"), "--fmu-dir", str(fmu_dir),
                     "--jobs", "2"])
    capsys.readouterr()
    assert code == 0
    assert list(scratch.iterdir()) == []


def test_a_bundle_whose_bytes_do_not_match_its_digest_fails_the_point(point):
    task, bundle = point
    files = tuple((name, data[:-1] + bytes([data[-1] ^ 1]) if name == "Road.fmu" else data)
                  for name, data in bundle.files)
    result = run_point(task, Bundle(files, bundle.digest))
    assert result["status"] == "failed" and "do not match its digest" in result["error"]


@pytest.mark.parametrize("name", ["../Road.fmu", ".hidden", "a/b.fmu"])
def test_a_bundle_file_name_that_is_not_a_plain_name_fails_the_point(point, name):
    task, bundle = point
    files = tuple(sorted(bundle.files + ((name, b"x"),)))
    result = run_point(task, Bundle(files, point_module._digest(files)))
    assert result["status"] == "failed" and "not a plain file name" in result["error"]


# -- item 2: a worker's result is checked on arrival ------------------------------------------------------------

def _without(d, key):
    return {k: v for k, v in d.items() if k != key}


MALICIOUS = {
    "wrong-key": (lambda r: {**r, "key": "0" * 24}, "names point 000000000000000000000000"),
    "wrong-bundle": (lambda r: {**r, "bundle": "f" * 64}, "computed from bundle ffffffffffff"),
    "missing-kpi": (lambda r: {**r, "kpis": _without(r["kpis"], "rms_dynamic_tyre_load")},
                    "KPI(s) missing: rms_dynamic_tyre_load"),
    "nan-kpi": (lambda r: {**r, "kpis": {**r["kpis"], "rms_body_acceleration_wk": math.nan}},
                "not a finite number: rms_body_acceleration_wk"),
    "inf-kpi": (lambda r: {**r, "kpis": {**r["kpis"], "peak_tyre_deflection": math.inf}},
                "not a finite number: peak_tyre_deflection"),
    "string-kpi": (lambda r: {**r, "kpis": {**r["kpis"], "rms_tyre_deflection": "0.1"}},
                   "not a finite number: rms_tyre_deflection"),
    "extra-kpi": (lambda r: {**r, "kpis": {**r["kpis"], "x": 1.0}}, "unknown KPI(s): x"),
    "no-kpis": (lambda r: {**r, "kpis": {}}, "KPI(s) missing"),
    "empty": (lambda r: {}, "names point None"),
    "not-a-dict": (lambda r: [r], "a list, not a result"),
    "bad-status": (lambda r: {**r, "status": "great"}, "unknown status great"),
}


@pytest.mark.parametrize("case", list(MALICIOUS))
def test_a_forged_or_broken_result_is_a_failed_point(point, good, case):
    task, bundle = point
    forge, reason = MALICIOUS[case]
    checked = point_module.check_result(task, bundle, forge(good), KPIS)
    assert checked["status"] == "failed"
    assert checked["error"].startswith("rejected the worker's result: ") and reason in checked["error"]
    assert "\n" not in checked["error"]


def test_an_honest_result_passes_the_check_unchanged(point, good):
    task, bundle = point
    checked = point_module.check_result(task, bundle, good, KPIS)
    assert checked["status"] == "ok" and checked["kpis"] == good["kpis"] and checked["error"] == ""


def forged_run_point(task, bundle):
    """What a malicious worker returns: a result that looks ok, without any KPI."""
    return {"key": task.key, "bundle": bundle.digest, "kpis": {}, "status": "ok", "error": "", "wall_time": 0.1}


def raising_run_point(task, bundle):
    """A point function that raises (a deterministic failure); counts its calls in a file beside the bundle."""
    marker = Path(os.environ["MRCOSIM_TEST_CALLS"])
    with open(marker, "a", encoding="utf-8") as f:
        f.write("x")
    raise RuntimeError("a deterministic failure")


@pytest.fixture
def by_value():
    """This module's functions travel to the workers by value (the workers cannot import the test module)."""
    import cloudpickle
    module = sys.modules[__name__]
    cloudpickle.register_pickle_by_value(module)
    yield
    cloudpickle.unregister_pickle_by_value(module)


def test_a_malicious_worker_result_is_stored_as_failed_not_ok(engine, point, by_value, monkeypatch, tmp_path):
    task, bundle = point
    monkeypatch.setattr(engine_module, "run_point", forged_run_point)
    got = []
    engine.map([task], bundle, lambda t, r: got.append(r))
    (result,) = got
    assert result["status"] == "failed" and "KPI(s) missing" in result["error"]


# -- item 3: the LocalCluster keeps other local processes out ---------------------------------------------------

def test_local_cluster_speaks_tls_and_a_client_without_its_credentials_cannot_connect(engine):
    from distributed import Client
    from distributed.security import Security
    address = engine.client.scheduler.address
    assert address.startswith("tls://127.0.0.1:")
    with pytest.raises((OSError, TimeoutError)):   # plain TCP to the TLS port: the handshake never completes
        Client("tcp://" + address.split("://", 1)[1], timeout=3)
    with pytest.raises(Exception):                 # TLS, but a certificate the cluster's CA did not sign
        Client(address, timeout=3, security=Security.temporary())
    with pytest.raises(Exception):                 # TLS without any certificate
        Client(address, timeout=3)


@pytest.mark.alone   # every listening port of this process tree counts: another test's server would too
def test_local_cluster_has_no_http_server_without_dashboard(engine):
    """Every port the cluster listens on is one of its TLS comm addresses: no dashboard, no HTTP."""
    import psutil
    me = psutil.Process()
    info = engine.client.scheduler_info()
    comm = {engine.client.scheduler.address, *info["workers"], *(w["nanny"] for w in info["workers"].values())}
    assert all(a.startswith("tls://127.0.0.1:") for a in comm)
    listening = {c.laddr.port for p in [me, *me.children(recursive=True)]
                 for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN}
    assert 8787 not in listening
    assert listening == {int(a.rsplit(":", 1)[1]) for a in comm}


# -- item 8: a KPI that cannot be computed; a deterministic failure -------------------------------------------

def test_a_kpi_that_cannot_be_computed_fails_alone():
    import numpy as np
    from mrcosim.metrics import kpi_values
    t = np.arange(0, 1.0, 1e-3)
    signals = {k: np.sin(2 * np.pi * 3 * t) * 1e-2 for k in ("body_acceleration", "suspension_deflection",
                                                           "tyre_deflection")}
    values, failures = kpi_values(t, signals, warmup=0.1, kt=2e5, static_load=math.inf)
    assert list(failures) == ["rms_dynamic_tyre_load_relative"] and "static_load" in failures[
        "rms_dynamic_tyre_load_relative"]
    assert len(values) == len(KPIS) - 1 and all(math.isfinite(v) for v in values.values())


@pytest.mark.parametrize("jobs", ["1", "2"], ids=["sequential", "engine"])
def test_mrcosim_run_keeps_a_run_whose_kpi_cannot_be_computed(fmu_dir, tmp_path, capsys, jobs):
    code = cli.main(["run", str(LINEAR), *SHORT_RUN, "--set", f"{MS}={HUGE_MASS}", "--out", str(tmp_path / "out"),
                     "--fmu-dir", str(fmu_dir), "--jobs", jobs])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" not in err
    (line,) = [line for line in err.splitlines() if line.startswith("error: ")]
    assert "KPI rms_dynamic_tyre_load_relative not computed: static_load must be finite" in line
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    (case,) = summary["cases"]
    assert not case["complete"] and "rms_dynamic_tyre_load_relative" in case["error"]
    assert (tmp_path / "out" / "passive-linear" / "results.csv").is_file() or any(
        (tmp_path / "out").glob("*/results.csv"))   # the time series are kept


def test_sweep_in_process_keeps_the_point_whose_kpi_cannot_be_computed_as_failed(fmu_dir, tmp_path):
    sweep = load_sweep(sweep_file(tmp_path, cases=["passive"], seeds=[2], grid={MS: [400.0, HUGE_MASS]}))
    outcome = run_sweep(sweep, tmp_path / "out", workers=1, progress=False, fmu_dir=fmu_dir, plots=False)
    by_ms = {r[MS]: r for r in outcome.rows}
    assert by_ms[400.0]["status"] == "ok"
    bad = by_ms[HUGE_MASS]
    assert bad["status"] == "failed" and "rms_dynamic_tyre_load_relative" in bad["error"] and "\n" not in bad["error"]
    assert (tmp_path / "out" / "points.csv").is_file()
    again = run_sweep(sweep, tmp_path / "out", workers=1, progress=False, fmu_dir=fmu_dir, plots=False)
    assert (again.ran, again.skipped) == (0, 2)   # a failed point is a result: not run again


def test_a_point_that_raises_on_a_worker_is_failed_once_not_retried(engine, point, by_value, monkeypatch, tmp_path):
    task, bundle = point
    calls = tmp_path / "calls"
    engine.client.run(lambda path=str(calls): os.environ.__setitem__("MRCOSIM_TEST_CALLS", path))
    monkeypatch.setattr(engine_module, "run_point", raising_run_point)
    got = []
    engine.map([task], bundle, lambda t, r: got.append(r))
    (result,) = got
    assert result["status"] == "failed" and "a deterministic failure" in result["error"]
    assert calls.read_text() == "x"   # run once: main retried it 3 times, then called it lost


def test_a_cluster_worker_writes_a_bundle_once_for_all_its_points(engine, point, good):
    """Issue 17 item 3: the worker's folder is its own (BundleFolders plugin, test_sweep_reuse.py), made once."""
    task, bundle = point
    got = []
    engine.map([task, task], bundle, lambda t, r: got.append(r))
    assert [r["status"] for r in got] == ["ok", "ok"] and all(r["kpis"] == good["kpis"] for r in got)

    def folders(digest):
        import os
        from mrcosim.sweep import point
        return [str(e.folder) for k, e in point._WORKER_FOLDERS.items() if k[0] == os.getpid() and k[2] == digest]
    (made,), = engine.client.run(folders, bundle.digest).values()
    assert os.path.isdir(made) and oct(os.stat(made).st_mode & 0o777) == "0o700"
