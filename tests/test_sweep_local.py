"""The engine's local worker processes (``sweep/local.py``, issue 17 item 3): what the LocalCluster gave,
without Dask.

* the same bits, in the same order, as in this process, spread over both workers;
* a worker killed mid-point: the point runs again on its replacement; a point whose workers always
  die is lost with one line and the others go on;
* a point that raises is failed once, not retried; a reply that is not plain data is rejected
  before ``check_result`` sees it;
* nothing listens: the workers hold no inet socket, the engine opens no port;
* the workers' temp dir is the engine's scratch folder, gone when the engine closes.

Points are 0.5 s of the paper-table4 quarter car, as in test_sweep.py.
"""
from __future__ import annotations

import functools
import os
import pickle
import signal
import sys
import tempfile
from pathlib import Path

import pytest

from mrcosim.sweep import engine as engine_module
from mrcosim.sweep import local
from mrcosim.sweep.definition import load_sweep
from mrcosim.sweep.engine import Engine
from mrcosim.sweep.point import run_point
from mrcosim.sweep.study import run_sweep

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))   # the workers import this module by name for the functions below
from test_sweep import kpi_rows, sweep_file, sweep_tasks  # noqa: E402


@pytest.fixture(scope="module")
def points(fmu_dir, tmp_path_factory):
    """Four resolved points (passive, seeds 2 and 3, two masses) and their bundle."""
    return sweep_tasks(sweep_file(tmp_path_factory.mktemp("local"), cases=["passive"], seeds=[2, 3]), fmu_dir)


@pytest.fixture(scope="module")
def serial(points):
    tasks, bundle = points
    return [run_point(t, bundle) for t in tasks]


@pytest.fixture(scope="module")
def pool():
    with Engine(workers=2) as engine:
        assert engine.local_pool and engine.describe() == "2 local worker processes"
        yield engine


def collect(engine, tasks, bundle):
    got = {}
    engine.map(tasks, bundle, lambda t, r: got.__setitem__(t.key, r))
    return [got[t.key] for t in tasks]


# -- functions the workers run in place of run_point (imported by name there) -----------------------------

def die_on(task, bundle, key, marker):
    """SIGKILL this worker on point ``key``, the first time only (a marker file records it), else run it."""
    if task.key == key and not os.path.exists(marker):
        Path(marker).write_text("killed")
        os.kill(os.getpid(), signal.SIGKILL)
    return run_point(task, bundle)


def always_die_on(task, bundle, key):
    if task.key == key:
        os.kill(os.getpid(), signal.SIGKILL)
    return run_point(task, bundle)


def raise_counting(task, bundle, calls):
    with open(calls, "a", encoding="utf-8") as f:
        f.write("x")
    raise RuntimeError("a deterministic failure")


class Evil:
    def __reduce__(self):
        return (os.system, ("true",))


def forge(task, bundle):
    """What a malicious worker returns: a result that looks ok, without any KPI."""
    return {"key": task.key, "bundle": bundle.digest, "kpis": {}, "status": "ok", "error": "", "wall_time": 0.1}


def return_a_global(task, bundle):
    return {"key": task.key, "evil": Evil()}


def where_am_i(task, bundle):
    import psutil
    return {"pid": os.getpid(), "tmp": tempfile.gettempdir(), "env": os.environ.get("TMPDIR"),
            "inet": len(psutil.Process().net_connections(kind="inet"))}


# -- the tests ------------------------------------------------------------------------------------------------

def test_pool_gives_the_in_process_bits_over_both_workers(pool, points, serial):
    tasks, bundle = points
    results = collect(pool, tasks, bundle)
    assert [r["status"] for r in results] == ["ok"] * 4
    assert [r["kpis"] for r in results] == [r["kpis"] for r in serial]
    workers = {int(r["worker"].rsplit(":", 1)[1]) for r in results}
    assert workers == set(pool.worker_pids()) and len(workers) == 2 and os.getpid() not in workers


