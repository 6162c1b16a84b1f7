"""The native flavour of every FMU: compliance, FMU state, bad input, and parity with the Python flavour.

- every native FMU validates with fmpy (0 problems) and against the FMI 2.0 XSD, declares the
  Python flavour's variables exactly, needs no execution tool, can get/set and serialize its state,
  lists its C sources, and rebuilds to the same bytes;
- the C host (native/fmu_host.c, no Python in the process) runs every FMU and variant and prints
  what fmpy gets in this process;
- a state taken with fmi2GetFMUstate (or serialized, then deserialized into a fresh instance)
  continues bit for bit; a damaged serialized state is refused with a message;
- outputs with initial="exact" can be set before initialization, not after;
- bad input gives the Python flavour's messages (NaN input, every parameter made invalid, wrong
  GUID, doStep before initialization, bad value reference) and non-finite times are refused;
- PARITY: for every FMU x variant (parameter sets included) the native outputs equal the Python
  flavour's on the cross-check inputs and on seeded random input sequences with variable steps, to
  1e-12 of each output's range (tests/test_native_parity.py: the closed-loop KPIs).
"""
from __future__ import annotations

import math
import zipfile
from xml.etree import ElementTree

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.util import read_csv, read_ref_opt_file

from fmu_harness import INPUT_RANGES, SPECS, Instance, cases, random_inputs, resolve, run_sequence, scaled_error
from mrcosim import build, crosscheck
from mrcosim.physics import limits, road
from mrcosim.exchange import compliance

NAMES = sorted(SPECS)
KINDS = ("native", "python")
CASES = cases()
CASE_IDS = [f"{name}-{label}" for name, label, _ in CASES]
PARITY_RTOL = 1e-12
ERROR = 3


@pytest.fixture(scope="module")
def unzipped(fmu_dirs, tmp_path_factory):
    """(kind, name) -> (model description, unzipped folder)."""
    root = tmp_path_factory.mktemp("unzipped-kinds")
    out = {}
    for kind, folder in fmu_dirs.items():
        for name in NAMES:
            path = folder / f"{name}.fmu"
            out[kind, name] = (read_model_description(str(path)), extract(str(path), unzipdir=str(root / kind / name)))
    return out


@pytest.fixture(scope="module")
def road_csv(tmp_path_factory):
    path = tmp_path_factory.mktemp("road-csv") / "profile.csv"
    rows = ["distance,height"] + [f"{0.5 * k!r},{0.01 * math.sin(0.37 * k)!r}" for k in range(400)]
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return path


def _instance(unzipped, kind, name, label="p"):
    md, directory = unzipped[kind, name]
    return Instance(md, directory, label=f"{kind}_{label}")


# ------------------------------------------------------------------ the archive

@pytest.mark.parametrize("name", NAMES)
def test_native_fmu_validates(native_fmu_dir, name):
    path = native_fmu_dir / f"{name}.fmu"
    assert compliance.fmpy_problems(path) == []
    assert compliance.schema_errors(path) == []


def _variable_rows(md):
    rows = []
    for v in md.modelVariables:
        rows.append((v.name, v.valueReference, v.type, v.causality, v.variability, v.initial, v.unit,
                     v.description, v.start))
    return rows


@pytest.mark.parametrize("name", NAMES)
def test_native_variables_are_the_python_flavours(fmu_dirs, name):
    """The Python flavour's variables, value references and dependencies; then (native only, for Model
    Exchange) the spec's me_variables."""
    native, python = (read_model_description(str(fmu_dirs[k] / f"{name}.fmu")) for k in KINDS)
    rows = _variable_rows(python)
    assert _variable_rows(native)[:len(rows)] == rows
    assert [v.name for v in native.modelVariables[len(rows):]] == [v.name for v in SPECS[name].me_variables]
    deps = lambda md: [(u.variable.name, [d.name for d in (u.dependencies or [])]) for u in md.outputs]
    # native: plus every continuous state for an output that is not one (Model Exchange's knowns)
    states = [s.name for s in SPECS[name].me.states]
    native_deps = [(out, [d for d in ds if d not in states]) for out, ds in deps(native)]
    assert native_deps == deps(python)
    for out, ds in deps(native):
        assert [d for d in ds if d in states] == ([] if out in states else states), out
    initial = lambda md: [(u.variable.name, [d.name for d in (u.dependencies or [])]) for u in md.initialUnknowns]
    locals_ = [(v.name, []) for v in SPECS[name].me_variables if v.causality == "local"]
    assert initial(native) == initial(python) + locals_


