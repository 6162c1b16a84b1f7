"""FMI 3.0 co-simulation archives of the native FMUs (mrcosim.build_fmi3, native/fmi3/fmi3_cs.c).

- every archive validates with fmpy, declares the FMI 2.0 archive's variables (plus the independent
  variable time) and ships binaries for the four FMI 3.0 platform tuples that export exactly the
  functions of the standard's fmi3Functions.h and no fmi2* symbol;
- PARITY: for every FMU x variant (parameter sets included), driven through fmpy's FMI 3 and FMI 2
  APIs with the same inputs, the FMI 3.0 outputs equal the FMI 2.0 CS outputs bit for bit, on seeded
  random inputs with variable steps and on the cross-check inputs (fmpy.simulate_fmu), and in
  fmusim (both interfaces, same output file);
- the FMI 3.0 layer's FMU state and its serialized form continue bit for bit; its messages name
  FMI 3.0 functions;
- every archive (FMI 2.0 and 3.0, both kinds) ships extra/org.fmi-standard.fmi-ls-ref/ copied from
  fmus/<Name>/.
"""
from __future__ import annotations

import re
import subprocess
import zipfile
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from fmu_harness import SPECS, Instance, Instance3, cases, random_inputs, resolve, run_sequence
from mrcosim import build, build_fmi3, crosscheck
from mrcosim.build_fmi3 import build_versions
from mrcosim.master.cosim import selector_choices
from mrcosim.spec import selector_code
from mrcosim.native.toolchain import binary_info
from test_native_fmus import _crosscheck_run, road_csv  # noqa: F401 (road_csv: a fixture used here)

NAMES = sorted(SPECS)
CASES = cases()
CASE_IDS = [f"{name}-{label}" for name, label, _ in CASES]
TUPLES = tuple(build_fmi3.FMI3_PLATFORMS)
ARCH = {"x86_64-linux": "x86_64", "x86_64-windows": "x86_64", "x86_64-darwin": "x86_64", "aarch64-darwin": "arm64"}
FMUSIM = Path(__file__).resolve().parents[1].parent / "shared" / "hosts" / "fmusim"


def _standard_functions() -> list[str]:
    """Every function of the FMI 3.0 API, read from the standard's header (fmpy's copy)."""
    text = (build._fmi_headers() / "fmi3Functions.h").read_text(encoding="utf-8")
    return sorted(set(re.findall(r"^#define (fmi3\w+)\s+fmi3FullName\(", text, re.MULTILINE)))


@pytest.fixture(scope="module")
def unzipped(native_fmu_dir, native_fmi3_fmu_dir, tmp_path_factory):
    """(version, name) -> (model description, unzipped folder) of the native archives."""
    root = tmp_path_factory.mktemp("unzipped-fmi3")
    out = {}
    for version, folder in (("2", native_fmu_dir), ("3", native_fmi3_fmu_dir)):
        for name in NAMES:
            path = folder / f"{name}.fmu"
            out[version, name] = (read_model_description(str(path)),
                                  extract(str(path), unzipdir=str(root / version / name)))
    return out


def _instance(unzipped, version, name, label="p"):
    md, directory = unzipped[version, name]
    return (Instance if version == "2" else Instance3)(md, directory, label=f"fmi{version}_{label}")


# ------------------------------------------------------------------ the archive

@pytest.mark.parametrize("name", NAMES)
def test_fmi3_fmu_validates(native_fmi3_fmu_dir, name):
    path = native_fmi3_fmu_dir / f"{name}.fmu"
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    assert md.fmiVersion == "3.0"
    assert md.coSimulation is not None and md.modelExchange is not None   # Model Exchange: tests/test_fmi3_me.py
    with zipfile.ZipFile(path) as zf:
        cs = ElementTree.fromstring(zf.read("modelDescription.xml")).find("CoSimulation")
    assert cs.get("canGetAndSetFMUState") == cs.get("canSerializeFMUState") == "true"


