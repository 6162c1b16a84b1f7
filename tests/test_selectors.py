"""Selectors (mrcosim.spec.SELECTOR_TYPE): Integer codes in both FMU flavours, names in the master.

One table: spec.selectors per component, code k = the k-th name. Every selector of every FMU, in
both flavours: declared Integer with min 1 and max n, the codes in its description; an
out-of-range code is refused at fmi2ExitInitializationMode with one line naming the variable (the
same text in both flavours); the selection is logged at initialization. The master takes names
(scenario, --set) or codes (an SSD binding) and refuses an unknown one with one line naming it.
"""
from __future__ import annotations

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException

from fmu_harness import Instance
from mrcosim.build import REPO, all_specs
from mrcosim.master.cosim import ConfigurationError, selector_choices
from mrcosim.master.run import prepare
from mrcosim.master.scenario import load_scenario
from mrcosim.spec import SELECTOR_TYPE, codes_text

SPECS = all_specs()
SELECTORS = [(c, v.name) for c, spec in SPECS.items() for v in spec.variables if v.choices]
KINDS = ("native", "python")


@pytest.fixture(scope="module")
def unzipped(fmu_dirs, tmp_path_factory):
    root = tmp_path_factory.mktemp("unzipped-selectors")
    out = {}
    for kind, folder in fmu_dirs.items():
        for name in {c for c, _ in SELECTORS}:
            path = folder / f"{name}.fmu"
            out[kind, name] = (read_model_description(str(path)), extract(str(path), unzipdir=str(root / kind / name)))
    return out


def test_the_selectors_are_the_physics_string_choices():
    assert SELECTORS == [("Road", "profile"), ("Road", "roughness_class"), ("Damper", "variant"),
                         ("Controller", "variant"), ("Controller", "fuzzy.rule_pb_pb")]
    for comp, name in SELECTORS:
        var = next(v for v in SPECS[comp].variables if v.name == name)
        default = SPECS[comp].parameters()[name][0]
        assert var.type == SELECTOR_TYPE and var.choices[var.start - 1] == default   # the physics default
        assert SPECS[comp].defaults()[name] == default
    strings = sorted((c, v.name) for c, s in SPECS.items() for v in s.variables if v.type == "String")
    assert strings == [("Actuator", "currents"), ("Road", "csv.file")]   # data, not selectors


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("comp,name", SELECTORS)
def test_each_flavour_declares_the_selector_with_its_codes(unzipped, kind, comp, name):
    md, _ = unzipped[kind, comp]
    var = next(v for v in md.modelVariables if v.name == name)
    names = next(v for v in SPECS[comp].variables if v.name == name).choices
    assert (var.type, str(var.min), str(var.max), var.causality) == ("Integer", "1", str(len(names)), "parameter")
    assert codes_text(names) in var.description
    assert selector_choices(md)[name] == names


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("comp,name", SELECTORS)
@pytest.mark.parametrize("code", ("zero", "n+1"))
def test_a_code_out_of_range_is_one_line_naming_the_variable(unzipped, kind, comp, name, code):
    md, directory = unzipped[kind, comp]
    names = selector_choices(md)[name]
    value = 0 if code == "zero" else len(names) + 1
    inst = Instance(md, directory, label=f"sel_{kind}", logging_on=True)
    try:
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
        inst.fmu.setInteger([inst.vr[name]], [value])
        with pytest.raises(FMICallException):
            inst.fmu.exitInitializationMode()
        expected = f"invalid parameter: parameter '{name}' = {value} is not one of its names or codes " \
                   f"({codes_text(names)})"
        assert [t for t in inst.errors() if expected in t and "\n" not in t.strip()], inst.messages
    finally:
        inst.fmu.freeInstance()


@pytest.mark.parametrize("kind", KINDS)
def test_each_flavour_logs_the_selection_it_runs_at_initialization(unzipped, kind):
    md, directory = unzipped[kind, "Controller"]
    inst = Instance(md, directory, label=f"log_{kind}", logging_on=True)
    try:
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
        inst.set({"variant": "fuzzy", "fuzzy.rule_pb_pb": "S"})
        inst.fmu.exitInitializationMode()
        assert [t for _, t in inst.messages if t.endswith("selection: variant = 2 (fuzzy), fuzzy.rule_pb_pb = 1 (S)")], \
            inst.messages
        inst.fmu.terminate()
    finally:
        inst.fmu.freeInstance()


def _prepare(fmu_dir, *overrides):
    scen = load_scenario(REPO / "scenarios" / "controllers.toml",
                         ["experiment.stop_time=0.01", "experiment.warmup=0.0", "experiment.seeds=[2]", *overrides])
    _, plans = prepare(scen, fmu_dir)
    return {p[0].name: p[2] for p in plans}


def test_the_master_keeps_names_and_sets_codes(native_fmu_dir):
    cosim = _prepare(native_fmu_dir)["fuzzy"]
    assert cosim.parameters["Controller"]["variant"] == "fuzzy"   # results and sweeps speak names
    assert cosim.slaves["Controller"].choices["variant"][2 - 1] == "fuzzy"


@pytest.mark.parametrize("value,ok", [('"fuzy"', False), ("12", False), ("2", True)])
def test_the_master_takes_a_name_or_a_code_and_refuses_others_naming_the_variable(native_fmu_dir, value, ok):
    key = "cases.fuzzy.components.Controller.parameters.variant"
    if ok:
        assert _prepare(native_fmu_dir, f"{key}={value}")["fuzzy"].parameters["Controller"]["variant"] == "fuzzy"
        return
    with pytest.raises(ConfigurationError) as info:
        _prepare(native_fmu_dir, f"{key}={value}")
    text = str(info.value)
    assert "Controller.variant = " in text and "is not one of its names or codes (1 = passive, 2 = fuzzy" in text
    assert "\n" not in text