@pytest.mark.parametrize("name", NAMES)
def test_native_capabilities_and_sources(native_fmu_dir, name):
    path = native_fmu_dir / f"{name}.fmu"
    md = read_model_description(str(path))
    cs = md.coSimulation
    assert cs.needsExecutionTool is False
    assert cs.canGetAndSetFMUstate is True and cs.canSerializeFMUstate is True
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        root = ElementTree.fromstring(zf.read("modelDescription.xml"))
    c_files = sorted(n[len("sources/"):] for n in names if n.startswith("sources/") and n.endswith(".c"))
    # fmi2_me.c is included by fmi2_cs.c (one instance core): in sources/, not compiled on its own
    compiled = [n for n in c_files if n not in build.INCLUDED_ONLY]
    for interface in ("CoSimulation", "ModelExchange"):
        listed = [f.get("name") for f in root.findall(f"./{interface}/SourceFiles/File")]
        assert sorted(listed) == compiled, interface
    assert {"fmi2_cs.c", "model.c"} <= set(compiled) and "fmi2_me.c" in c_files
    me = md.modelExchange
    assert me.needsExecutionTool is False
    assert me.canGetAndSetFMUstate is True and me.canSerializeFMUstate is True
    for header in ("model.h", "model_vars.h", "fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"):
        assert f"sources/{header}" in names
    assert not [n for n in names if n.startswith("resources/")], "a native FMU needs no resources"
    for platform, suffix in build.LIBRARY_SUFFIX.items():
        assert f"binaries/{platform}/{name}{suffix}" in names


def test_native_rebuild_is_byte_identical(native_fmu_dir, tmp_path):
    again = build.build_all(tmp_path, ["Actuator"], kind="native")[0]
    assert again.read_bytes() == (native_fmu_dir / "Actuator.fmu").read_bytes()


def test_native_guid_follows_the_sources():
    spec = SPECS["Actuator"]
    files = {"sources/model.c": b"int x;\n"}
    changed = {"sources/model.c": b"int y;\n"}
    assert build.native_guid(spec, files) != build.native_guid(spec, changed)


@pytest.mark.parametrize("name", NAMES)
def test_model_vars_header_lists_every_variable(name):
    spec = SPECS[name]
    text = build.model_vars_header(spec, build.ZERO_GUID)
    for vr, var in enumerate(spec.variables):
        assert f"    VR_{build.c_identifier(var.name)} = {vr}," in text
        assert f'/* {vr} */ {{"{var.name}", MC_{var.type.upper()}, ' in text
    from mrcosim.physics import limits
    assert f"#define MC_LIMIT_MAX_SUBSTEPS_PER_STEP {limits.MAX_SUBSTEPS_PER_STEP}LL" in text


# ------------------------------------------------------------------ the C host: no Python in the process

@pytest.mark.parametrize("name,label,params", CASES, ids=CASE_IDS)
def test_c_host_runs_native(c_host, native_fmu_dir, unzipped, tmp_path, road_csv, name, label, params):
    """The C host (its environment without libpython) prints what the same binary gives in this
    process on the host's grid t_k = k*h, bit for bit."""
    path = native_fmu_dir / f"{name}.fmu"
    settings = resolve(params, road_csv)
    rows, outputs = compliance.run_c_host(c_host, path, settings, 0.2, 1e-3, tmp_path)
    assert rows.shape == (201, 1 + len(outputs))
    assert np.all(np.isfinite(rows))
    inst = _instance(unzipped, "native", name, "host")
    try:
        inst.initialize(settings)
        here = [inst.fmu.getReal([inst.vr[o] for o in outputs])]
        for k in range(200):
            inst.fmu.doStep(k * 1e-3, 1e-3)
            here.append(inst.fmu.getReal([inst.vr[o] for o in outputs]))
    finally:
        inst.close()
    assert np.array_equal(rows[:, 1:], np.array(here))


# ------------------------------------------------------------------ FMU state

def _state_run(unzipped, name, params, n_steps=240, at=120, seed=7):
    inst = _instance(unzipped, "native", name, "state")
    inputs, steps = random_inputs(inst.inputs, n_steps, seed)
    inst.initialize(params, inputs[0] if inst.inputs else None)
    first = run_sequence(inst, inputs[:at], steps[:at])
    t_at = float(np.sum(steps[:at]))
    return inst, inputs, steps, first, t_at


