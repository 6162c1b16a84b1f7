"""The shipped SSP in OMSimulator with its default settings: no algebraic loop, no solver message (issue 14
item 3).

Before: OMSimulator found the loop Vehicle -> Damper -> Controller ("Alg. loop (size 3/6)") and its default
KINSOL solver failed 213 times in the first second of the fuzzy case (2364 times in 10 s, and the run
diverged). Now the Controller's current has no direct feedthrough (one sample of computation delay,
mrcosim.reference), so the FMUs' ModelStructure declares no loop and OMSimulator has nothing to solve.

The exported paper-table4 fuzzy SSP runs for 1 s with default settings through both of OMSimulator's APIs
(tests/omsimulator_run.py): the new Python API on the archive as exported (its selectors are Integer codes,
which OMSimulator applies; String bindings, which it drops, are none left), and the classic C API on the same
system built with oms_addSubModel/oms_addConnection from the archive's SSD (oms_importFile of the archive
itself: tests/test_hosts.py). Each log
must hold no "Alg. loop", no "KINSol failed", no warning and no error, the fuzzy controller must really run
(non-zero current), and the body acceleration must follow `mrcosim run` of the same case at every
communication point (within 1e-4 of its range). Skipped with the reason where ../shared/hosts is absent.
Before, with the same two runners, both APIs logged "Alg. loop" twice, 213 "KINSol failed" and 426 errors
in this second.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
HOSTS = REPO.parent / "shared" / "hosts"
OMS = HOSTS / "omsimulator"
STOP = 1.0   # s: the old loop failed 213 times in this second
SHORT = [f"experiment.stop_time={STOP!r}", "experiment.warmup=0.5", "experiment.seeds=[2]"]
TRAJECTORY = 1e-4   # of the range; measured 4.5e-5 (OMSimulator's own coupling, not one of ours)

pytestmark = pytest.mark.skipif(not (OMS / "OMSimulator" / "libOMSimulator.so").is_file(),
                                reason=f"OMSimulator is not on this machine ({OMS} is absent)")


APIS = ["ssp", "capi"]   # the new Python API on the archive as exported; the classic C API (omsimulator_run.py)


@pytest.fixture(scope="module")
def fuzzy_ssp(native_fmu_dir, tmp_path_factory):
    from mrcosim.exchange.ssp_export import export_ssp
    work = tmp_path_factory.mktemp("omsimulator")
    return export_ssp(REPO / "scenarios" / "paper-table4.toml", "fuzzy", out=work / "fuzzy.ssp",
                      fmu_dir=native_fmu_dir, overrides=SHORT)


@pytest.fixture(scope="module", params=APIS)
def omsimulator_fuzzy(request, fuzzy_ssp, tmp_path_factory):
    work = tmp_path_factory.mktemp(f"omsimulator-{request.param}")
    env = dict(os.environ, PYTHONPATH=str(OMS))
    done = subprocess.run([sys.executable, str(REPO / "tests" / "omsimulator_run.py"), request.param, str(fuzzy_ssp),
                           str(STOP), str(work)], capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    report = [line for line in done.stdout.splitlines() if line.startswith("{")]   # OMSimulator prints too
    assert len(report) == 1, done.stdout[-2000:]
    return json.loads(report[0])


@pytest.fixture(scope="module")
def ours(native_fmu_dir):
    """`mrcosim run` of the same case: the body acceleration per communication point (us)."""
    import mrcosim.master as master
    result = master.run(REPO / "scenarios" / "paper-table4.toml", fmu_dir=native_fmu_dir, overrides=SHORT)
    fuzzy = next(r for r in result.runs if r.name == "fuzzy")
    return {round(t * 1e6): a for t, a in zip(fuzzy.columns["time"], fuzzy.columns["Vehicle.body_acceleration"])}


@pytest.mark.parametrize("message", ["Alg. loop", "KINSol failed", "warning:", "error:"])
def test_omsimulator_default_settings_log_no_loop_and_no_solver_message(omsimulator_fuzzy, message):
    assert omsimulator_fuzzy["counts"][message] == 0, omsimulator_fuzzy["problems"]


def test_omsimulator_runs_the_fuzzy_controller_from_the_archives_own_bindings(omsimulator_fuzzy):
    """The selectors are Integer codes, which OMSimulator applies: nothing is set by hand any more."""
    assert omsimulator_fuzzy["strings_set"] == []
    current = np.array(omsimulator_fuzzy["columns"]["Controller.current"])
    assert current.max() > 0.01     # passive would be 0 A throughout


def test_omsimulator_body_acceleration_is_the_masters(omsimulator_fuzzy, ours):
    """OMSimulator records each communication point twice (before and after its step, the same values);
    at every one the body acceleration is within 1e-4 of its range of `mrcosim run` of the case (Jacobi,
    1 ms; measured 4.5e-5 over 1 s: OMSimulator steps the FMUs in its own order, so the trajectories are
    close, not equal; item 5 of issue 14 compares KPIs per host)."""
    cols = omsimulator_fuzzy["columns"]
    theirs = {round(t * 1e6): a for t, a in zip(cols["time"], cols["Vehicle.body_acceleration"])}
    assert sorted(theirs) == sorted(ours)
    a, b = np.array([theirs[k] for k in sorted(ours)]), np.array([ours[k] for k in sorted(ours)])
    worst = float(np.max(np.abs(a - b)) / np.ptp(b))
    print(f"OMSimulator vs mrcosim run, body acceleration: worst {worst:.3g} of range over {len(b)} samples")
    assert worst <= TRAJECTORY