@pytest.mark.parametrize("name", NAMES)
def test_fmi3_declares_the_fmi2_variables(unzipped, name):
    fmi2, _ = unzipped["2", name]
    fmi3, _ = unzipped["3", name]
    types = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}

    def row(v, version):
        kind = types[v.type] if version == "2" else v.type
        return (v.name, v.valueReference, kind, v.causality, v.variability, v.initial, v.start, v.unit)

    assert [row(v, "3") for v in fmi3.modelVariables if v.name != "time"] == [row(v, "2") for v in fmi2.modelVariables]
    time, = [v for v in fmi3.modelVariables if v.causality == "independent"]
    assert (time.name, time.type, time.valueReference) == ("time", "Float64", len(fmi2.modelVariables))
    by_vr = {v.valueReference: v.name for v in fmi3.modelVariables}
    deps3 = {u.variable.name: sorted(d.name for d in u.dependencies or []) for u in fmi3.outputs}
    deps2 = {u.variable.name: sorted(d.name for d in u.dependencies or []) for u in fmi2.outputs}
    assert deps3 == deps2 and set(deps3) <= set(by_vr.values())


@pytest.fixture(scope="module")
def all_tuples(tmp_path_factory):
    """name -> unzipped FMI 3.0 archive with binaries for every platform tuple (slow tests)."""
    out = tmp_path_factory.mktemp("fmi3-all-tuples")
    return {p.stem: Path(extract(str(p), unzipdir=str(out / p.stem)))
            for p in build_versions(out / "fmus", kind="native", fmi="3")}


def _check_exports(directory, name, platform):
    info = binary_info(Path(directory) / "binaries" / platform / f"{name}{build_fmi3.SUFFIX[platform]}")
    assert info.exports == []                       # no fmi2* symbol
    assert sorted(info.other_exports) == _standard_functions()
    assert info.architectures == [ARCH[platform]] and not info.universal


EXPORT_CASES = [pytest.param(n, p, id=f"{n}-{p}", marks=() if p == "x86_64-linux" else pytest.mark.slow)
                for n in NAMES for p in TUPLES]


@pytest.mark.parametrize("name,platform", EXPORT_CASES)
def test_fmi3_binaries_export_the_fmi3_api_only(request, unzipped, name, platform):
    directory = unzipped["3", name][1] if platform == "x86_64-linux" else request.getfixturevalue("all_tuples")[name]
    _check_exports(directory, name, platform)


@pytest.mark.parametrize("name", NAMES)
def test_fmi3_sources_name_what_to_compile(unzipped, name):
    _, directory = unzipped["3", name]
    root = ElementTree.parse(Path(directory) / "sources" / "buildDescription.xml").getroot()
    files = [f.get("name") for f in root.iter("SourceFile")]
    assert "fmi3_cs.c" in files and "model.c" in files and "fmi2_cs.c" not in files   # fmi3_cs.c includes it
    assert all((Path(directory) / "sources" / f).is_file() for f in files)
    # the Model Exchange layers: shipped, and each included by its version's co-simulation file, never compiled
    for included, by in (("fmi3_me.c", "fmi3_cs.c"), ("fmi2_me.c", "fmi2_cs.c")):
        assert included not in files and (Path(directory) / "sources" / included).is_file()
        assert f'#include "{included}"' in (Path(directory) / "sources" / by).read_text(encoding="utf-8")


def test_fmi3_rebuild_is_byte_identical(native_fmi3_fmu_dir, tmp_path):
    again = build_versions(tmp_path, ["Actuator"], fmi="3", platforms=("x86_64-linux",))[0]
    assert again.read_bytes() == (native_fmi3_fmu_dir / "Actuator.fmu").read_bytes()