@pytest.mark.parametrize("name,label,params", CASES, ids=CASE_IDS)
def test_state_get_set_continues_bit_for_bit(unzipped, road_csv, name, label, params):
    params = resolve(params, road_csv)
    inst, inputs, steps, _, t_at = _state_run(unzipped, name, params)
    try:
        state = inst.fmu.getFMUstate()
        rest = run_sequence(inst, inputs[120:], steps[120:], t_at)
        inst.fmu.setFMUstate(state)
        again = run_sequence(inst, inputs[120:], steps[120:], t_at)
        inst.fmu.freeFMUstate(state)
        assert np.array_equal(rest, again)
    finally:
        inst.close()


@pytest.mark.parametrize("name,label,params", CASES, ids=CASE_IDS)
def test_serialized_state_continues_in_a_fresh_instance(unzipped, road_csv, name, label, params):
    params = resolve(params, road_csv)
    inst, inputs, steps, _, t_at = _state_run(unzipped, name, params)
    fresh = _instance(unzipped, "native", name, "fresh")
    try:
        state = inst.fmu.getFMUstate()
        data = inst.fmu.serializeFMUstate(state)
        inst.fmu.freeFMUstate(state)
        rest = run_sequence(inst, inputs[120:], steps[120:], t_at)
        restored = fresh.fmu.deSerializeFMUstate(data)
        fresh.fmu.setFMUstate(restored)   # a fresh, uninitialized instance: the model is set up from the state
        fresh.fmu.freeFMUstate(restored)
        again = run_sequence(fresh, inputs[120:], steps[120:], t_at)
        assert np.array_equal(rest, again)
    finally:
        inst.close()
        fresh.close()


@pytest.mark.parametrize("damage,words", [
    (lambda b: b"XXXXXXXX" + b[8:], ("no MRCOSIMS header",)),
    (lambda b: b[:40], ("truncated",)),
    (lambda b: b[:48] + b"{0000" + b[53:], ("GUID",)),
    (lambda b: b[:-1], ("says", "bytes")),
], ids=["magic", "truncated", "guid", "size"])
def test_damaged_serialized_state_is_refused(unzipped, damage, words):
    inst = _instance(unzipped, "native", "Vehicle", "damaged")
    try:
        inst.initialize({})
        state = inst.fmu.getFMUstate()
        data = bytes(inst.fmu.serializeFMUstate(state))
        inst.fmu.freeFMUstate(state)
        with pytest.raises(FMICallException) as info:
            inst.fmu.deSerializeFMUstate(damage(data))
        assert info.value.status == ERROR
        said = inst.errors()
        assert len(said) == 1 and "fmi2DeSerializeFMUstate" in said[0] and all(w in said[0] for w in words), said
    finally:
        inst.close()


# ------------------------------------------------------------------ exact outputs before initialization

def _exact_outputs(name):
    return [v.name for v in SPECS[name].variables if v.causality == "output" and v.exact_start]


EXACT = [(name, out) for name in NAMES for out in _exact_outputs(name)]


@pytest.mark.parametrize("name,output", EXACT, ids=[f"{n}-{o}" for n, o in EXACT])
def test_exact_output_settable_before_initialization_only(unzipped, name, output):
    inst = _instance(unzipped, "native", name, "exact")
    try:
        inst.fmu.setupExperiment(startTime=0.0)
        inst.set({output: 0.001})           # instantiated: allowed
        inst.fmu.enterInitializationMode()
        inst.fmu.exitInitializationMode()
        assert inst.errors() == []
        with pytest.raises(FMICallException) as info:
            inst.set({output: 0.002})       # stepComplete: refused
        assert info.value.status == ERROR
        assert "can only be set before fmi2ExitInitializationMode" in inst.errors()[0]
    finally:
        inst.close()


def test_vehicle_starts_from_the_states_set_before_initialization(unzipped):
    inst = _instance(unzipped, "native", "Vehicle", "start")
    try:
        inst.fmu.setupExperiment(startTime=0.0)
        inst.set({"body_displacement": 0.01, "wheel_displacement": -0.002, "body_velocity": 0.1})
        inst.fmu.enterInitializationMode()
        inst.fmu.exitInitializationMode()
        out = dict(zip(inst.outputs, inst.read()))
        assert out["body_displacement"] == 0.01 and out["wheel_displacement"] == -0.002
        assert out["body_velocity"] == 0.1
        assert out["suspension_deflection"] == 0.01 - (-0.002)
    finally:
        inst.close()


# ------------------------------------------------------------------ bad input: the Python flavour's messages

