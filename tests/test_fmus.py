"""FMU quality, checked on the built FMUs (session fixture ``fmu_dir``) for every FMU.

What the issue asks of every FMU: fmpy validate and the FMI 2.0 XSD pass,
units with UnitDefinitions, the port contract (an independent table below,
written from the issue text, not from the spec), variants that share the
ports and each run, parameters settable before initialization, the same
numbers in a non-Python host (the C host) as in fmpy, deterministic builds
with a content GUID, a README checked against the spec, and FMI Cross-Check
reference files that fmpy reproduces.
"""
from __future__ import annotations

import re
import shutil
import zipfile
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.cross_check import validate_result
from fmpy.cross_check.validate_vendor_repo import validate_test_fmu
from fmpy.util import read_csv, read_ref_opt_file

import mrcosim.build as build
from mrcosim import crosscheck, docs
from mrcosim.exchange import compliance
from mrcosim.build import FMUS_DIR, all_specs, build_all, content_guid
from mrcosim.physics import control, damper, road
from mrcosim.spec import UNITS

SPECS = all_specs()
NAMES = sorted(SPECS)

# ------------------------------------------------------------------ the contract (issue 2, "Port contract")

CONTRACT_PORTS = {
    "Road": {"road_height": ("output", "m"), "road_velocity": ("output", "m/s")},
    "Vehicle": {
        "road_height": ("input", "m"), "damper_force": ("input", "N"),
        "body_displacement": ("output", "m"), "body_velocity": ("output", "m/s"),
        "body_acceleration": ("output", "m/s2"), "wheel_displacement": ("output", "m"),
        "wheel_velocity": ("output", "m/s"), "suspension_deflection": ("output", "m"),
        "suspension_velocity": ("output", "m/s"), "tyre_deflection": ("output", "m"),
    },
    "Damper": {
        "suspension_deflection": ("input", "m"), "suspension_velocity": ("input", "m/s"),
        "current": ("input", "A"), "damper_force": ("output", "N"),
    },
    "Controller": {
        "body_acceleration": ("input", "m/s2"), "body_velocity": ("input", "m/s"),
        "wheel_velocity": ("input", "m/s"), "suspension_deflection": ("input", "m"),
        "suspension_velocity": ("input", "m/s"), "current": ("output", "A"),
    },
}
# name -> (type, unit, default); None: any default
CONTRACT_PARAMETERS = {
    "Road": {"roughness_class": ("Integer", None, "3"), "speed": ("Real", "m/s", 50.0 / 3.6),
             "seed": ("Integer", None, None)},
}
PORT_CASES = [(fmu, port) for fmu, ports in CONTRACT_PORTS.items() for port in ports]
PARAMETER_CASES = [(fmu, p) for fmu, params in CONTRACT_PARAMETERS.items() for p in params]

# Variants the physics factories accept, to check that the spec lists the real ones.
PHYSICS_VARIANTS = {"damper": tuple(damper.VARIANTS), "road": tuple(road.PROFILES),
                    "controller": tuple(control.VARIANTS)}
VARIANT_CASES = [(name, v) for name in NAMES for v in SPECS[name].variants]


@pytest.fixture(scope="module")
def descriptions(fmu_dir):
    # validate=True: fmpy checks modelDescription.xml against the FMI 2.0 XSD it ships
    return {name: read_model_description(str(fmu_dir / f"{name}.fmu"), validate=True) for name in NAMES}


def _variables(md) -> dict:
    return {v.name: v for v in md.modelVariables}


# ------------------------------------------------------------------ validation

# The checks shared with `mrcosim validate` live in mrcosim.exchange.compliance.

@pytest.mark.parametrize("name", NAMES, ids=NAMES)
def test_fmpy_validate_reports_no_problems(fmu_dir, name):
    assert compliance.fmpy_problems(fmu_dir / f"{name}.fmu") == []


