"""The exported SSP in third-party hosts, as it is: OMSimulator (both APIs), ecos, fmu-manipulation-
toolbox's container in fmusim, libcosim (``mrcosim.exchange.hosts`` runs them).

Every case of scenarios/paper-table4.toml and scenarios/controllers.toml exported with the native FMUs;
each host reads back the selections of the case (the selectors travel as Integer codes,
mrcosim.spec.SELECTOR_TYPE). KPIs are held to 1 % of our master's on the same archive (``jacobi``, the
scenarios' coupling); the Controller's current has no direct feedthrough, so no host has a loop to
solve. Where a host's master is one of our couplings, every sample is held to 1e-9 of the signal's
range (docs/exchange.md, "Which of our couplings each host is"):
- libcosim: ``jacobi-transfer`` (bit for bit);
- OMSimulator, classic API and Python API with the archive's step: ``jacobi``, every output on every
  sample but the first row, where OMSimulator writes the direct-feedthrough outputs before their inputs
  were set (the Vehicle's acceleration with a zero damper force);
- ecos: ``jacobi-transfer`` for every output without direct feedthrough; ecos reads the
  direct-feedthrough outputs once more after setting the inputs of the next step, so those are observed
  later than any of our couplings records them;
- the toolbox container built from ``mrcosim export-toolbox``'s assembly: ``jacobi-transfer`` in its
  KPIs (its container's parallel mode), within 1e-6.
The OMSimulator Python API without the step call ignores the archive's step (asserted, so the day it
reads it, the test says so). fmu-manipulation-toolbox 2.0 applies no ParameterBinding from an SSP (its
SSP reader takes Components and Connections only): xfail strict, so the day it does, the test says so.

On the host's own clock (master/clock.py, ``experiment.clock``) the agreement is exact, every sample bit
for bit, time column included:
- OMSimulator, classic API and Python API with the archive's step: ``jacobi`` with clock ``sum`` (its
  running sum, each doStep tNext - t, the last point cut to the stop time), every output on every
  sample but the first row's direct-feedthrough outputs (above). Where its sum ends short of the stop
  time (1 ms steps to 2 s: 1.99999999999989 s) OMSimulator takes one more step of 1.1e-13 s, a row the
  master's run does not have (``hosts._read_mat`` drops it); at 0.25 ms its sum passes the stop time and
  it cuts the last step, as clock ``sum`` does;
- ecos: ``jacobi-transfer`` with clock ``sum-h`` (its running sum, each doStep h), every output without
  direct feedthrough.
With the default clocks (``product`` for jacobi, ``nanoseconds`` for jacobi-transfer) the 1e-9 tests above
hold on the quick cases; a last-bit time difference can flip a fuzzy decision (docs/exchange.md: 3 of 15
OMSimulator and 1 of 15 ecos cases miss 1e-9 over 2 s).

Default run: the selections of one case per scenario (0.01 s), the KPIs of paper-table4/fuzzy over
2 s, the samples of one case per scenario over 2 s (each host run once for both clocks);
``MRCOSIM_ALL_HOST_CASES=1`` takes every case; ``-m slow`` every case over the full 10 s.
"""
from __future__ import annotations

import importlib.util
import os

import numpy as np
import pytest

from mrcosim.build import REPO
from mrcosim.exchange.hosts import SELECTORS, available, feedthrough_outputs, run_host
from mrcosim.exchange.libcosim import run_ours
from mrcosim.exchange.ssp_export import export_ssp, read_ssp, remove
from mrcosim.master.scenario import load_scenario

SCENARIOS = ("paper-table4", "controllers")
CASES = [(s, c.name) for s in SCENARIOS for c in load_scenario(REPO / "scenarios" / f"{s}.toml").cases]
QUICK = {("paper-table4", "fuzzy"), ("controllers", "skyhook_onoff")}
KPI_KEYS = ("rms_body_acceleration", "rms_suspension_deflection", "rms_tyre_deflection")
HOSTS = ("omsimulator", "omsimulator-python", "omsimulator-python-step", "ecos")
STOP, SEED = 2.0, 2


def _need(host: str):
    why = available(host) if host != "libcosim" else \
        (None if importlib.util.find_spec("libcosimpy") else "libcosimpy is not installed")
    if why:
        pytest.skip(why)