def _core(text: str, start: str, end: str | None = None) -> str:
    """The part of a log message from ``start`` to ``end`` (or the end of the text)."""
    i = text.index(start)
    j = text.index(end, i) if end and end in text[i:] else len(text)
    return text[i:j]


NON_FINITE = [(name, var.name, value) for name in NAMES for var in SPECS[name].by_causality("input")
              for value in (math.nan, -math.inf)]


@pytest.mark.parametrize("name,input_name,value", NON_FINITE,
                         ids=[f"{n}-{i}-{v}" for n, i, v in NON_FINITE])
def test_non_finite_input_refused_as_python_does(unzipped, name, input_name, value):
    said = {}
    for kind in KINDS:
        inst = _instance(unzipped, kind, name, "nan")
        try:
            inst.initialize({})
            inst.fmu.doStep(0.0, 1e-3)
            inst.set({input_name: value})
            with pytest.raises(FMICallException) as info:
                inst.fmu.doStep(1e-3, 1e-3)
            assert info.value.status == ERROR
            texts = [t for t in inst.errors() if f"input '{input_name}'" in t and "step refused" in t]
            assert texts, inst.messages
            said[kind] = _core(texts[0], f"input '{input_name}'", "; step refused")
        finally:
            inst.close()
    assert said["native"] == said["python"]


PREFIX_VARIANT = {"Road": {"iso": "iso8608", "sines": "iso8608_sines"}}   # parameter prefix -> variant reading it


def _reading_variant(spec, key: str) -> str | None:
    """The variant under which parameter key is read (None: every variant reads it)."""
    prefix = key.split(".")[0] if "." in key else None
    prefix = PREFIX_VARIANT.get(spec.name, {}).get(prefix, prefix)
    return prefix if spec.variant_key and prefix in spec.variants else None


def _invalid_cases():
    """(fmu, parameter, bad value, variant) for every parameter: Reals NaN, -1 and 0, Integers -1
    and 0, Strings a word no variant takes; each under the variant that reads it."""
    out = []
    for name in NAMES:
        spec = SPECS[name]
        for var in spec.by_causality("parameter"):
            variant = _reading_variant(spec, var.name)
            if var.type == "Real":
                values = (math.nan, -1.0, 0.0)
            elif var.type == "Integer":
                values = (-1, 0)
            else:
                values = ("no-such-thing%d",)
            out += [(name, var.name, value, variant) for value in values]
    return out


INVALID = _invalid_cases()


def _setup_outcome(unzipped, name: str, params: dict) -> dict:
    """kind -> ("ok",) or ("refused", the refusal's words) for initialization with params."""
    outcome = {}
    for kind in KINDS:
        inst = _instance(unzipped, kind, name, "param")
        try:
            try:
                inst.initialize(params)
                outcome[kind] = ("ok",)
            except FMICallException as exc:
                texts = [t for t in inst.errors() if "invalid parameter: " in t]
                assert exc.status == ERROR and texts, inst.messages
                outcome[kind] = ("refused", _core(texts[0], "invalid parameter: ", "; the instance is now"))
        finally:
            inst.close()
    return outcome


def _with_variant(spec, params: dict, variant: str | None) -> dict:
    return {**params, spec.variant_key: variant} if variant and spec.variant_key not in params else params


@pytest.mark.parametrize("name,param,value,variant", INVALID,
                         ids=[f"{n}-{p}-{v!r}" for n, p, v, _ in INVALID])
def test_parameter_validation_as_python_does(unzipped, name, param, value, variant):
    outcome = _setup_outcome(unzipped, name, _with_variant(SPECS[name], {param: value}, variant))
    assert outcome["native"] == outcome["python"]


# Every bounded parameter of the spec (parameter_limits: key -> the limits bound that is its maximum),
# just above its bound and at the largest FMI Integer: both flavours refuse, in the same words, naming
# the bound. The bound itself passes the bound's check (the setup it allows is not run here: at
# sines.count = ROAD_MAX_POINTS that is 20 million sinusoids, minutes in the Python flavour).
BOUNDED = [(name, key, bound, value) for name in NAMES for key, bound in sorted(SPECS[name].parameter_limits().items())
           for value in (getattr(limits, bound) + 1, limits.INT32_MAX)]


@pytest.mark.parametrize("name,param,bound,value", BOUNDED, ids=[f"{n}-{p}-{v}" for n, p, _, v in BOUNDED])
def test_bounded_parameter_refused_alike_in_both_flavours(unzipped, name, param, bound, value):
    spec = SPECS[name]
    outcome = _setup_outcome(unzipped, name, _with_variant(spec, {param: value}, _reading_variant(spec, param)))
    assert outcome["native"] == outcome["python"]
    assert outcome["native"][0] == "refused" and f"'{param}' = {value} is more than {bound} = " in outcome["native"][1]


