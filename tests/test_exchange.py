"""Exchange with third-party FMI tools: SSP export, libcosim, fmpy.ssp, the container FMU.

The comparisons are exact on purpose: our master's ``jacobi-transfer``
coupling reproduces libcosim's fixed-step algorithm (transfer semantics,
initialization and its integer-nanosecond clock) and ``sequential-transfer``
reproduces fmpy's container FMU, so a difference in the last bit is a
difference of semantics, not noise. The fuzzy controller makes that
visible: with libcosim's time points computed as t0 + k*h instead of in
nanoseconds, a branch of the controller flips at t = 1.046 s and the
current differs by 1e-3 A afterwards (investigated while writing
``mrcosim.master.cosim``), so a tolerance would hide real differences.

Runs are 2 s of the paper-table4 "fuzzy" case, seed 2 (1 s warm-up, so
the KPIs cover 1 s).
"""
from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.ssp.ssd import Parameter as FmpyParameter
from fmpy.ssp.ssd import ParameterSet, read_ssd
from fmpy.validation import validate_fmu
from lxml import etree

from mrcosim.build import REPO
from mrcosim.exchange import compliance
from mrcosim.exchange.container import OUTPUTS, export_container, transfer_order
from mrcosim.exchange.libcosim import compare, run_libcosim, run_ours
from mrcosim.exchange.ssp_export import export_ssp, read_ssp
from mrcosim.master import ssp as master_ssp
from mrcosim.master.cosim import Recorder, run_loop
from mrcosim.master.run import prepare
from mrcosim.master.scenario import load_scenario

SCENARIO = REPO / "scenarios" / "paper-table4.toml"
CASE, SEED, STOP = "fuzzy", 2, 2.0
MODES = ("inline", "ssv")


def _case_cosim(fmu_dir, case=CASE, overrides=()):
    scen = load_scenario(SCENARIO, [f"experiment.seeds=[{SEED}]", f"experiment.stop_time={STOP}", *overrides])
    _, plans = prepare(scen, fmu_dir)
    return scen, next(p for p in plans if p[0].name == case)