def _quick_or_all(scenario, case):
    if (scenario, case) not in QUICK and os.environ.get("MRCOSIM_ALL_HOST_CASES") != "1":
        pytest.skip("one case per scenario in the default run (MRCOSIM_ALL_HOST_CASES=1 for every case)")


@pytest.fixture(scope="module")
def archive(native_fmu_dir, tmp_path_factory):
    made = {}

    def get(scenario, case, stop=STOP, system_outputs=False):
        key = (scenario, case, stop, system_outputs)
        if key not in made:
            out = tmp_path_factory.mktemp("hosts") / f"{scenario}-{case}{'-outputs' if system_outputs else ''}.ssp"
            warmup = [] if stop > 1.0 else ["experiment.warmup=0.0"]   # a selections-only run is shorter
            made[key] = export_ssp(REPO / "scenarios" / f"{scenario}.toml", case, out=out, seed=SEED,
                                   fmu_dir=native_fmu_dir, stop_time=stop, system_outputs=system_outputs,
                                   overrides=warmup)
        return made[key]
    return get


@pytest.fixture(scope="module")
def host_run(archive):
    """One run per host, case and stop time for every test of the module (--dist loadscope keeps them on
    one worker): the host runs cost seconds each."""
    made = {}

    def get(host, scenario, case, stop=STOP):
        key = (host, scenario, case, stop)
        if key not in made:
            made[key] = run_host(host, archive(scenario, case, stop=stop), stop)
        return made[key]
    return get


def _bound_codes(path) -> dict[str, int]:
    content = read_ssp(path)
    try:
        return {k: content.parameters[k.split(".")[0]][k.split(".", 1)[1]] for k in SELECTORS
                if k.split(".", 1)[1] in content.parameters.get(k.split(".")[0], {})}
    finally:
        remove(content)


@pytest.mark.parametrize("host", HOSTS)
@pytest.mark.parametrize("scenario,case", CASES)
def test_host_reads_back_the_selections_of_the_case(archive, host, scenario, case):
    _need(host)
    _quick_or_all(scenario, case)
    path = archive(scenario, case, stop=0.01)
    bound = _bound_codes(path)
    assert "Controller.variant" in bound, "the case binds no controller variant: the test would prove nothing"
    run = run_host(host, path, 0.01)
    assert {k: run.selections[k] for k in bound} == bound


@pytest.mark.xfail(reason="fmu-manipulation-toolbox 2.0 applies no SSP ParameterBinding (its SSP reader takes "
                          "Components and Connections only): its container runs the FMUs' defaults", strict=True)
@pytest.mark.parametrize("scenario,case", sorted(QUICK))
def test_toolbox_container_reads_back_the_selections_of_the_case(archive, scenario, case):
    _need("toolbox")
    path = archive(scenario, case, stop=0.01, system_outputs=True)
    run = run_host("toolbox", path, 0.01)
    assert set(run.columns) >= {"time", "Vehicle.body_acceleration", "Controller.current"}   # outputs, linked
    bound = _bound_codes(path)
    assert {k: run.selections[k] for k in bound} == bound


def _kpi_check(archive, host, scenario, case, stop):
    path = archive(scenario, case, stop=stop, system_outputs=host == "toolbox")
    run = run_host(host, path, stop)
    ours = run_ours(path, coupling="jacobi").kpis
    off = {k: run.kpis[k] / ours[k] - 1.0 for k in KPI_KEYS}
    print(f"{host} {scenario}/{case} {stop} s: relative KPI differences {off}; {len(run.messages)} messages")
    assert all(abs(v) <= 0.01 for v in off.values()), off


@pytest.mark.parametrize("host", HOSTS)
def test_host_kpis_within_one_percent_of_ours(archive, host):
    """With the loop gone (the Controller's current has no direct feedthrough) each host's own master lands
    within 1 % of ours; before, OMSimulator was up to 5.7 % and ecos 1.04 % off on this case."""
    _need(host)
    _kpi_check(archive, host, "paper-table4", "fuzzy", STOP)


TOOLBOX_APPLIES_NO_BINDING = pytest.mark.xfail(reason="fmu-manipulation-toolbox 2.0 applies no SSP "
                                                      "ParameterBinding: its container runs the FMUs' defaults",
                                               strict=False)


