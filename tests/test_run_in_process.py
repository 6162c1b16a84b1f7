"""`mrcosim run` without --jobs runs in process unless the work pays the engine's start-up (issue 17, 2c)."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from mrcosim.cli import main
from mrcosim.sweep.cli import ENGINE_STARTUP_S, PAYS_OFF, STEP_COST_S, runs_in_process

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
# the number of macro steps at which a run's estimated work equals what pays the start-up
BREAK_EVEN = PAYS_OFF * ENGINE_STARTUP_S / STEP_COST_S


def scenario(cases: int, seeds: int | None, steps: int):
    experiment = SimpleNamespace(seeds=None if seeds is None else tuple(range(seeds)), n_steps=steps)
    return SimpleNamespace(cases=[object()] * cases, experiment=experiment)


def args(jobs=None, scheduler=None):
    return SimpleNamespace(jobs=jobs, scheduler=scheduler)


@pytest.mark.parametrize("cases, seeds, steps, jobs, scheduler, in_process", [
    (1, None, 10**8, None, None, True),                        # one run: never worth a worker
    (3, 5, 10_000, None, None, True),                          # paper-table4: 15 runs of 10 s at 1 ms
    (2, None, int(BREAK_EVEN / 2) - 1, None, None, True),      # just below break-even
    (2, None, int(BREAK_EVEN / 2) + 1, None, None, False),     # just above it
    (16, 4, 100_000, None, None, False),                       # a study: the engine
    (16, 4, 100_000, 1, None, True),                           # an explicit --jobs keeps its meaning
    (1, None, 10, 2, None, False),
    (1, None, 10, None, "tcp://127.0.0.1:8786", False),        # a cluster asked for is used
], ids=["one-run", "paper-table4", "below", "above", "study", "jobs-1", "jobs-2", "scheduler"])
def test_the_default_runs_in_process_unless_the_work_pays_the_start_up(cases, seeds, steps, jobs, scheduler,
                                                                         in_process):
    assert runs_in_process(scenario(cases, seeds, steps), args(jobs, scheduler)) is in_process


def test_one_run_without_jobs_starts_no_engine(native_fmu_dir, tmp_path, monkeypatch):
    from mrcosim.sweep import engine as sweep_engine

    def no_engine(*a, **k):
        raise AssertionError("the sweep engine was started for one run")
    monkeypatch.setattr(sweep_engine.Engine, "__init__", no_engine)
    code = main(["run", str(SCENARIOS / "passive-linear.toml"), "--out", str(tmp_path / "out"),
                 "--fmu-dir", str(native_fmu_dir), "--stop-time", "1.2"])
    assert code == 0
    assert (tmp_path / "out" / "summary.json").is_file()