def test_sweep_on_two_local_workers_writes_the_in_process_rows(fmu_dir, tmp_path):
    sweep = load_sweep(sweep_file(tmp_path))
    one = run_sweep(sweep, tmp_path / "one", workers=1, progress=False, fmu_dir=fmu_dir, plots=False)
    two = run_sweep(sweep, tmp_path / "two", workers=2, progress=False, fmu_dir=fmu_dir, plots=False)
    assert kpi_rows(two.rows) == kpi_rows(one.rows) and len(two.rows) == 8
    assert (tmp_path / "two" / "points.csv").read_bytes() != b""
    strip = lambda text: [line.rsplit(",", 4)[0] for line in text.splitlines()]   # noqa: E731 - wall_time differs
    assert strip((tmp_path / "two" / "points.csv").read_text()) == strip((tmp_path / "one" / "points.csv").read_text())


def test_a_worker_killed_mid_point_costs_a_retry_not_a_result(pool, points, serial, monkeypatch, tmp_path):
    tasks, bundle = points
    before = set(pool.worker_pids())
    monkeypatch.setattr(engine_module, "run_point",
                        functools.partial(die_on, key=tasks[1].key, marker=str(tmp_path / "killed")))
    results = collect(pool, tasks, bundle)
    assert (tmp_path / "killed").read_text() == "killed"
    assert [r["status"] for r in results] == ["ok"] * 4
    assert [r["kpis"] for r in results] == [r["kpis"] for r in serial]
    after = set(pool.worker_pids())
    assert len(after) == 2 and len(before - after) == 1   # the dead one replaced, the other kept


def test_a_point_whose_workers_always_die_is_lost_in_one_line_and_the_rest_go_on(pool, points, serial,
                                                                                    monkeypatch):
    tasks, bundle = points
    monkeypatch.setattr(engine_module, "run_point", functools.partial(always_die_on, key=tasks[2].key))
    results = collect(pool, tasks, bundle)
    assert [r["status"] for r in results] == ["ok", "ok", "lost", "ok"]
    assert [r["kpis"] for i, r in enumerate(results) if i != 2] == [r["kpis"] for i, r in enumerate(serial) if i != 2]
    error = results[2]["error"]
    assert error.startswith(f"the engine could not run the point: {local.ALLOWED_FAILURES + 1} workers died "
                            f"running it, the last: worker process ") and error.endswith("killed by SIGKILL")
    assert "\n" not in error
    assert len(pool.worker_pids()) == 2


def test_a_point_that_raises_is_failed_once_not_retried(pool, points, monkeypatch, tmp_path):
    tasks, bundle = points
    calls = tmp_path / "calls"
    monkeypatch.setattr(engine_module, "run_point", functools.partial(raise_counting, calls=str(calls)))
    (result,) = collect(pool, tasks[:1], bundle)
    assert result["status"] == "failed"
    assert result["error"] == "the point raised: RuntimeError: a deterministic failure"
    assert calls.read_text() == "x"


def test_a_forged_ok_result_is_checked_on_arrival_and_stored_as_failed(pool, points, monkeypatch):
    tasks, bundle = points
    monkeypatch.setattr(engine_module, "run_point", forge)
    (result,) = collect(pool, tasks[:1], bundle)
    assert result["status"] == "failed"
    assert result["error"].startswith("rejected the worker's result: KPI(s) missing: ")


def test_a_reply_that_names_a_global_is_rejected_unread(pool, points, monkeypatch, tmp_path):
    tasks, bundle = points
    monkeypatch.setattr(engine_module, "run_point", return_a_global)
    (result,) = collect(pool, tasks[:1], bundle)
    assert result["status"] == "failed"
    assert result["error"].startswith("rejected the worker's result: unreadable: UnpicklingError: it names ")
    assert "posix.system" in result["error"] or "os.system" in result["error"]


def test_plain_data_passes_the_unpickler_and_a_class_does_not():
    plain = {"a": [1.0, 2.5, float("inf")], "b": ("x", None, True), "c": {"d": b"bytes"}}
    assert local._plain(pickle.dumps(plain)) == plain
    with pytest.raises(pickle.UnpicklingError, match="a result is plain data"):
        local._plain(pickle.dumps(Path("/x")))