@pytest.mark.parametrize("name", NAMES, ids=NAMES)
def test_model_description_is_valid_against_the_fmi2_schema(fmu_dir, name):
    assert compliance.schema_errors(fmu_dir / f"{name}.fmu") == []


# ------------------------------------------------------------------ units

_SYMBOLS = {  # SI base-unit exponents of the symbols the FMUs use, written here independently of spec.UNITS
    "m": {"m": 1}, "s": {"s": 1}, "kg": {"kg": 1}, "A": {"A": 1}, "rad": {"rad": 1}, "cycle": {},
    "N": {"kg": 1, "m": 1, "s": -2}, "V": {"kg": 1, "m": 2, "s": -3, "A": -1}, "Hz": {"s": -1},
}


def _dimension(unit: str) -> dict:
    """Base-unit exponents of a unit string in FMI/Modelica syntax ("N.s/(m.A2)", "m-2", "1/s")."""
    numerator, _, denominator = unit.partition("/")
    exponents = Counter()
    for part, sign in ((numerator, 1), (denominator, -1)):
        part = part.strip().removeprefix("(").removesuffix(")")
        if part in ("", "1"):
            continue
        for factor in part.split("."):
            match = re.fullmatch(r"([A-Za-z]+)(-?\d+)?", factor)
            assert match, f"cannot parse factor {factor!r} of unit {unit!r}"
            for base, e in _SYMBOLS[match.group(1)].items():
                exponents[base] += sign * int(match.group(2) or 1) * e
    return {k: e for k, e in exponents.items() if e}


@pytest.mark.parametrize("name", NAMES, ids=NAMES)
def test_every_real_variable_has_a_unit(descriptions, name):
    missing = [v.name for v in descriptions[name].modelVariables if v.type == "Real" and not v.unit]
    assert missing == []


@pytest.mark.parametrize("name", NAMES, ids=NAMES)
def test_unit_definitions_list_exactly_the_units_used(descriptions, name):
    md = descriptions[name]
    used = {v.unit for v in md.modelVariables if v.unit}
    assert sorted(u.name for u in md.unitDefinitions) == sorted(used)


@pytest.mark.parametrize("name", NAMES, ids=NAMES)
def test_base_units_match_the_dimension_of_each_unit(descriptions, name):
    for unit in descriptions[name].unitDefinitions:
        declared = {k: getattr(unit.baseUnit, k) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
                    if getattr(unit.baseUnit, k)}
        assert (unit.baseUnit.factor, unit.baseUnit.offset) == (1.0, 0.0), unit.name
        assert declared == _dimension(unit.name), unit.name
        assert declared == {k: e for k, e in UNITS[unit.name].items() if e}, unit.name


# ------------------------------------------------------------------ contract

def test_every_contract_fmu_is_built(fmu_dir):
    assert sorted(CONTRACT_PORTS) == sorted(n for n in CONTRACT_PORTS if (fmu_dir / f"{n}.fmu").is_file())


@pytest.mark.parametrize("fmu,port", PORT_CASES, ids=[f"{f}.{p}" for f, p in PORT_CASES])
def test_port_matches_the_contract(descriptions, fmu, port):
    causality, unit = CONTRACT_PORTS[fmu][port]
    var = _variables(descriptions[fmu]).get(port)
    assert var is not None, f"{fmu} has no variable {port}"
    assert (var.type, var.causality, var.unit) == ("Real", causality, unit)
    assert var.variability == "continuous"
    assert var.description


@pytest.mark.parametrize("fmu,param", PARAMETER_CASES, ids=[f"{f}.{p}" for f, p in PARAMETER_CASES])
def test_parameter_matches_the_contract(descriptions, fmu, param):
    type_, unit, default = CONTRACT_PARAMETERS[fmu][param]
    var = _variables(descriptions[fmu])[param]
    assert (var.type, var.causality, var.unit) == (type_, "parameter", unit)
    if type_ == "Real":
        assert float(var.start) == pytest.approx(default, rel=1e-15)
    elif default is not None:
        assert var.start == default


