"""Limits (issue 11): integers within FMI's 32 bits, bounded runs and doSteps, bounded CSV reads, finite
times, and identify's unit-mistake warnings. Each bound is refused with a message naming the file or
variable, the key and the bound, quickly (nothing here may run long before it fails)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from test_fmi2_guard import ERROR, OK, Instance, unzipped  # noqa: F401  (unzipped is a fixture)

from mrcosim.master.cosim import ConfigurationError
from mrcosim.master.run import run
from mrcosim.master.scenario import MAX_STEPS_PER_RUN, ScenarioError, load_scenario
from mrcosim.physics import limits
from mrcosim.physics.road import CsvRoad, make_road
from mrcosim.physics.vehicle import QuarterCar, QuarterCarParameters
from mrcosim.spec import VEHICLE
from mrcosim.studies import identify as identify_module
from mrcosim.studies.identify import identify, unit_warnings

ROOT = Path(__file__).resolve().parents[1]
PASSIVE = ROOT / "scenarios" / "passive-linear.toml"
BUMP = ROOT / "scenarios" / "bump.toml"


# ------------------------------------------------------------------ integers

@pytest.mark.parametrize("seed", [2**32 + 1, 2**31, -2**31 - 1, 2**70])
def test_a_seed_outside_32_bits_is_refused_by_the_scenario_loader(seed):
    with pytest.raises(ScenarioError, match=r"passive-linear.toml: key 'experiment.seeds\[0\]': .* outside the "
                                            r"FMI Integer range \[-2147483648, 2147483647\]"):
        load_scenario(PASSIVE, [f"experiment.seeds=[{seed}]"])


@pytest.mark.parametrize("key", ["seed", "sines.count"])
@pytest.mark.parametrize("value", [2**32 + 1, 2**63 + 5])
def test_an_integer_parameter_outside_32_bits_is_refused_before_anything_runs(fmu_dir, key, value):
    with pytest.raises(ConfigurationError, match=rf"components.Road.parameters.{key}: Road.{key} is an FMI Integer "
                                                 r"\(32-bit\): .* outside \[-2147483648, 2147483647\]"):
        run(PASSIVE, overrides=[f'components.Road.parameters."{key}"={value}'], fmu_dir=fmu_dir)


def test_the_largest_32_bit_seed_runs(fmu_dir):
    result = run(PASSIVE, overrides=[f"experiment.seeds=[{limits.INT32_MAX}]", "experiment.stop_time=0.01",
                                     "experiment.warmup=0.0"], fmu_dir=fmu_dir)
    assert result.complete and result.runs[0].parameters["Road"]["seed"] == limits.INT32_MAX


@pytest.mark.parametrize("key", ["seed", "sines.count"])
def test_the_road_physics_refuses_integers_outside_32_bits(key):
    with pytest.raises(ValueError, match=rf"'{key}' must be in \[-2147483648, 2147483647\]"):
        make_road("iso8608_sines", {key: 2**32 + 1})


# ------------------------------------------------------------------ run size

def test_a_run_of_too_many_steps_is_refused_at_load():
    with pytest.raises(ScenarioError, match=rf"experiment.stop_time': 1000000000.0 s at a step of 0.001 s is 1e\+12 macro steps, more than the bound of "
                                            rf"{MAX_STEPS_PER_RUN} per run"):
        load_scenario(PASSIVE, ["experiment.stop_time=1e9"])


@pytest.mark.parametrize("step", [5e-324, 1e-300])
def test_a_step_too_small_to_count_is_refused_as_too_many_steps(step):
    with pytest.raises(ScenarioError, match=r"experiment.stop_time': .* macro steps, more than the bound"):
        load_scenario(PASSIVE, [f"experiment.step={step!r}"])


def test_an_output_interval_too_large_to_divide_is_refused():
    with pytest.raises(ScenarioError, match="experiment.output_interval': 1e\\+308 s is not a whole multiple"):
        load_scenario(PASSIVE, ["experiment.output_interval=1e308"])


def test_a_run_that_would_record_too_much_is_refused_at_load():
    with pytest.raises(ScenarioError, match="experiment.output_interval': .* GiB in memory, more than the bound"):
        load_scenario(BUMP, ["experiment.stop_time=4000.0", "experiment.step=0.001", "experiment.output_interval=0.001"])
    load_scenario(BUMP, ["experiment.stop_time=4000.0", "experiment.step=0.001", "experiment.output_interval=0.1"])


@pytest.mark.parametrize("multiple", [2000, 3, 7])
def test_a_step_multiple_that_overruns_the_stop_time_is_refused(multiple):
    with pytest.raises(ScenarioError, match=rf"step_multiples.Vehicle': Vehicle steps every {multiple} macro steps.*"
                                            r"does not divide the run's 1000 steps.*past the stop time"):
        load_scenario(PASSIVE, ["experiment.stop_time=1.0", "experiment.warmup=0.0", f"experiment.step_multiples.Vehicle={multiple}"])


def test_a_step_multiple_that_divides_the_run_is_accepted():
    assert load_scenario(PASSIVE, ["experiment.stop_time=1.0", "experiment.warmup=0.0",
                                   "experiment.step_multiples.Controller=4"]).experiment.step_multiples == {"Controller": 4}


# ------------------------------------------------------------------ bounded work in one doStep

def test_the_vehicle_physics_refuses_a_step_of_too_many_substeps():
    car = QuarterCar(QuarterCarParameters.from_dict(VEHICLE.defaults()), 1e-4)
    with pytest.raises(ValueError, match=f"more than MAX_SUBSTEPS_PER_STEP = {limits.MAX_SUBSTEPS_PER_STEP}"):
        car.step(1e6, 0.0, 0.0, 0.0)


def test_the_substep_bound_is_inclusive():
    assert limits.substeps(limits.MAX_SUBSTEPS_PER_STEP * 1e-4, 1e-4) == limits.MAX_SUBSTEPS_PER_STEP
    with pytest.raises(ValueError, match="MAX_SUBSTEPS_PER_STEP"):
        limits.substeps(limits.MAX_SUBSTEPS_PER_STEP * 1e-4 * 1.001, 1e-4)


@pytest.mark.parametrize("name,h", [("Vehicle", 1e6), ("Damper", 1e6)])
def test_an_fmu_refuses_a_do_step_of_too_many_substeps(unzipped, name, h):  # noqa: F811
    inst = Instance(unzipped, name)
    try:
        if name == "Damper":
            inst.fmu.setupExperiment(startTime=0.0)
            inst.fmu.setInteger([inst.vr["variant"]], [2])   # 2 = bouc_wen, the variant with internal states
            inst.fmu.enterInitializationMode()
            inst.fmu.exitInitializationMode()
        else:
            inst.start()
        assert inst.status(inst.fmu.doStep, 0.0, h) == ERROR
        assert any("MAX_SUBSTEPS_PER_STEP" in m for m in inst.messages(ERROR)), inst.messages()
    finally:
        inst.fmu.freeInstance()


@pytest.mark.parametrize("t,h,word", [(math.nan, 1e-3, "nan"), (0.0, math.inf, "inf"), (math.inf, 1e-3, "inf")])
def test_the_vehicle_refuses_non_finite_times(unzipped, t, h, word):  # noqa: F811
    inst = Instance(unzipped, "Vehicle")
    try:
        inst.start()
        assert inst.status(inst.fmu.doStep, t, h) == ERROR
        assert any("must be finite" in m and word in m for m in inst.messages(ERROR)), inst.messages()
    finally:
        inst.fmu.freeInstance()


@pytest.mark.parametrize("settings", [{"speed": 1e6}, {"iso.spatial_step": 1e-9}])
def test_a_road_that_would_outgrow_its_grid_is_refused_at_initialization(unzipped, settings):  # noqa: F811
    inst = Instance(unzipped, "Road")
    try:
        inst.fmu.setupExperiment(startTime=0.0, stopTime=10.0)
        for key, value in settings.items():
            inst.fmu.setReal([inst.vr[key]], [value])
        inst.fmu.enterInitializationMode()
        assert inst.status(inst.fmu.exitInitializationMode) == ERROR
        assert any(f"ROAD_MAX_POINTS = {limits.ROAD_MAX_POINTS}" in m for m in inst.messages(ERROR)), inst.messages()
    finally:
        inst.fmu.freeInstance()


def test_a_road_without_a_stop_time_refuses_a_distance_beyond_its_grid_at_once():
    road = make_road("iso8608", {"speed": 1e6})
    with pytest.raises(ValueError, match=f"more than {limits.ROAD_MAX_POINTS} grid points"):
        road.height_at(1e3)


def test_the_default_road_over_a_long_run_is_within_the_grid_bound():
    make_road("iso8608", {})   # 13.9 m/s for 3600 s at 0.02 m: 2.5e6 points, far below the bound
    from mrcosim.physics.road import check_extent
    check_extent(make_road("iso8608", {}), 3600.0)


# ------------------------------------------------------------------ bounded CSV reads

def test_a_road_csv_that_is_an_endless_device_is_refused_before_anything_is_read():
    # /dev/zero grew the process to 23.7 GB; then at most CSV_MAX_BYTES + 1 bytes were read (the bound: the
    # sparse-file test below); now only a regular file is read at all (issue 16 item 6)
    with pytest.raises(ValueError, match="csv.file '/dev/zero': cannot read: not a regular file"):
        CsvRoad.from_file("/dev/zero")


def test_a_road_csv_larger_than_the_bound_is_refused(tmp_path):
    big = tmp_path / "big.csv"
    with open(big, "wb") as fh:
        fh.write(b"distance,height\n")
        fh.truncate(limits.CSV_MAX_BYTES + 1)   # sparse: no time or disk spent
    with pytest.raises(ValueError, match=f"cannot read: larger than CSV_MAX_BYTES = {limits.CSV_MAX_BYTES} bytes"):
        CsvRoad.from_file(big)


def test_a_road_csv_line_longer_than_the_bound_is_refused_naming_the_row_not_the_content(tmp_path):
    path = tmp_path / "long.csv"
    secret = "S3CRET" * 1000
    path.write_text(f"distance,height\n0,0\n1,{secret}\n")
    with pytest.raises(ValueError, match=f"cannot read: line 3 is longer than CSV_MAX_LINE = {limits.CSV_MAX_LINE} bytes") as info:
        CsvRoad.from_file(path)
    assert "S3CRET" not in str(info.value)


def test_a_road_csv_within_the_bounds_reads(tmp_path):
    path = tmp_path / "ok.csv"
    path.write_text("distance,height\r\n0,0\r\n1,0.01\r\n2,0\r\n")
    road = CsvRoad.from_file(path)
    assert road.height(1.5) == pytest.approx(0.005)


# ------------------------------------------------------------------ identify: unit mistakes

def _sine_test(force_scale=1.0, displacement_scale=1.0, velocity_scale=1.0):
    t = np.arange(2000) / 1000.0
    x = 0.004 * np.sin(4 * np.pi * t)
    v = 0.004 * 4 * np.pi * np.cos(4 * np.pi * t)
    f = 1500.0 * np.tanh(v / 0.01)
    current = np.where(t < 1.0, 0.0, 0.3)
    return identify_module.TestData(Path("test.csv"), t, x * displacement_scale, v * velocity_scale, f * force_scale, current,
                    np.arange(2, 2002))


def test_si_data_gives_no_unit_warning():
    assert unit_warnings(_sine_test()) == []


def test_a_force_in_kn_is_flagged():
    (warning,) = unit_warnings(_sine_test(force_scale=1e-3))
    assert "column 'force': peak 1.5 N is below 10 N" in warning and "kN" in warning


def test_a_displacement_in_mm_is_flagged_twice():
    warnings = unit_warnings(_sine_test(displacement_scale=1e3, velocity_scale=1.0))
    assert any("column 'displacement': peak 4 m is above 0.5 m" in w and "mm" in w for w in warnings), warnings
    assert any("column 'velocity' is 0.001 times the time derivative" in w for w in warnings), warnings


def test_identify_reports_the_unit_warnings_and_keeps_them(tmp_path):
    from mrcosim.studies.identify import DESettings, IdentificationFailed
    lines = []
    try:
        ident = identify(_sine_test(force_scale=1e-3), DESettings(maxiter=3, popsize=4), report=lines.append,
                         min_samples_per_cycle=50)
        assert ident.warnings and ident.as_json()["warnings"] == ident.warnings
    except IdentificationFailed:
        pass   # three generations need not converge: the warning came first either way
    assert lines and lines[0].startswith("warning: test.csv: column 'force'")


@pytest.mark.parametrize("t,h", [(0.0, 1e300), (1e300, 1e-3)])
def test_a_road_stepped_far_beyond_its_grid_answers_fmi2error_not_fatal(unzipped, t, h):  # noqa: F811
    """Found by test_property.py: the outputs after the step were computed outside its error handling."""
    inst = Instance(unzipped, "Road")
    try:
        inst.start()
        assert inst.status(inst.fmu.doStep, t, h) == ERROR
        assert any("grid points" in m for m in inst.messages(ERROR)), inst.messages()
    finally:
        inst.fmu.freeInstance()