def test_workers_hold_no_inet_socket_and_the_engine_opens_no_port(points):
    """Nothing listens: the workers have no inet socket at all, and this process no listening socket more than
    before (other tests' servers in this process may come and go with connections, never with listeners here)."""
    import psutil
    tasks, bundle = points
    me = psutil.Process()

    def listening(process):
        return {c.laddr for c in process.net_connections(kind="all") if c.status == psutil.CONN_LISTEN}
    before = listening(me)
    raw = []
    with Engine(workers=2) as engine:
        engine._pool.run(where_am_i, tasks[:2], bundle, lambda i, kind, value: raw.append((kind, value)))
        during = listening(me)
        workers = [psutil.Process(pid) for pid in engine.worker_pids()]
        theirs = [c for w in workers for c in w.net_connections(kind="all") if c.status == psutil.CONN_LISTEN]
    assert [kind for kind, _ in raw] == ["result", "result"]
    assert all(value["inet"] == 0 for _, value in raw)
    assert during == before
    assert theirs == []


def test_the_workers_temp_dir_is_the_engines_and_goes_with_it(points):
    tasks, bundle = points
    raw = []
    with Engine(workers=2) as engine:
        scratch = Path(engine._scratch)
        assert scratch.is_dir() and scratch.name.startswith("mrcosim-engine-")
        engine._pool.run(where_am_i, tasks[:2], bundle, lambda i, kind, value: raw.append(value))
        engine.map(tasks[:2], bundle, lambda t, r: None)   # real points: a worker folder each, in the scratch
        assert any(p.name.startswith("mrcosim-worker-") for p in scratch.iterdir())
    assert {v["tmp"] for v in raw} == {str(scratch)} and {v["env"] for v in raw} == {str(scratch)}
    assert not scratch.exists()
    assert all(not psutil_alive(v["pid"]) for v in raw)


def psutil_alive(pid: int) -> bool:
    import psutil
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def test_interrupt_stops_the_workers_and_leaves_nothing(points, monkeypatch):
    """KeyboardInterrupt inside map (what Ctrl-C raises in the parent): busy workers stopped, scratch removed."""
    tasks, bundle = points
    seen = []

    def interrupt(task, result):
        seen.append(result)
        raise KeyboardInterrupt
    engine = Engine(workers=2)
    with pytest.raises(KeyboardInterrupt):
        with engine:
            pids, scratch = engine.worker_pids(), Path(engine._scratch)
            engine.map(tasks, bundle, interrupt)
    assert len(seen) == 1
    assert not scratch.exists()
    assert not any(psutil_alive(pid) for pid in pids)


def test_a_worker_that_cannot_import_what_a_point_needs_stops_the_run_in_one_line(points, tmp_path):
    tasks, bundle = points
    pool = local.LocalPool(2, str(tmp_path), imports=("mrcosim.no_such_module",))
    try:
        with pytest.raises(local.StartError) as info:
            pool.run(run_point, tasks, bundle, lambda *a: pytest.fail("no point can have run"))
    finally:
        pool.close()
    assert str(info.value) == ("a worker process of the engine cannot start: ModuleNotFoundError: "
                               "No module named 'mrcosim.no_such_module'")


def test_the_engine_turns_a_worker_that_cannot_start_into_one_engine_error(points, monkeypatch):
    tasks, bundle = points
    monkeypatch.setattr(local, "POINT_IMPORTS", ("mrcosim.no_such_module",))
    with Engine(workers=2) as engine:
        with pytest.raises(engine_module.EngineError, match="cannot start: ModuleNotFoundError"):
            engine.map(tasks, bundle, lambda t, r: pytest.fail("no point can have run"))


@pytest.mark.parametrize("cluster, kind", [(False, "pool"), ("pool", "pool"), (True, "dask"), ("dask", "dask")])
def test_engine_kind_follows_its_arguments(cluster, kind):
    engine = Engine(workers=2, cluster=cluster)
    assert engine.local_pool is (kind == "pool")


def test_an_unknown_cluster_kind_is_refused():
    with pytest.raises(ValueError, match="cluster must be"):
        Engine(workers=2, cluster="threads")