@pytest.fixture(scope="module")
def archives(fmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("ssp")
    return {mode: export_ssp(SCENARIO, CASE, out=out / f"{mode}.ssp", seed=SEED, fmu_dir=fmu_dir, stop_time=STOP,
                             parameters=mode) for mode in MODES}


@pytest.fixture(scope="module")
def ours(archives):
    return run_ours(archives["inline"], coupling="jacobi-transfer")


@pytest.fixture(scope="module")
def libcosim_runs(archives):
    return {mode: run_libcosim(path) for mode, path in archives.items()}


# ------------------------------------------------------------------ the archive

def _schema(name):
    return etree.XMLSchema(etree.parse(str(master_ssp.SCHEMA.with_name(name))))


@pytest.mark.parametrize("mode", MODES)
def test_exported_ssd_and_ssv_files_are_valid_against_the_ssp_schemas(archives, mode):
    with zipfile.ZipFile(archives[mode]) as zf:
        ssd = etree.fromstring(zf.read("SystemStructure.ssd"))
        schema = _schema("SystemStructureDescription.xsd")
        assert schema.validate(ssd), str(schema.error_log)
        ssvs = [n for n in zf.namelist() if n.endswith(".ssv")]
        assert (len(ssvs) == 4) == (mode == "ssv")
        ssv_schema = _schema("SystemStructureParameterValues.xsd")
        for name in ssvs:
            assert ssv_schema.validate(etree.fromstring(zf.read(name))), name


@pytest.mark.parametrize("mode", MODES)
def test_archive_carries_the_built_fmus_and_the_case_parameters_read_by_fmpy(archives, fmu_dir, mode):
    _, (_, _, cosim, _) = _case_cosim(fmu_dir)
    ssd = read_ssd(str(archives[mode]))   # fmpy's own SSP reader: a parser we did not write
    with zipfile.ZipFile(archives[mode]) as zf:
        for comp in ssd.system.elements:
            assert comp.source == f"resources/{comp.name}.fmu"
            assert zf.read(comp.source) == (fmu_dir / f"{comp.name}.fmu").read_bytes()
            params = {p.name: p for b in comp.parameterBindings for s in b.parameterValues for p in s.parameters}
            expected = cosim.parameters.get(comp.name, {})
            assert sorted(params) == sorted(expected)
            for name, value in expected.items():
                p = params[name]
                got = float(p.value) if p.type == "Real" else int(p.value) if p.type == "Integer" else p.value
                choices = cosim.slaves[comp.name].choices
                if name in choices:   # a selector travels as its Integer code (spec.SELECTOR_TYPE)
                    assert p.type == "Integer" and choices[name][got - 1] == value, f"{comp.name}.{name}"
                    continue
                assert got == value, f"{comp.name}.{name}"
                if p.type == "Real":
                    assert p.unit == cosim.slaves[comp.name].var[name].unit
    assert cosim.parameters["Road"]["seed"] == SEED and cosim.parameters["Controller"]["variant"] == "fuzzy"


def test_connectors_carry_units_and_the_experiment_annotation_the_scenario(archives):
    content = read_ssp(archives["inline"])
    units = {(c.name, k.name): k.unit for c in content.system.components for k in c.connectors}
    assert units[("Damper", "damper_force")] == "N" and units[("Vehicle", "body_acceleration")] == "m/s2"
    assert len(content.system.connections) == 12
    assert content.experiment["case"] == CASE and content.experiment["seed"] == SEED
    assert (content.experiment["step"], content.experiment["stopTime"], content.experiment["warmup"]) == (1e-3, STOP, 1.0)


def test_the_same_case_exports_the_same_bytes(archives, fmu_dir, tmp_path):
    again = export_ssp(SCENARIO, CASE, out=tmp_path / "again.ssp", seed=SEED, fmu_dir=fmu_dir, stop_time=STOP)
    assert again.read_bytes() == archives["inline"].read_bytes()


def test_export_of_an_unknown_case_names_the_cases(fmu_dir, tmp_path):
    from mrcosim.cli import main
    assert main(["export-ssp", str(SCENARIO), "--case", "nope", "--out", str(tmp_path / "x.ssp"),
                 "--fmu-dir", str(fmu_dir)]) == 2
    assert not (tmp_path / "x.ssp").exists()


# ------------------------------------------------------------------ libcosim

@pytest.mark.parametrize("mode", MODES)
def test_libcosim_applies_every_bound_parameter(libcosim_runs, fmu_dir, mode):
    _, (_, _, cosim, _) = _case_cosim(fmu_dir)
    run = libcosim_runs[mode]
    assert run.parameter_mismatches == []
    assert run.parameters_checked == sum(len(v) for v in cosim.parameters.values())


@pytest.mark.parametrize("mode", MODES)
def test_libcosim_matches_our_jacobi_transfer_master_bit_for_bit(libcosim_runs, ours, mode):
    run = libcosim_runs[mode]
    assert len(run.columns["time"]) == round(STOP / 1e-3) + 1
    agreement = compare(run, ours)
    assert agreement.time_max_abs == 0.0
    assert agreement.max_abs == {k: 0.0 for k in ours.columns if k != "time"}
    assert run.kpis == ours.kpis and "rms_body_acceleration" in run.kpis
    assert np.ptp(run.columns["Controller.current"]) > 0.01   # the fuzzy law is active: not a trivial match


def test_libcosim_runs_the_native_fmus_as_our_master_does_bit_for_bit(native_fmu_dir, tmp_path):
    # the exported SSP of the native flavour (the default): libcosim loads C binaries, no Python
    ssp = export_ssp(SCENARIO, CASE, out=tmp_path / "native.ssp", seed=SEED, fmu_dir=native_fmu_dir, stop_time=STOP)
    run, mine = run_libcosim(ssp), run_ours(ssp, coupling="jacobi-transfer")
    assert run.parameter_mismatches == []
    agreement = compare(run, mine)
    assert agreement.time_max_abs == 0.0 and agreement.max_abs == {k: 0.0 for k in mine.columns if k != "time"}
    assert np.ptp(run.columns["Controller.current"]) > 0.01


def test_our_plain_jacobi_coupling_is_measurably_different_from_libcosim(libcosim_runs, archives):
    # The comparison above has power: Jacobi with feedthrough ordering is another algorithm.
    plain = run_ours(archives["inline"], coupling="jacobi", stop_time=0.2)
    lc = libcosim_runs["inline"]
    n = len(plain.columns["time"])
    diff = np.max(np.abs(plain.columns["Vehicle.body_acceleration"] - lc.columns["Vehicle.body_acceleration"][:n]))
    assert diff > 1e-3 * np.max(np.abs(lc.columns["Vehicle.body_acceleration"][:n]))


def test_libcosim_command_writes_results_and_the_comparison(archives, tmp_path, capsys):
    from mrcosim.cli import main
    out = tmp_path / "lc"
    assert main(["libcosim", str(archives["ssv"]), "--stop-time", "0.3", "--out", str(out), "--compare"]) == 0
    lines = (out / "results.csv").read_text(encoding="utf-8").splitlines()
    assert lines[0].split(",")[:2] == ['"time"', '"Road.road_height"'] and len(lines) == 1 + 301
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["agreement"]["worst_relative"] == 0.0
    assert summary["wall_time_ratio_libcosim_over_ours"] > 0
    assert "libcosim/ours" in capsys.readouterr().out


# ------------------------------------------------------------------ fmpy.ssp

def _fmpy_parameter_set(path, keep_strings: bool) -> ParameterSet:
    """The archive's bindings as fmpy.ssp.simulate_ssp takes them (it ignores the SSD's own bindings)."""
    pset = ParameterSet(name="case")
    for comp in read_ssd(str(path)).system.elements:
        for binding in comp.parameterBindings:
            for values in binding.parameterValues:
                for p in values.parameters:
                    if keep_strings or p.type != "String":
                        pset.parameters.append(FmpyParameter(name=f"{comp.name}.{p.name}", type=p.type, value=p.value))
    return pset


def test_fmpy_ssp_applies_every_binding_the_selectors_as_integer_codes(archives):
    # Until the selectors became Integer codes (spec.SELECTOR_TYPE), fmpy.ssp raised "Unsupported type:
    # String" on this archive; now it takes every binding of the fuzzy case, and the fuzzy law runs.
    from fmpy.ssp.simulation import simulate_ssp
    pset = _fmpy_parameter_set(archives["inline"], keep_strings=True)
    assert {p.type for p in pset.parameters} <= {"Real", "Integer"}
    assert next(p for p in pset.parameters if p.name == "Controller.variant").value == "2"   # 2 = fuzzy
    result = simulate_ssp(str(archives["inline"]), stop_time=1.2, step_size=1e-3, parameter_set=pset)
    assert np.ptp(result["Controller.current"]) > 0.01   # passive (the FMU's default) would be 0 A throughout


@pytest.fixture(scope="module")
def passive_archive(fmu_dir, tmp_path_factory):
    # The passive case: its selectors are the FMU defaults (passive, tanh, iso8608, class C).
    path = export_ssp(SCENARIO, "passive", out=tmp_path_factory.mktemp("p") / "passive.ssp", seed=1,
                      fmu_dir=fmu_dir, stop_time=1.5)
    content = read_ssp(path)
    for comp, values in content.parameters.items():
        starts = {v.name: v.start for v in read_model_description(str(content.fmus[comp])).modelVariables}
        assert all(values[k] == starts[k] for k, v in values.items() if isinstance(v, str)), comp
    return path


def test_fmpy_ssp_runs_numeric_parameters_one_sample_early_and_from_zero_inputs(passive_archive):
    from fmpy.ssp.simulation import simulate_ssp
    result = simulate_ssp(str(passive_archive), stop_time=1.5, step_size=1e-3,
                          parameter_set=_fmpy_parameter_set(passive_archive, keep_strings=False))
    mine = run_ours(passive_archive, coupling="jacobi-transfer")
    # fmpy accumulates t += h: 1501 steps to pass 1.5 s, and row k holds the values after the step
    # t_k -> t_k+1, labelled t_k.
    assert len(result) == 1501
    np.testing.assert_allclose(result["Road.road_height"][:1500], mine.columns["Road.road_height"][1:],
                               rtol=1e-9, atol=1e-15)
    # Its connectors start at 0.0 and it transfers nothing before the first step, so the first step
    # sees damper force 0 N and gradient 0 N.s/m instead of the damper's initial outputs (-0.127 N and
    # the tanh model's slope); the rest of its algorithm (step all, then transfer) is libcosim's. So
    # the trajectories differ by an initial disturbance that then dies out: measured 1.1 % of the
    # range at most (damper force, t = 2 ms), 0.13-0.62 % in the last 0.1 s.
    for name in ("Vehicle.body_acceleration", "Vehicle.suspension_deflection", "Damper.damper_force"):
        ref = mine.columns[name][1:]
        rel = np.abs(result[name][:1500] - ref) / np.max(np.abs(ref))
        assert 1e-6 < rel.max() < 2e-2, name
        assert rel[-100:].max() < 0.8 * rel.max(), name


# ------------------------------------------------------------------ container FMU

@pytest.fixture(scope="module")
def container(fmu_dir, tmp_path_factory):
    """The container with the SSD's connections in SSD order (the scenario's coupling set to it)."""
    return export_container(SCENARIO, CASE, out=tmp_path_factory.mktemp("c") / "QuarterCar.fmu", seed=SEED,
                            fmu_dir=fmu_dir, overrides=['experiment.coupling="sequential-transfer"'])


@pytest.fixture(scope="module")
def jacobi_container(fmu_dir, tmp_path_factory):
    """The container as exported by default: the scenario's Jacobi coupling written into its connections."""
    return export_container(SCENARIO, CASE, out=tmp_path_factory.mktemp("cj") / "QuarterCar.fmu", seed=SEED,
                            fmu_dir=fmu_dir)


def test_the_default_container_transfers_in_the_masters_jacobi_order(jacobi_container, fmu_dir):
    with zipfile.ZipFile(jacobi_container) as zf:
        config = json.loads(zf.read("resources/container.json"))
    names = [c["name"] for c in config["components"]]
    _, (_, _, cosim, _) = _case_cosim(fmu_dir)
    written = [(names[c["srcComponent"]], c["srcValueReferences"][0], names[c["dstComponent"]],
                c["dstValueReferences"][0]) for c in config["connections"]]
    planned = [(s.name, s.vr[o], d.name, d.vr[i]) for s, o, d, i in transfer_order(cosim)]
    assert written == planned
    # the loop break: the damper force reaches the Vehicle before and after the loop is evaluated
    force = (cosim.slaves["Damper"].vr["damper_force"], cosim.slaves["Vehicle"].vr["damper_force"])
    assert sum((w[1], w[3]) == force and w[0] == "Damper" for w in written) == 2
    # and first the loop breaks' sources (the Controller, whose current does not feed through, and the
    # Damper) take their inputs from the newest states, with the Road's, in order: 10 transfers, then
    # the 12 connections, then the Damper's 2 again: 12 more than connections
    assert len(written) == len(cosim.system.connections) + 12


def test_the_default_container_is_the_masters_jacobi_after_its_start(jacobi_container, fmu_dir):
    # Its pass at exitInitializationMode reads the nested FMUs' initialization-mode outputs (start
    # values), so the first step differs from the master's (which propagates after initialization);
    # from then on each step is the master's Jacobi step, and the start disturbance dies out.
    result = simulate_fmu(str(jacobi_container), stop_time=STOP, output_interval=1e-3)
    scen, (_, _, cosim, _) = _case_cosim(fmu_dir, overrides=["experiment.warmup=0.0"])
    recorder = Recorder([(c, v) for _, c, v in OUTPUTS], 1)
    run_loop(cosim, recorder, round(STOP / scen.experiment.step))
    mine = recorder.columns()
    # the Controller's current before its first step is the law at rest in both (0 A for this case)
    assert result["current"][0] == mine["Controller.current"][0] == 0.0
    for out, comp, var in OUTPUTS[:3]:
        ref = mine[f"{comp}.{var}"]
        rel = np.abs(result[out] - ref) / np.max(np.abs(ref))
        assert rel.max() > 1e-3, out
        assert rel[-100:].max() < 0.25 * rel.max(), out


def test_container_passes_fmpy_validate_and_the_fmi2_schema(container):
    assert validate_fmu(str(container)) == []
    assert compliance.schema_errors(container) == []


def test_container_exposes_the_case_parameters_and_the_loop_outputs(container, fmu_dir):
    md = read_model_description(str(container))
    variables = {v.name: v for v in md.modelVariables}
    _, (_, _, cosim, _) = _case_cosim(fmu_dir)
    for name in ("Road.speed", "Road.seed", "Road.roughness_class", "Damper.variant", "Controller.variant",
                 "Controller.fuzzy.k_velocity", "Controller.improved_fuzzy.k_acceleration", "Vehicle.ms"):
        assert variables[name].causality == "parameter", name
    assert variables["Controller.variant"].start == "2" and variables["Road.seed"].start == str(SEED)   # 2 = fuzzy
    assert variables["Road.speed"].unit == "m/s"
    for comp, values in cosim.parameters.items():   # every value the case sets is there, at its value
        for name, value in values.items():
            start = variables[f"{comp}.{name}"].start
            choices = cosim.slaves[comp].choices
            if name in choices:   # a selector: its Integer code (spec.SELECTOR_TYPE)
                assert choices[name][int(start) - 1] == value, f"{comp}.{name}"
                continue
            assert (float(start) if isinstance(value, float) else type(value)(start)) == value, f"{comp}.{name}"
    for out, comp, var in OUTPUTS:
        assert variables[out].causality == "output"
        assert variables[out].unit == cosim.slaves[comp].var[var].unit


def _ours_sequential(fmu_dir, stop, overrides=()):
    scen, (_, _, cosim, _) = _case_cosim(fmu_dir, overrides=["experiment.coupling=\"sequential-transfer\"",
                                                             f"experiment.stop_time={stop}", "experiment.warmup=0.0",
                                                             *overrides])
    recorder = Recorder([(c, v) for _, c, v in OUTPUTS], 1)
    run_loop(cosim, recorder, round(stop / scen.experiment.step))
    return {f"{c}.{v}": np.asarray(x) for (c, v), x in zip(recorder.variables, zip(*recorder.rows))}


def test_container_in_fmpy_matches_our_sequential_transfer_master_bit_for_bit(container, fmu_dir):
    result = simulate_fmu(str(container), stop_time=STOP, output_interval=1e-3)
    mine = _ours_sequential(fmu_dir, STOP)
    assert len(result) == round(STOP / 1e-3) + 1
    for out, comp, var in OUTPUTS:
        assert np.array_equal(result[out], mine[f"{comp}.{var}"]), out
    assert np.ptp(result["current"]) > 0.01


def test_a_container_parameter_set_in_fmpy_reaches_the_nested_fmu(container, fmu_dir):
    start = {"Road.speed": 20.0, "Controller.variant": 4}   # 4 = skyhook_onoff
    result = simulate_fmu(str(container), stop_time=0.3, output_interval=1e-3, start_values=start)
    mine = _ours_sequential(fmu_dir, 0.3, ["components.Road.parameters.speed=20.0",
                                           "cases.fuzzy.components.Controller.parameters.variant=\"skyhook_onoff\""])
    default = simulate_fmu(str(container), stop_time=0.3, output_interval=1e-3)
    assert np.array_equal(result["body_acceleration"], mine["Vehicle.body_acceleration"])
    assert not np.array_equal(result["body_acceleration"], default["body_acceleration"])


def test_sequential_transfer_is_not_libcosims_algorithm(fmu_dir, archives):
    # The two exact matches are of two different algorithms (feedthrough read within the pass or not).
    seq = _ours_sequential(fmu_dir, 0.2)["Vehicle.body_acceleration"]
    jt = run_ours(archives["inline"], coupling="jacobi-transfer", stop_time=0.2).columns["Vehicle.body_acceleration"]
    assert not np.array_equal(seq, jt)