def test_build_cli_fmi3_writes_the_same_file_name(tmp_path, capsys):
    from mrcosim.cli import main
    out = tmp_path / "fmus"
    assert main(["build", "Actuator", "--fmi", "3", "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"{out / 'Actuator.fmu'}: fmpy validate ok"
    with zipfile.ZipFile(out / "Actuator.fmu") as zf:
        binaries = sorted(n.split("/")[1] for n in zf.namelist() if n.startswith("binaries/") and not n.endswith("/"))
    assert binaries == sorted(TUPLES)
    assert read_model_description(str(out / "Actuator.fmu")).fmiVersion == "3.0"
    unzipped = extract(str(out / "Actuator.fmu"), unzipdir=str(tmp_path / "unzipped"))
    for platform in TUPLES:   # every tuple in the default run, for one FMU
        _check_exports(unzipped, "Actuator", platform)


def test_python_flavour_has_no_fmi3(tmp_path):
    with pytest.raises(build.BuildError, match="native kind only"):
        build_versions(tmp_path, ["Actuator"], kind="python", fmi="3")


# ------------------------------------------------------------------ parity with FMI 2.0 CS

@pytest.mark.parametrize("name,label,params", CASES, ids=CASE_IDS)
def test_fmi3_equals_fmi2_on_random_inputs(unzipped, road_csv, name, label, params):
    params = resolve(params, road_csv)
    results = {}
    for version in ("2", "3"):
        inst = _instance(unzipped, version, name, "rand")
        try:
            inputs, steps = random_inputs(inst.inputs, 600, seed=3)
            inst.initialize(params, inputs[0] if inst.inputs else None)
            results[version] = run_sequence(inst, inputs, steps)
        finally:
            inst.close()
    assert results["3"].shape == results["2"].shape
    same = results["3"].tobytes() == results["2"].tobytes()
    print(f"PARITY fmi3-cs random {name} {label}: bit-identical {same}")
    assert same


@pytest.mark.parametrize("name,label,params", CASES, ids=CASE_IDS)
def test_fmi3_equals_fmi2_on_crosscheck_inputs(native_fmu_dir, native_fmi3_fmu_dir, road_csv, name, label, params):
    params = resolve(params, road_csv)
    fmi2 = _crosscheck_run(native_fmu_dir / f"{name}.fmu", name, params)
    fmi3 = _crosscheck_run(native_fmi3_fmu_dir / f"{name}.fmu", name, params)
    assert fmi3.dtype.names == fmi2.dtype.names and len(fmi3) == len(fmi2)
    different = [n for n in fmi2.dtype.names if fmi3[n].tobytes() != fmi2[n].tobytes()]
    assert different == []
    errors, problems = crosscheck.compare(fmi3, fmi2)
    assert problems == [] and max(errors.values()) == 0.0


@pytest.mark.skipif(not FMUSIM.is_file(), reason=f"fmusim not found at {FMUSIM} (../shared/hosts absent)")
@pytest.mark.parametrize("name", NAMES)
def test_fmusim_gives_the_same_file_for_both_versions(native_fmu_dir, native_fmi3_fmu_dir, tmp_path, name):
    exp_dir = build.FMUS_DIR / name
    opts = dict(line.split(",") for line in (exp_dir / f"{name}_ref.opt").read_text().split())
    outputs = {}
    for version, folder in (("2", native_fmu_dir), ("3", native_fmi3_fmu_dir)):
        out = tmp_path / f"fmi{version}.csv"
        cmd = [str(FMUSIM), "--interface-type", "cs", "--start-time", opts["StartTime"], "--stop-time",
               opts["StopTime"], "--output-interval", opts["StepSize"], "--output-file", str(out)]
        if (exp_dir / f"{name}_in.csv").is_file():
            cmd += ["--input-file", str(exp_dir / f"{name}_in.csv")]
        done = subprocess.run([*cmd, str(folder / f"{name}.fmu")], capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        outputs[version] = out.read_bytes()
    assert outputs["3"].count(b"\n") > 100
    assert outputs["3"] == outputs["2"]


# ------------------------------------------------------------------ FMU state and messages

@pytest.mark.parametrize("name", NAMES)
def test_fmi3_serialized_state_continues_in_a_fresh_instance(unzipped, name):
    params = {"variant": "bouc_wen", "lag.time_constant": 0.01} if name == "Damper" else {}
    first = _instance(unzipped, "3", name, "state")
    inputs, steps = random_inputs(first.inputs, 240, seed=5)
    try:
        first.initialize(params, inputs[0] if first.inputs else None)
        t0 = 0.0
        for h in steps[:120]:   # as run_sequence adds them
            t0 += float(h)
        run_sequence(first, inputs[:120], steps[:120])
        state = first.slave.getFMUState()
        blob = first.slave.serializeFMUState(state)
        first.slave.freeFMUState(state)
        expected = run_sequence(first, inputs[120:], steps[120:], t0)
    finally:
        first.close()
    second = _instance(unzipped, "3", name, "state2")
    try:
        second.initialize(params, inputs[0] if second.inputs else None)
        state = second.slave.deserializeFMUState(blob)
        second.slave.setFMUState(state)
        second.slave.freeFMUState(state)
        assert second.slave.getFloat64([second.vr["time"]]) == [t0]
        again = run_sequence(second, inputs[120:], steps[120:], t0)
    finally:
        second.close()
    assert again.tobytes() == expected.tobytes()


def test_fmi3_messages_name_fmi3_functions(unzipped):
    inst = _instance(unzipped, "3", "Damper", "msg")
    try:
        inst.initialize({})
        with pytest.raises(Exception):
            inst.slave.getFloat64([9999])
        inst.slave.reset()   # out of the error state
        inst.initialize({})
        with pytest.raises(Exception):
            inst.slave.setFloat64([inst.vr["time"]], [1.0])
    finally:
        inst.close()
    errors = [text for status, text in inst.messages if status >= 3]
    assert any("fmi3GetFloat64: value reference 9999 is not a variable of Damper" in e for e in errors), errors
    assert any("fmi3SetFloat64: value reference" in e and "'time'" in e for e in errors), errors
    assert not any("fmi2" in e for e in errors), errors


def test_fmi3_refuses_scheduled_execution(unzipped):
    from fmpy.fmi3 import FMU3ScheduledExecution
    md, directory = unzipped["3", "Actuator"]
    model = FMU3ScheduledExecution(guid=md.guid, unzipDirectory=directory,
                                   modelIdentifier=md.coSimulation.modelIdentifier, instanceName="se")
    messages = []
    with pytest.raises(Exception, match="Failed to instantiate"):
        model.instantiate(logMessage=lambda env, status, cat, msg: messages.append(msg.decode()))
    assert any("fmi3InstantiateScheduledExecution: not supported" in m for m in messages), messages


# ------------------------------------------------------------------ reference results (item 5)

@pytest.mark.parametrize("version", ["2", "3"])
@pytest.mark.parametrize("name", NAMES)
def test_archive_ships_its_reference_results(native_fmu_dir, native_fmi3_fmu_dir, name, version):
    folder = native_fmu_dir if version == "2" else native_fmi3_fmu_dir
    with zipfile.ZipFile(folder / f"{name}.fmu") as zf:
        manifest = ElementTree.fromstring(zf.read(f"{build.REF_DIR}/fmi-ls-manifest.xml"))
        related = {r.get("role"): r.get("source") for r in manifest.iter("Related")}
        shipped = {role: zf.read(f"{build.REF_DIR}/{source}") for role, source in related.items()}
    exp_dir = build.FMUS_DIR / name
    assert manifest.get("{http://fmi-standard.org/fmi-ls-manifest}fmi-ls-name") == "org.fmi-standard.fmi-ls-ref"
    assert related["result"] == f"{name}_out.csv"
    assert shipped["result"] == (exp_dir / f"{name}_ref.csv").read_bytes()
    assert shipped["options"] == (exp_dir / f"{name}_ref.opt").read_bytes()
    has_inputs = (exp_dir / f"{name}_in.csv").is_file()
    assert ("input" in shipped) == has_inputs
    if has_inputs:
        assert shipped["input"] == (exp_dir / f"{name}_in.csv").read_bytes()


# ------------------------------------------------------------------ sanitizers (the FMI 3.0 layer's own calls)

CHECK_HOST = build_fmi3.FMI3_DIR / "fmi3_check_host.c"
SANITIZE = ("-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O1", "-g", "-fno-omit-frame-pointer",
            "-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-ffp-contract=off")
SANITIZER_ENV = {"ASAN_OPTIONS": "detect_leaks=1:halt_on_error=1",
                 "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1"}
# The Damper's variants in the default run (its layer calls are every FMU's); the rest slow-marked.
VARIANT_CASES = [pytest.param(n, label, p, id=f"{n}-{label}", marks=() if n == "Damper" else pytest.mark.slow)
                 for n, label, p in CASES if not label.startswith("set:")]


@pytest.fixture(scope="module")
def sanitized_hosts(unzipped, tmp_path_factory):
    """name -> fmi3_check_host.c and the FMU's FMI 3.0 sources in one executable under ASan/UBSan
    (compiled on first use: the default run compiles the Damper's only; tests/test_fmi3_me.py uses it
    with its own ``unzipped``)."""
    import shutil
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.fail("no C compiler (gcc) for the sanitizer runs")
    built = {}

    def host(name: str) -> Path:
        if name not in built:
            _, directory = unzipped["3", name]
            sources = Path(directory) / "sources"
            description = ElementTree.parse(sources / "buildDescription.xml").getroot()
            files = [f.get("name") for f in description.iter("SourceFile")]
            exe = tmp_path_factory.mktemp(f"asan-{name}") / "check"
            done = subprocess.run([cc, *SANITIZE, f"-I{sources}", "-o", str(exe), str(CHECK_HOST),
                                   *(str(sources / f) for f in files), "-lm"], capture_output=True, text=True)
            assert done.returncode == 0, done.stderr
            built[name] = exe
        return built[name]
    return host


def check_host_args(md, name: str, params: dict) -> list[str]:
    """fmi3_check_host's arguments after the mode: the token, the parameters (a selector as its Int32
    code), the FMU's nominal inputs and every output."""
    from mrcosim.spec import NOMINAL_INPUTS
    by_name = {v.name: v for v in md.modelVariables}
    kind = {"Float64": "r", "Int32": "i", "String": "s"}
    choices = selector_choices(md)
    values = {k: selector_code(k, choices[k], v) if k in choices and isinstance(v, str) else v
              for k, v in params.items()}
    return [md.guid,
            *(f"p:{by_name[k].valueReference}:{kind[by_name[k].type]}:{v}" for k, v in values.items()),
            *(f"i:{by_name[k].valueReference}:{v!r}" for k, v in NOMINAL_INPUTS.get(name, {}).items()),
            *(f"o:{v.valueReference}" for v in md.modelVariables if v.causality == "output")]


@pytest.mark.parametrize("name,label,params", VARIANT_CASES)
def test_fmi3_layer_under_sanitizers(sanitized_hosts, unzipped, road_csv, name, label, params):
    import os
    md, _ = unzipped["3", name]
    args = check_host_args(md, name, resolve(params, road_csv))
    done = subprocess.run([str(sanitized_hosts(name)), *args], capture_output=True, text=True, timeout=120,
                          env={**os.environ, **SANITIZER_ENV})
    findings = [w for w in ("AddressSanitizer", "LeakSanitizer", "runtime error:") if w in done.stderr]
    assert done.returncode == 0 and findings == [], done.stderr[-3000:]
    assert "[3 logStatusError]" in done.stderr   # the refusals were logged, through logMessage