def test_every_bounded_parameter_is_an_integer_parameter_with_a_limits_bound():
    assert BOUNDED, "no parameter_limits declared: the bound parity test checks nothing"
    for name in NAMES:
        spec = SPECS[name]
        integers = {v.name for v in spec.by_causality("parameter") if v.type == "Integer"}
        for key, bound in spec.parameter_limits().items():
            assert key in integers and isinstance(getattr(limits, bound), int), (name, key, bound)
            assert f"#define MC_MAX_{build.c_identifier(key)} MC_LIMIT_{bound}" in build.model_vars_header(
                spec, build.ZERO_GUID)
    assert road._bounded(limits.ROAD_MAX_POINTS, "sines.count") == limits.ROAD_MAX_POINTS


def test_wrong_guid_refused(unzipped):
    md, directory = unzipped["native", "Road"]
    from fmpy.fmi2 import FMU2Slave
    fmu = FMU2Slave(guid="{00000000-0000-0000-0000-000000000001}", unzipDirectory=directory,
                    modelIdentifier="Road", instanceName="wrong_guid")
    with pytest.raises(Exception):
        fmu.instantiate()


@pytest.mark.parametrize("kind", KINDS)
def test_do_step_before_initialization_and_bad_reference(unzipped, kind):
    inst = _instance(unzipped, kind, "Vehicle", "seq")
    try:
        with pytest.raises(FMICallException):
            inst.fmu.doStep(0.0, 1e-3)
        assert "illegal call sequence: not allowed in state instantiated" in inst.errors()[0]
        inst.fmu.reset()
        inst.initialize({})
        with pytest.raises(FMICallException):
            inst.fmu.getReal([999])
        assert "value reference 999 is not a variable of Vehicle" in inst.errors()[-1]
    finally:
        inst.close()


@pytest.mark.parametrize("t,h,words", [
    (math.nan, 1e-3, "currentCommunicationPoint must be finite, got nan"),
    (math.inf, 1e-3, "currentCommunicationPoint must be finite, got inf"),
    (0.0, math.inf, "communication step size must be finite and > 0, got inf"),
    (0.0, math.nan, "communication step size must be finite and > 0, got nan"),
    (0.0, -1e-3, "communication step size must be finite and > 0, got -0.001"),
], ids=["t-nan", "t-inf", "h-inf", "h-nan", "h-negative"])
def test_non_finite_time_refused(unzipped, t, h, words):
    inst = _instance(unzipped, "native", "Road", "time")
    try:
        inst.initialize({})
        with pytest.raises(FMICallException) as info:
            inst.fmu.doStep(t, h)
        assert info.value.status == ERROR
        assert words in inst.errors()[0]
    finally:
        inst.close()


def test_last_successful_time(unzipped):
    from ctypes import byref, c_double
    from fmpy.fmi2 import fmi2LastSuccessfulTime
    inst = _instance(unzipped, "native", "Actuator", "status")
    try:
        inst.initialize({})
        inst.fmu.doStep(0.0, 1e-3)
        inst.fmu.doStep(1e-3, 1e-3)
        value = c_double()
        assert inst.fmu.fmi2GetRealStatus(inst.fmu.component, fmi2LastSuccessfulTime, byref(value)) == 0
        assert value.value == 2e-3
    finally:
        inst.close()


def test_percent_in_a_message_is_printed(unzipped):
    inst = _instance(unzipped, "native", "Actuator", "pct")
    try:
        with pytest.raises(FMICallException):
            inst.initialize({"currents": "0 %d 5%"})
        assert any("'0 %d 5%'" in t for t in inst.errors()), inst.messages
    finally:
        inst.close()


# ------------------------------------------------------------------ parity with the Python flavour

def _crosscheck_run(path, name, params):
    exp_dir = build.FMUS_DIR / name
    opts = read_ref_opt_file(str(exp_dir / f"{name}_ref.opt"))
    in_csv = exp_dir / f"{name}_in.csv"
    signals = read_csv(str(in_csv)) if in_csv.is_file() else None
    return simulate_fmu(str(path), start_time=opts["StartTime"], stop_time=opts["StopTime"],
                        output_interval=opts["StepSize"], input=signals,
                        start_values=compliance.with_codes(read_model_description(str(path)), params))