@pytest.mark.slow
@pytest.mark.parametrize("host", HOSTS + (pytest.param("toolbox", marks=TOOLBOX_APPLIES_NO_BINDING),))
@pytest.mark.parametrize("scenario,case", CASES)
def test_host_kpis_within_one_percent_of_ours_over_10_s(archive, host, scenario, case):
    _need(host)
    _kpi_check(archive, host, scenario, case, 10.0)


@pytest.mark.parametrize("scenario,case", sorted(QUICK))
def test_libcosim_applies_the_selections_and_equals_our_jacobi_transfer(archive, scenario, case):
    _need("libcosim")
    from mrcosim.exchange.libcosim import compare, run_libcosim
    path = archive(scenario, case)
    run, mine = run_libcosim(path), run_ours(path, coupling="jacobi-transfer")
    assert run.parameter_mismatches == [] and run.parameters_checked >= len(_bound_codes(path))
    agreement = compare(run, mine)
    assert agreement.time_max_abs == 0.0 and max(agreement.max_abs.values()) <= 1e-9
    assert np.ptp(mine.columns["Controller.current"]) > 0.01   # an active law: not a trivial match


def _samples_off(host_columns, mine, signals) -> dict[str, tuple[float, int]]:
    """Per signal: the largest |host - ours| / range(ours) and the number of samples above 1e-9 of it."""
    assert len(host_columns["time"]) == len(mine["time"]), "not the same samples"
    assert np.max(np.abs(host_columns["time"] - mine["time"])) <= 1e-9
    out = {}
    for s in signals:
        d = np.abs(host_columns[s] - mine[s]) / (np.ptp(mine[s]) or 1.0)
        out[s] = (float(d.max()), int(np.sum(d > 1e-9)))
    return out


# the Python API with the step is the classic API row for row (docs/exchange.md): one case, the 0.25 ms one
# where the step matters, keeps make test short
OMS_CASES = [("omsimulator", s, c) for s, c in sorted(QUICK)] + [("omsimulator-python-step", "controllers",
                                                                  "skyhook_onoff")]


@pytest.mark.parametrize("host,scenario,case", OMS_CASES)
def test_omsimulator_master_is_our_jacobi_on_every_sample(archive, host_run, native_fmu_dir, host, scenario, case):
    _need(host)
    path = archive(scenario, case)
    run, mine = host_run(host, scenario, case), run_ours(path, coupling="jacobi").columns
    signals = [s for s in mine if s != "time"]
    later = _samples_off({k: v[1:] for k, v in run.columns.items()}, {k: v[1:] for k, v in mine.items()}, signals)
    assert all(n == 0 for _, n in later.values()), later
    states = [s for s in signals if s not in feedthrough_outputs(native_fmu_dir)]
    first = _samples_off({k: v[:1] for k, v in run.columns.items()}, {k: v[:1] for k, v in mine.items()}, states)
    assert all(n == 0 for _, n in first.values()), first
    assert run.messages == []


@pytest.mark.parametrize("scenario,case", sorted(QUICK))
def test_ecos_master_is_our_jacobi_transfer_on_every_sample_of_every_state(archive, host_run, native_fmu_dir,
                                                                          scenario, case):
    _need("ecos")
    path = archive(scenario, case)
    run, mine = host_run("ecos", scenario, case), run_ours(path, coupling="jacobi-transfer").columns
    states = [s for s in mine if s != "time" and s not in feedthrough_outputs(native_fmu_dir)]
    assert {"Vehicle.body_velocity", "Vehicle.suspension_deflection", "Controller.current"} <= set(states)
    off = _samples_off(run.columns, mine, states)
    assert all(n == 0 for _, n in off.values()), off
    assert np.ptp(mine["Controller.current"]) > 0.01   # an active law: not a trivial match


def _bits_off(host_columns, mine, signals) -> dict[str, int]:
    """Per signal that is not the same bits: the number of samples that differ."""
    assert host_columns["time"].tolist() == mine["time"].tolist(), "not the same time points, bit for bit"
    return {s: int(np.sum(host_columns[s] != mine[s])) for s in signals
            if not np.array_equal(host_columns[s], mine[s])}