@pytest.mark.parametrize("name", [n for n in NAMES if SPECS[n].variants],
                         ids=[n for n in NAMES if SPECS[n].variants])
def test_variants_are_one_selector_parameter_of_one_model_description(descriptions, name):
    spec = SPECS[name]
    # One FMU per kind: the variant is a selector parameter (an Integer code, spec.SELECTOR_TYPE), so
    # every variant has the same modelDescription, hence the same ports; the listed variants are the
    # ones the physics accepts, each named with its code in the description.
    var = _variables(descriptions[name])[spec.variant_key]
    assert (var.type, var.causality) == ("Integer", "parameter")
    assert tuple(spec.variants) == PHYSICS_VARIANTS[spec.kind]
    assert (str(var.min), str(var.max)) == ("1", str(len(spec.variants)))
    assert 1 <= int(var.start) <= len(spec.variants)
    for code, variant in enumerate(spec.variants, 1):
        assert f"{code} = {variant}" in var.description


# Inputs held constant in the variant runs and the C host runs (SI).
INPUTS = {
    "Vehicle": {"road_height": 0.01, "damper_force": 50.0},
    "Damper": {"suspension_deflection": 0.002, "suspension_velocity": 0.05, "current": 0.2},
    "Controller": {"body_acceleration": 0.8, "body_velocity": 0.12, "wheel_velocity": -0.05,
                   "suspension_deflection": 0.004, "suspension_velocity": 0.17},
}
VARIANT_OVERRIDES = {("Road", "bump"): {"start_distance": 9.5}}   # reach the bump within 0.1 s


def _csv_road(tmp_path: Path) -> str:
    path = tmp_path / "profile.csv"
    path.write_text("distance,height\n0,0\n1,0.01\n2,-0.005\n3,0.002\n", encoding="utf-8")
    return str(path)


def _direct_outputs(name, variant, params, inputs, times):
    """The same outputs computed with the physics modules, or None for a stateful model."""
    if name == "Damper":
        model = damper.make_damper(variant, params)
        if model.n_states:
            return None
        f = model.force([], inputs["suspension_deflection"], inputs["suspension_velocity"], inputs["current"])
        return {"damper_force": np.full(len(times), f)}
    if name == "Controller":
        # one sample of computation delay: the law at rest at t = 0, the law of the (constant) inputs after
        law = control.make_controller(variant, {k: v for k, v in params.items() if k != "variant"})
        current = np.full(len(times), law.current(control.ControllerInputs(**inputs)))
        current[0] = law.current(control.ControllerInputs(0.0, 0.0, 0.0, 0.0, 0.0))
        return {"current": current}
    if name == "Road":
        profile = road.make_road(None, params)
        return {"road_height": np.array([profile.height_at(t) for t in times])}
    return None


@pytest.mark.parametrize("name,variant", VARIANT_CASES, ids=[f"{n}-{v}" for n, v in VARIANT_CASES])
def test_each_variant_runs_and_computes_its_model(fmu_dir, tmp_path, name, variant):
    spec = SPECS[name]
    settings = {spec.variant_key: variant, **VARIANT_OVERRIDES.get((name, variant), {})}
    if (name, variant) == ("Road", "csv"):
        settings["csv.file"] = _csv_road(tmp_path)
    inputs = INPUTS.get(name, {})
    result = simulate_fmu(str(fmu_dir / f"{name}.fmu"), start_time=0.0, stop_time=0.1, output_interval=1e-3,
                          start_values=compliance.with_codes(read_model_description(str(fmu_dir / f"{name}.fmu")),
                                                             {**settings, **inputs}))
    assert result["time"][-1] == pytest.approx(0.1)
    for out in result.dtype.names[1:]:
        assert np.all(np.isfinite(result[out])), out
    params = {**spec.defaults(), **settings}
    expected = _direct_outputs(name, variant, params, inputs, result["time"])
    if expected is None:   # stateful model: at least the force must respond to the inputs
        assert np.ptp(result["damper_force"]) > 0.0
        return
    for out, values in expected.items():
        np.testing.assert_allclose(result[out], values, rtol=1e-12, atol=1e-15, err_msg=out)
    if name == "Road" and variant != "iso8608":
        assert np.ptp(result["road_height"]) > 0.0   # the override puts a feature inside the run