@pytest.mark.parametrize("name,label,params", CASES, ids=CASE_IDS)
def test_parity_on_crosscheck_inputs(fmu_dirs, road_csv, name, label, params):
    params = resolve(params, road_csv)
    native = _crosscheck_run(fmu_dirs["native"] / f"{name}.fmu", name, params)
    python = _crosscheck_run(fmu_dirs["python"] / f"{name}.fmu", name, params)
    errors, problems = crosscheck.compare(native, python)
    assert problems == []
    worst = max(errors.values())
    print(f"PARITY crosscheck {name} {label}: {worst:.3g}")
    assert worst <= PARITY_RTOL, errors


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("name,label,params", CASES, ids=CASE_IDS)
def test_parity_on_random_inputs(unzipped, road_csv, name, label, params, seed):
    params = resolve(params, road_csv)
    results = {}
    for kind in KINDS:
        inst = _instance(unzipped, kind, name, "rand")
        try:
            inputs, steps = random_inputs(inst.inputs, 1500, seed)
            inst.initialize(params, inputs[0] if inst.inputs else None)
            results[kind] = run_sequence(inst, inputs, steps)
        finally:
            inst.close()
    worst = scaled_error(results["native"], results["python"])
    exact = bool(np.array_equal(results["native"], results["python"]))
    print(f"PARITY random {name} {label} seed {seed}: {worst:.3g} (bit-identical: {exact})")
    assert worst <= PARITY_RTOL


# ------------------------------------------------------------------ exact ModelStructure

def _feedthrough(unzipped, name, params, seed):
    """{output: inputs whose change alone (no step) changes it} at a random operating point, after a few steps."""
    inst = _instance(unzipped, "native", name, "deps")
    found = {o: set() for o in inst.outputs}
    try:
        inputs, steps = random_inputs(inst.inputs, 40, seed)
        inst.initialize(params, inputs[0])
        run_sequence(inst, inputs, steps)
        point = np.random.default_rng(1000 + seed)   # an operating point of its own, uniform in the ranges
        base_in = [float(point.uniform(*INPUT_RANGES[n])) for n in inst.inputs]
        inst.fmu.setReal(inst.input_vrs, base_in)
        base = inst.read()
        for j, input_name in enumerate(inst.inputs):
            lo, hi = INPUT_RANGES[input_name]
            for fraction in (0.01, -0.01, 0.3):   # small moves stay in a saturated law's linear range
                moved = list(base_in)
                moved[j] = base_in[j] + fraction * (hi - lo)
                inst.fmu.setReal(inst.input_vrs, moved)
                for out, a, b in zip(inst.outputs, inst.read(), base):
                    if a != b:
                        found[out].add(input_name)
            inst.fmu.setReal(inst.input_vrs, base_in)
    finally:
        inst.close()
    return found


WITH_INPUTS = [n for n in NAMES if SPECS[n].by_causality("input")]


@pytest.mark.parametrize("name", WITH_INPUTS)
def test_output_dependencies_are_exact(unzipped, road_csv, name):
    """The declared Outputs dependencies are exactly the union over the variants (and parameter
    sets) of the inputs each output feeds through from: none missing, none superfluous. The
    modelDescription is one per FMU while the variant is a parameter, so the union is the exact
    FMU-level structure (e.g. the Damper's force depends on current, although not for 'linear')."""
    union = {}
    for case_name, label, params in CASES:
        if case_name != name:
            continue
        for seed in range(12):
            for out, inputs in _feedthrough(unzipped, name, resolve(params, road_csv), seed).items():
                union.setdefault(out, set()).update(inputs)
    declared = {v.name: set(v.depends_on) for v in SPECS[name].by_causality("output")}
    assert union == declared


# ------------------------------------------------------------------ the compliance suite on the native flavour

@pytest.fixture(scope="module")
def native_report(native_fmu_dir, tmp_path_factory):
    return compliance.run_suite([native_fmu_dir / f"{n}.fmu" for n in NAMES],
                                tree=tmp_path_factory.mktemp("cross-check-native"))


SUITE = [(n, c) for n in NAMES for c in compliance.CHECKS]


@pytest.mark.parametrize("name,check", SUITE, ids=[f"{n}-{c}" for n, c in SUITE])
def test_compliance_suite_passes_on_native(native_report, name, check):
    """`mrcosim validate --kind native`: every check passes, with no known limitation left."""
    report = {f.name: f for f in native_report.fmus}[name]
    result = report.check(check)
    assert result.ok and not result.limitation, result.detail