@pytest.mark.parametrize("host", ("omsimulator", "omsimulator-python-step"))
@pytest.mark.parametrize("scenario,case", CASES)
def test_omsimulator_master_is_our_jacobi_on_clock_sum_bit_for_bit(archive, host_run, native_fmu_dir, host,
                                                                  scenario, case):
    _need(host)
    _quick_or_all(scenario, case)
    run = host_run(host, scenario, case)
    mine = run_ours(archive(scenario, case), coupling="jacobi", clock="sum").columns
    signals = [s for s in mine if s != "time"]
    later = _bits_off({k: v[1:] for k, v in run.columns.items()}, {k: v[1:] for k, v in mine.items()}, signals)
    assert later == {}, later
    # the one documented exception: on the first row OMSimulator writes the direct-feedthrough outputs
    # before their inputs are set
    first = _bits_off({k: v[:1] for k, v in run.columns.items()}, {k: v[:1] for k, v in mine.items()}, signals)
    assert set(first) <= feedthrough_outputs(native_fmu_dir), first
    assert np.ptp(mine["Controller.current"]) > 0.01 or "passive" in case   # an active law: not a trivial match
    assert run.messages == []


@pytest.mark.parametrize("scenario,case", CASES)
def test_ecos_master_is_our_jacobi_transfer_on_clock_sum_h_bit_for_bit(archive, host_run, native_fmu_dir,
                                                                      scenario, case):
    _need("ecos")
    _quick_or_all(scenario, case)
    run = host_run("ecos", scenario, case)
    mine = run_ours(archive(scenario, case), coupling="jacobi-transfer", clock="sum-h").columns
    states = [s for s in mine if s != "time" and s not in feedthrough_outputs(native_fmu_dir)]
    assert {"Vehicle.body_velocity", "Vehicle.suspension_deflection", "Controller.current"} <= set(states)
    assert _bits_off(run.columns, mine, states) == {}
    assert np.ptp(mine["Controller.current"]) > 0.01 or "passive" in case


def test_omsimulator_python_api_ignores_the_archive_step(archive):
    """controllers.toml steps at 0.25 ms; the Python API (SSP(path).instantiate()) runs it at OMSimulator's
    default --stepSize of 1 ms: its SSD reader does not read the DefaultExperiment's annotations."""
    _need("omsimulator-python")
    path = archive("controllers", "skyhook_onoff", stop=0.02, system_outputs=False)
    assert read_ssp_step(path) == 0.00025
    steps = {h: float(np.median(np.diff(run_host(h, path, 0.02).columns["time"])))
             for h in ("omsimulator-python", "omsimulator-python-step")}
    assert steps == pytest.approx({"omsimulator-python": 0.001, "omsimulator-python-step": 0.00025}, rel=1e-9)


def read_ssp_step(path) -> float:
    content = read_ssp(path)
    try:
        return float(content.experiment["step"])
    finally:
        remove(content)


@pytest.mark.parametrize("scenario,case", [("paper-table4", "fuzzy"),
                                           pytest.param("controllers", "skyhook_onoff", marks=pytest.mark.slow)])
def test_toolbox_container_from_our_assembly_runs_the_case(archive, scenario, case):
    """The workaround for the toolbox's dropped bindings: the assembly JSON of ``mrcosim export-toolbox``
    carries them as container start values. The FMUs log the selections they run; the container's parallel
    mode is our jacobi-transfer (KPIs within 1e-6; measured 1e-11)."""
    _need("toolbox")
    path = archive(scenario, case)
    run = run_host("toolbox-assembly", path, STOP)
    bound = _bound_codes(path)
    assert {k: run.selections.get(k) for k in bound} == bound
    mine = run_ours(path, coupling="jacobi-transfer").kpis
    off = {k: run.kpis[k] / mine[k] - 1.0 for k in KPI_KEYS}
    assert all(abs(v) <= 1e-6 for v in off.values()), off
    assert np.ptp(run.columns["Controller.current"]) > 0.01


@pytest.mark.parametrize("host", ("libcosim", "ecos"))
def test_system_connectors_are_still_refused_so_they_stay_opt_in(archive, host):
    """Why ``export-ssp --system-outputs`` is not the default: libcosim 0.0.6 and ecos 0.7.2 (the newest
    releases) refuse an archive with connections to the System. The day one loads it, this fails: then
    the default can change."""
    _need(host)
    path = archive("paper-table4", "fuzzy", stop=0.01, system_outputs=True)
    if host == "libcosim":
        from mrcosim.exchange.libcosim import LibcosimError, run_libcosim
        with pytest.raises(LibcosimError, match="No such node"):
            run_libcosim(path)
    else:
        with pytest.raises(RuntimeError, match="No element named: Road"):
            run_host("ecos", path, 0.01)