# ------------------------------------------------------------------ parameters

@pytest.mark.parametrize("name", NAMES, ids=NAMES)
def test_parameters_are_settable_before_initialization(descriptions, name):
    params = [v for v in descriptions[name].modelVariables if v.causality == "parameter"]
    assert params
    for var in params:
        assert var.variability in ("fixed", "tunable"), var.name
        assert var.initial == "exact", var.name
        assert var.start is not None, var.name


def test_a_vehicle_parameter_set_before_initialization_takes_effect(fmu_dir):
    # at rest, body_acceleration = -(ks*(zs - zu) + Fd)/ms = -Fd/ms exactly
    result = simulate_fmu(str(fmu_dir / "Vehicle.fmu"), stop_time=0.01, output_interval=0.01,
                          start_values={"ms": 200.0, "damper_force": 100.0})
    assert result["body_acceleration"][0] == -0.5


def test_a_road_parameter_set_before_initialization_takes_effect(fmu_dir):
    result = simulate_fmu(str(fmu_dir / "Road.fmu"), stop_time=0.05, output_interval=0.01,
                          start_values={"speed": 10.0, "start_distance": 3.0})
    np.testing.assert_allclose(result["distance"], 3.0 + 10.0 * result["time"], rtol=1e-14)


# ------------------------------------------------------------------ a host that is not Python

HOST_SETTINGS = {   # parameters set in the C host run, besides the INPUTS
    "Road": {"roughness_class": "D", "seed": 7},
    "Damper": {"variant": "bouc_wen"},          # stateful: exercises the integration inside the FMU
    "Controller": {"variant": "improved_fuzzy"},
}


@pytest.mark.parametrize("name", NAMES, ids=NAMES)
def test_c_host_runs_the_fmu_and_matches_fmpy(fmu_dir, c_host, tmp_path, name, descriptions):
    fmu = fmu_dir / f"{name}.fmu"
    settings = {**HOST_SETTINGS.get(name, {}), **INPUTS.get(name, {})}
    rows, outputs = compliance.run_c_host(c_host, fmu, settings, 0.05, 0.01, tmp_path)
    assert outputs == [v.name for v in descriptions[name].modelVariables if v.causality == "output"]
    assert rows.shape == (6, 1 + len(outputs))
    assert np.all(np.isfinite(rows))
    reference = simulate_fmu(str(fmu), stop_time=0.05, output_interval=0.01,
                             start_values=compliance.with_codes(read_model_description(str(fmu)), settings))
    np.testing.assert_allclose(rows[:, 0], reference["time"], rtol=0, atol=1e-12)
    for i, name_ in enumerate(outputs, start=1):
        np.testing.assert_allclose(rows[:, i], reference[name_], rtol=1e-12, atol=1e-300, err_msg=name_)


# ------------------------------------------------------------------ deterministic builds

@pytest.fixture(scope="module")
def second_build(tmp_path_factory):
    out = tmp_path_factory.mktemp("second_build")
    build_all(out, kind="python")   # the same kind as the fmu_dir fixture
    return out


def _model_description_bytes(path: Path) -> bytes:
    with zipfile.ZipFile(path) as zf:
        return zf.read("modelDescription.xml")


@pytest.mark.parametrize("name", NAMES, ids=NAMES)
def test_two_builds_give_identical_bytes(fmu_dir, second_build, name):
    first, second = fmu_dir / f"{name}.fmu", second_build / f"{name}.fmu"
    assert _model_description_bytes(first) == _model_description_bytes(second)
    assert first.read_bytes() == second.read_bytes()


@pytest.mark.parametrize("name", NAMES, ids=NAMES)
def test_guid_is_the_content_hash_of_the_archive(fmu_dir, descriptions, name):
    with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as zf:
        files = {n: zf.read(n) for n in zf.namelist() if n != "modelDescription.xml"}
    guid = content_guid(SPECS[name], files)
    assert descriptions[name].guid == "{" + guid + "}"
    changed = dict(files)
    key = sorted(n for n in files if n.startswith("resources/models/"))[0]
    changed[key] = files[key] + b"\n# one more comment\n"
    assert content_guid(SPECS[name], changed) != guid


def test_guid_changes_when_a_model_file_changes(fmu_dir, tmp_path, monkeypatch):
    models = tmp_path / "models"
    shutil.copytree(build.MODELS_DIR, models)
    target = models / "vehicle-quarter-car-meng-zhou-2019.toml"
    target.write_text(target.read_text(encoding="utf-8") + "\n# edited\n", encoding="utf-8")
    monkeypatch.setattr(build, "MODELS_DIR", models)
    rebuilt = build.build_fmu(SPECS["Road"], tmp_path / "out", kind="python")   # carries models/ in resources
    before = _model_description_bytes(fmu_dir / "Road.fmu").decode()
    after = _model_description_bytes(rebuilt).decode()
    guid = re.compile(r'guid="\{[0-9a-f-]+\}"')
    assert guid.search(before).group() != guid.search(after).group()
    assert guid.sub("", before) == guid.sub("", after)   # only the GUID moved


# ------------------------------------------------------------------ README

def _readme(name) -> str:
    path = FMUS_DIR / name / "README.md"
    assert path.is_file(), f"{path} is missing"
    return path.read_text(encoding="utf-8")


@pytest.mark.parametrize("name", NAMES, ids=NAMES)
def test_readme_contains_the_block_generated_from_the_spec(name):
    assert docs.generated_block(SPECS[name]) in _readme(name), "run `mrcosim docs`"


@pytest.mark.parametrize("name", NAMES, ids=NAMES)
def test_readme_has_equations_and_describes_every_variant_by_hand(name):
    text = _readme(name)
    written = text.replace(docs.generated_block(SPECS[name]), "")
    assert re.search(r"^## Equations\b", written, re.MULTILINE)
    for variant in SPECS[name].variants:
        assert f"`{variant}`" in written, variant


@pytest.mark.parametrize("name", NAMES, ids=NAMES)
def test_each_flavour_ships_documentation_written_for_it(name):
    from mrcosim.build import OUTSIDE_PYTHON, documentation
    spec = SPECS[name]
    python, native = documentation(spec, "python").decode(), documentation(spec, "native").decode()
    assert python == _readme(name)
    section = native[native.index(OUTSIDE_PYTHON):]
    section = section[:section.index("\n## ", len(OUTSIDE_PYTHON))]
    assert f"native build of {name}" in section and "no Python" in section
    assert "pythonfmu" not in section and "CPython minor version" not in section
    assert native.replace(section, "") == python.replace(python[python.index(OUTSIDE_PYTHON):][
        :python[python.index(OUTSIDE_PYTHON):].index("\n## ", len(OUTSIDE_PYTHON))], "")


# ------------------------------------------------------------------ cross-check files

def _has_inputs(name) -> bool:
    return bool(SPECS[name].by_causality("input"))


@pytest.mark.parametrize("name", NAMES, ids=NAMES)
def test_cross_check_folder_passes_fmpy_validation(fmu_dir, tmp_path, name):
    if not _has_inputs(name):
        assert not (FMUS_DIR / name / f"{name}_in.csv").exists()
    model_dir, missing = compliance.write_tree_entry(fmu_dir / f"{name}.fmu", FMUS_DIR, tmp_path)
    assert missing == [], "run `mrcosim crosscheck --write`"
    assert model_dir == tmp_path / "fmus" / "2.0" / "cs" / "linux64" / "mrcosim" / "0.1.0" / name
    assert compliance.tree_problems(model_dir) == []
    assert validate_test_fmu(str(model_dir)) == []


@pytest.mark.parametrize("name", NAMES, ids=NAMES)
def test_fmpy_reproduces_the_reference_result(fmu_dir, name):
    folder = FMUS_DIR / name
    opts = read_ref_opt_file(str(folder / f"{name}_ref.opt"))
    reference = read_csv(str(folder / f"{name}_ref.csv"))
    signals = read_csv(str(folder / f"{name}_in.csv")) if _has_inputs(name) else None
    result = simulate_fmu(str(fmu_dir / f"{name}.fmu"), start_time=opts["StartTime"], stop_time=opts["StopTime"],
                          output_interval=opts["StepSize"], relative_tolerance=opts["RelTol"], input=signals)
    assert validate_result(result=result, reference=reference, t_start=opts["StartTime"],
                           t_stop=opts["StopTime"]) is None
    assert reference.dtype.names == result.dtype.names
    np.testing.assert_allclose(result["time"], reference["time"], rtol=0, atol=1e-12)
    for out in reference.dtype.names[1:]:
        scale = float(np.max(np.abs(reference[out]))) or 1.0
        assert float(np.max(np.abs(result[out] - reference[out]))) <= 1e-9 * scale, out


@pytest.mark.parametrize("name", NAMES, ids=NAMES)
def test_reference_experiment_matches_the_stored_files(tmp_path, name):
    # The stored files are what crosscheck.py writes today (no stale hand edits).
    exp = crosscheck.experiment(name, tuple(v.name for v in SPECS[name].by_causality("input")))
    crosscheck.write_opt_file(tmp_path / "opt", exp)
    assert (tmp_path / "opt").read_bytes() == (FMUS_DIR / name / f"{name}_ref.opt").read_bytes()
    if exp.inputs:
        crosscheck.write_input_csv(tmp_path / "in", exp)
        assert (tmp_path / "in").read_bytes() == (FMUS_DIR / name / f"{name}_in.csv").read_bytes()


def test_damper_reference_shows_the_clamp_and_the_staircase():
    # The experiment's last level (0.4 A) is above current_max = 0.3 A: the applied current stops at 0.3 A,
    # and the force range grows with every level below it.
    ref = read_csv(str(FMUS_DIR / "Damper" / "Damper_ref.csv"))
    levels = crosscheck._DAMPER_LEVELS
    period = crosscheck._DAMPER_LEVEL_TIME
    peaks, applied = [], []
    for k in range(len(levels)):
        inside = (ref["time"] > k * period + 0.01) & (ref["time"] < (k + 1) * period - 0.01)
        peaks.append(float(np.max(np.abs(ref["damper_force"][inside]))))
        applied.append(float(np.max(ref["applied_current"][inside])))
    assert applied == pytest.approx([min(i, 0.3) for i in levels], abs=1e-15)
    assert all(b > a for a, b in zip(peaks[:-2], peaks[1:-1]))
    assert peaks[-1] == pytest.approx(peaks[-2], rel=1e-3)


def test_crosscheck_command_fails_on_a_changed_reference(fmu_dir, tmp_path, monkeypatch, capsys):
    from mrcosim.cli import main
    fmus = tmp_path / "fmus"
    shutil.copytree(FMUS_DIR / "Damper", fmus / "Damper")
    monkeypatch.setattr(build, "FMUS_DIR", fmus)
    assert main(["crosscheck", "Damper", "--fmu-dir", str(fmu_dir)]) == 0
    ref = fmus / "Damper" / "Damper_ref.csv"
    lines = ref.read_text(encoding="utf-8").splitlines()
    t, force, *rest = lines[2000].split(",")
    lines[2000] = ",".join([t, repr(float(force) * (1 + 1e-6)), *rest])   # one sample, 1 ppm off
    ref.write_text("\n".join(lines) + "\n", encoding="utf-8")
    assert main(["crosscheck", "Damper", "--fmu-dir", str(fmu_dir)]) == 1
    assert "Damper: max scaled error" in capsys.readouterr().out
