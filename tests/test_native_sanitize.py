"""Every native FMU and variant under AddressSanitizer, LeakSanitizer and UBSan: no error, no leak.

Each FMU's ``sources/`` (taken from the built archive: the FMI layer, model.c, the physics, the
generated model_vars.h) is compiled with ``gcc -fsanitize=address,undefined`` into ONE executable
together with ``native/fmu_script_host.c`` (``-DFMU_HOST_STATIC``: no dlopen, so the sanitizers see
every frame). The host runs FMI call sequences given on its command line and checks each call's
status (accepted, or refused with fmi2Error); ASAN_OPTIONS=detect_leaks=1 and
UBSAN_OPTIONS=halt_on_error=1 make any finding a non-zero exit. The host also counts the blocks
the FMU holds from allocateMemory: none may remain after the last fmi2FreeInstance.

Sequences, every FMU and variant: a normal run with debug logging on (parameters, inputs changed
between steps, FMU state get/set, serialize/deserialize, damaged serialized states refused,
getters of every parameter, terminate, reset, a second run), a non-finite value (NaN, +inf) on
each input (the step is refused and the instance stays in the error state until fmi2Reset),
value-reference and type errors, fmi2FreeInstance without fmi2Terminate. Per FMU: a wrong GUID,
calls before initialization, and invalid parameters at fmi2ExitInitializationMode (for the Road
also missing and malformed CSV files: not a number, decreasing distance, empty, header only, a
line longer than CSV_MAX_LINE, invalid UTF-8).

FMU states nobody can forge (issue 16.4), per FMU: crafted states (every inconsistent field, with
a correct checksum), random bit flips (raw, and with the checksum made right: refused or harmless),
truncation and padding, then the genuine state still restores; and for every ordered pair of FMU
types, in one process (each FMU a sanitized shared library, dlopen), one's in-memory and serialized
state given to the other: refused with fmi2Error and a message, never read as its own.
"""
from __future__ import annotations

import math
import os
import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description

from mrcosim.build import INCLUDED_ONLY, all_specs
from mrcosim.exchange import compliance
from mrcosim.native import toolchain
from mrcosim.physics import limits
from mrcosim.spec import NOMINAL_INPUTS

SCRIPT_HOST = Path(toolchain.__file__).parent / "fmu_script_host.c"
SPECS = all_specs()
FMU_NAMES = sorted(SPECS)
H = 1e-3
SANITIZE_FLAGS = ("-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O1", "-g", "-fno-omit-frame-pointer",
                  "-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-ffp-contract=off")
SANITIZER_ENV = {"ASAN_OPTIONS": "detect_leaks=1:halt_on_error=1:abort_on_error=0:detect_stack_use_after_return=1",
                 "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1",
                 "LSAN_OPTIONS": "report_objects=1"}
SANITIZER_WORDS = ("AddressSanitizer", "LeakSanitizer", "runtime error:", "UndefinedBehaviorSanitizer")

# Variants: (id, parameter values). "{csv}" is replaced by a valid road CSV file.
VARIANTS = {
    "Road": [("iso8608", {"roughness_class": "D", "seed": 3}),
             ("iso8608_sines", {"profile": "iso8608_sines", "sines.count": 25}),
             ("bump", {"profile": "bump", "bump.position": 0.05, "speed": 10.0}),
             ("sine", {"profile": "sine"}),
             ("csv", {"profile": "csv", "csv.file": "{csv}"})],
    "Vehicle": [("default", {"body_displacement": 0.001})],   # an exact output set before initialization
    "Damper": [("tanh", {}), ("tanh-lag", {"lag.time_constant": 0.004}), ("bouc_wen", {"variant": "bouc_wen"}),
               ("bingham", {"variant": "bingham"}), ("linear", {"variant": "linear"})],
    "Controller": [(law, {"variant": law}) for law in SPECS["Controller"].variants],
    "Actuator": [("default", {"cycles_per_level": 1})],
}
INPUTS = {   # two sets of finite inputs, alternated between steps: the nominal one (mrcosim.spec) and another
    "Vehicle": (NOMINAL_INPUTS["Vehicle"],
                {"road_height": -0.004, "road_velocity": -0.3, "damper_force": -250.0,
                 "damper_force_velocity_gradient": 900.0}),
    "Damper": (NOMINAL_INPUTS["Damper"],
               {"suspension_deflection": -0.003, "suspension_velocity": -0.2, "current": 0.7}),  # 0.7 A: clamped
    "Controller": (NOMINAL_INPUTS["Controller"],
                   {"body_acceleration": -1.5, "body_velocity": -0.2, "wheel_velocity": 0.3,
                    "suspension_deflection": -0.002, "suspension_velocity": -0.4}),
}
CSV_OK = "distance,height\n0,0\n0.5,0.002\n1.0,-0.001\n2.5,0.004\n"
BAD_CSV = {   # file name -> content
    "not_a_number.csv": "distance,height\n0,0\n1.0,abc\n",
    "decreasing.csv": "distance,height\n0,0\n1.0,0.01\n0.5,0.0\n",
    "empty.csv": "",
    "header_only.csv": "distance,height\n",
    "no_height.csv": "distance,depth\n0,0\n1,1\n",
    "long_line.csv": "distance,height\n0,0\n1," + "1" * (limits.CSV_MAX_LINE + 10) + "\n",
    "not_utf8.csv": b"distance,height\n0,0\n1,\xff\xfe\n",
}
# FMU -> (id, parameter values, words the refusal message must contain)
INVALID = {
    "Road": [("roughness_class", {"roughness_class": 9}, ("parameter 'roughness_class' = 9",)),   # codes 1..8
             ("profile", {"profile": 0}, ("parameter 'profile' = 0",)),
             ("csv-missing", {"profile": "csv", "csv.file": "{dir}/missing.csv"}, ("missing.csv",)),
             *[(f"csv-{Path(n).stem}", {"profile": "csv", "csv.file": "{dir}/" + n}, (n,)) for n in BAD_CSV]],
    "Vehicle": [("ms", {"ms": -1.0}, ("'ms'", "-1.0"))],
    "Damper": [("variant", {"variant": 5}, ("parameter 'variant' = 5",)),
               ("linear.c", {"variant": "linear", "linear.c": -1.0}, ("'linear.c'", "-1.0"))],
    "Controller": [("variant", {"variant": 10}, ("parameter 'variant' = 10",))],
    "Actuator": [("currents", {"currents": "0 x"}, ("'currents'", "'0 x'")),
                 ("amplitude", {"amplitude": -1.0}, ("'amplitude'", "-1.0"))],
}
VARIANT_CASES = [(name, vid) for name in FMU_NAMES for vid, _ in VARIANTS[name]]
VARIANT_IDS = [f"{n}-{v}" for n, v in VARIANT_CASES]
INPUT_CASES = [(name, vid) for name, vid in VARIANT_CASES if name in INPUTS]
INVALID_CASES = [(name, iid) for name in FMU_NAMES for iid, _, _ in INVALID[name]]


def test_tables_cover_every_fmu_and_variant():
    assert sorted(VARIANTS) == sorted(INVALID) == FMU_NAMES
    assert sorted(INPUTS) == sorted(n for n in SPECS if SPECS[n].by_causality("input"))
    for name, spec in SPECS.items():
        if spec.variant_key:
            default = spec.defaults()[spec.variant_key]
            used = {values.get(spec.variant_key, default) for _, values in VARIANTS[name]}
            assert used == set(spec.variants), name


# ------------------------------------------------------------------ sanitizers work on this machine

CANARY = r"""
#include <limits.h>
#include <stdlib.h>
#include <string.h>
int main(int argc, char **argv) {
    if (strcmp(argv[1], "leak") == 0) { char *p = malloc(77); p[0] = 1; p = NULL; return 0; }
    if (strcmp(argv[1], "overflow") == 0) { int x = INT_MAX - 1 + argc; return x + 1 > 0; }
    if (strcmp(argv[1], "heap") == 0) { char *p = malloc(4); int v = p[argc + 3]; free(p); return v; }
    return 0;
}
"""


@pytest.fixture(scope="module")
def gcc(tmp_path_factory) -> str:
    found = shutil.which("gcc")
    if found is None:
        pytest.fail("gcc is needed: the sanitizer tests compile with gcc -fsanitize=address,undefined")
    probe = tmp_path_factory.mktemp("sanitizer-probe")
    (probe / "probe.c").write_text("int main(void) { return 0; }\n", encoding="utf-8")
    done = subprocess.run([found, "-fsanitize=address,undefined", "-o", str(probe / "probe"), str(probe / "probe.c")],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.fail("gcc cannot link -fsanitize=address,undefined here (install libasan and libubsan): "
                    + (done.stderr.strip().splitlines() or ["?"])[-1])
    return found


@pytest.mark.parametrize("fault,words", [("leak", "LeakSanitizer"), ("overflow", "runtime error"),
                                         ("heap", "heap-buffer-overflow")])
def test_the_sanitizers_catch_a_planted_fault_here(gcc, tmp_path, fault, words):
    # LeakSanitizer needs to stop the process's threads (ptrace-like); some containers forbid it
    (tmp_path / "canary.c").write_text(CANARY, encoding="utf-8")
    exe = tmp_path / "canary"
    flags = [f for f in SANITIZE_FLAGS if f not in ("-Werror", "-O1")] + ["-O0"]
    subprocess.run([gcc, *flags, "-o", str(exe), str(tmp_path / "canary.c")], check=True, capture_output=True)
    done = subprocess.run([str(exe), fault], capture_output=True, text=True, env={**os.environ, **SANITIZER_ENV},
                          timeout=60)
    assert done.returncode != 0 and words in done.stderr, done.stderr[-2000:]
    clean = subprocess.run([str(exe), "none"], capture_output=True, text=True, env={**os.environ, **SANITIZER_ENV})
    assert clean.returncode == 0, clean.stderr


# ------------------------------------------------------------------ the sanitized hosts

class Hosts(dict):
    """FMU name -> (sanitized executable, model description), compiled on first use."""

    def __init__(self, fmu_dir: Path, root: Path, gcc: str):
        super().__init__()
        self.fmu_dir, self.root, self.gcc = fmu_dir, root, gcc

    def __missing__(self, name: str):
        folder = self.root / name
        with zipfile.ZipFile(self.fmu_dir / f"{name}.fmu") as zf:
            sources = [n for n in zf.namelist() if n.startswith("sources/") and not n.endswith("/")]
            assert sources, f"{name}.fmu has no sources/"
            for item in sources + ["modelDescription.xml"]:
                target = folder / item
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(zf.read(item))
        src = folder / "sources"
        exe = folder / f"{name}_sanitized"
        cmd = [self.gcc, *SANITIZE_FLAGS, "-DFMU_HOST_STATIC", f"-I{src}", "-o", str(exe),
               *sorted(str(p) for p in src.glob("*.c") if p.name not in INCLUDED_ONLY), str(SCRIPT_HOST), "-lm"]
        done = subprocess.run(cmd, capture_output=True, text=True)
        assert done.returncode == 0, f"sanitized build of {name} failed:\n{done.stderr[-3000:]}"
        self[name] = (exe, read_model_description(str(folder / "modelDescription.xml")), folder)
        return self[name]


@pytest.fixture(scope="module")
def hosts(native_fmu_dir, tmp_path_factory, gcc) -> Hosts:
    return Hosts(native_fmu_dir, tmp_path_factory.mktemp("sanitized"), gcc)


@pytest.fixture(scope="module")
def csv_dir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("road-csv")
    (folder / "ok.csv").write_text(CSV_OK, encoding="utf-8")
    for name, content in BAD_CSV.items():
        (folder / name).write_bytes(content if isinstance(content, bytes) else content.encode("utf-8"))
    return folder


class Script:
    """Commands for fmu_script_host built from the model description (see its file comment)."""

    def __init__(self, md, csv_dir: Path):
        self.md, self.csv_dir = md, csv_dir
        self.var = {v.name: v for v in md.modelVariables}
        self.outputs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
        self.commands: list[str] = []

    def value(self, name: str, value) -> str:
        var = self.var[name]
        if isinstance(value, str):
            value = value.replace("{csv}", str(self.csv_dir / "ok.csv")).replace("{dir}", str(self.csv_dir))
        kind = {"Real": "r", "Integer": "i", "Boolean": "b", "String": "s", "Enumeration": "i"}[var.type]
        text = repr(float(value)) if var.type == "Real" else str(int(value)) if var.type != "String" else value
        return f"{kind}:{var.valueReference}={text}"

    def add(self, *commands: str) -> "Script":
        self.commands += commands
        return self

    def set(self, values: dict) -> "Script":
        return self.add(*(self.value(k, v) for k, v in compliance.with_codes(self.md, values).items()))

    def initialized(self, parameters: dict, inputs: dict | None = None) -> "Script":
        return self.add("inst", "setup=0").set(parameters).add("enter").set(inputs or {}).add("exit")

    def watch(self) -> "Script":
        return self.add(*(f"o:{v.valueReference}" for v in self.outputs))


def _run(exe: Path, md, commands: list[str]) -> tuple[list[list[str]], str]:
    done = subprocess.run([str(exe), md.guid, "file:///nonexistent/resources", *commands], capture_output=True,
                          text=True, env={**os.environ, **SANITIZER_ENV}, timeout=300)
    failed = [line for line in done.stderr.splitlines() if line.startswith("command ")]
    assert not failed, failed   # a call whose status was not the expected one (named by its position)
    found = [w for w in SANITIZER_WORDS if w in done.stderr]
    assert not found, f"sanitizer findings {found}:\n{done.stderr[-4000:]}"
    assert done.returncode == 0, f"exit {done.returncode}:\n{done.stderr[-3000:]}"
    assert "allocateMemory blocks not freed: 0" in done.stderr
    rows = [line.split(",") for line in done.stdout.splitlines() if not line.startswith("g")]
    return rows, done.stderr


GETTER = {"Real": "r", "Integer": "i", "Boolean": "b", "String": "s"}


def _parameters(md) -> list:
    return [v for v in md.modelVariables if v.causality == "parameter"]


def _variant(name: str, vid: str) -> dict:
    return dict(VARIANTS[name])[vid]


@pytest.mark.parametrize("name,vid", VARIANT_CASES, ids=VARIANT_IDS)
def test_normal_run_with_state_serialization_and_reset(hosts, csv_dir, name, vid):
    exe, md, _ = hosts[name]
    params = _variant(name, vid)
    first, second = INPUTS.get(name, ({}, {}))
    s = Script(md, csv_dir).add("inst", "log=1", "setup=0").set(params).add("enter").set(first).add("exit")
    s.watch().add("row", "steps=10,0.001").set(second).add("steps=10,0.001").set(first)
    s.add("sget", "steps=5,0.001", "sset", "steps=5,0.001", "ser", "deser", "sset", "steps=5,0.001", "sfree")
    s.add(*(f"g{GETTER[v.type]}:{v.valueReference}" for v in _parameters(md)))
    s.add("term", "reset", "setup=0").set(params).add("enter").set(first).add("exit", "steps=3,0.001")
    # damaged serialized states are refused (the instance is then in the error state)
    s.add("sget", "ser", "sfree", "trunc=1", "deser!", "free")
    s.initialized(params, first).add("sget", "ser", "sfree", "flip=0", "deser!", "free")
    s.initialized(params, first).add("sget", "ser", "sfree", "trunc=100000", "deser!", "free")
    rows, _ = _run(exe, md, s.commands)
    assert len(rows) == 1 + 10 + 10 + 5 + 5 + 5 + 3
    values = [[float(x) for x in r] for r in rows]
    assert all(math.isfinite(x) for r in values for x in r)
    after_get, after_set, after_deser = rows[21:26], rows[26:31], rows[31:36]
    assert after_set == after_get        # a restored state continues bit for bit
    assert after_deser == after_get      # and a deserialized one too
    assert rows[36:39] == rows[1:4]      # after fmi2Reset: the first run again


@pytest.mark.parametrize("name,vid", VARIANT_CASES, ids=VARIANT_IDS)
def test_model_exchange_run_with_events_state_and_refusals(hosts, csv_dir, name, vid):
    """Model Exchange (fmi2_me.c) under the sanitizers: explicit Euler through the time events (the
    Controller's samples, the Road's corners, the Actuator's levels), inputs changed, FMU state
    get/set/serialize in continuous-time mode, then refused calls (states in event mode, derivatives
    before the model is set up, a co-simulation step) each followed by fmi2Reset."""
    exe, md, _ = hosts[name]
    params = _variant(name, vid)
    first, second = INPUTS.get(name, ({}, {}))
    nx = f"nx={len(md.derivatives)}"
    s = Script(md, csv_dir).add("instme", "log=1", "setup=0").set(params).add("enter").set(first).add("exit")
    s.add("newds", "cont", nx, "nominals", "states", "ders", "inds").watch()
    s.add("row", "euler=40,0.0003").set(second).add("euler=40,0.0003").set(first)
    s.add("sget", "euler=5,0.0003", "sset", "euler=5,0.0003", "ser", "deser", "sset", "euler=5,0.0003", "sfree")
    s.add("event", "newds", "cont", "euler=3,0.0003", "term", "free")
    s.add("instme", "setup=0").set(params).add("enter", nx, "ders!", "reset", "setup=0").set(params)
    s.add("enter").set(first).add("exit", "cont!", "reset", "setup=0").set(params).add("enter").set(first)
    s.add("exit", "newds", "cont", "newds!", "reset", "free", "inst", "setup=0").set(params).add("enter").set(first)
    s.add("exit", "time=0.1!", "free")
    rows, _ = _run(exe, md, s.commands)
    assert len(rows) == 1 + 40 + 40 + 5 + 5 + 5 + 3
    values = [[float(x) for x in r] for r in rows]
    assert all(math.isfinite(x) for r in values for x in r)
    after_get, after_set, after_deser = rows[81:86], rows[86:91], rows[91:96]
    assert after_set == after_get        # a restored state continues bit for bit
    assert after_deser == after_get


INPUT_VALUE_CASES = [(n, v, x) for n, v in INPUT_CASES for x in ("nan", "inf", "-inf")]


@pytest.mark.parametrize("name,vid,value", INPUT_VALUE_CASES, ids=[f"{n}-{v}-{x}" for n, v, x in INPUT_VALUE_CASES])
def test_non_finite_input_on_every_input(hosts, csv_dir, name, vid, value):
    exe, md, _ = hosts[name]
    params = _variant(name, vid)
    first, _ = INPUTS[name]
    s = Script(md, csv_dir).watch()
    inputs = [v for v in md.modelVariables if v.causality == "input"]
    for var in inputs:
        s.initialized(params, first).add("steps=2,0.001", f"r:{var.valueReference}={value}",
                                         "steps=1,0.001!", "steps=1,0.001!", "row", "reset", "setup=0")
        s.set(params).add("enter").set(first).add("exit", "steps=1,0.001", "free")
    rows, log = _run(exe, md, s.commands)
    assert len(rows) == 4 * len(inputs)
    for k, var in enumerate(inputs):
        before, held, again = rows[4 * k + 1], rows[4 * k + 2], rows[4 * k + 3]
        assert held == before                     # the refused step changed nothing
        assert again == rows[4 * k]               # after fmi2Reset the first step again
        assert f"'{var.name}'" in log


@pytest.mark.parametrize("name,vid", VARIANT_CASES, ids=VARIANT_IDS)
def test_value_reference_and_type_errors(hosts, csv_dir, name, vid):
    exe, md, _ = hosts[name]
    params = _variant(name, vid)
    bad = max(v.valueReference for v in md.modelVariables) + 1
    real = next(v for v in md.modelVariables if v.type == "Real")
    non_real = next((v for v in md.modelVariables if v.type != "Real"), None)
    calls = [f"gr:{bad}", f"r:{bad}=1", f"i:{bad}=1", f"b:{bad}=1", f"s:{bad}=x", f"gs:{bad}", "gr:4294967295",
             f"gs:{real.valueReference}", f"s:{real.valueReference}=1", f"gi:{real.valueReference}"]
    if non_real is not None:
        calls += [f"gr:{non_real.valueReference}", f"r:{non_real.valueReference}=1"]
    s = Script(md, csv_dir)
    for call in calls:
        s.initialized(params, INPUTS.get(name, ({},))[0]).add(call + "!", "reset", "free")
    _, log = _run(exe, md, s.commands)
    assert f"value reference {bad}" in log


@pytest.mark.parametrize("name,vid", VARIANT_CASES, ids=VARIANT_IDS)
def test_free_without_terminate_in_every_state(hosts, csv_dir, name, vid):
    exe, md, _ = hosts[name]
    params = _variant(name, vid)
    s = Script(md, csv_dir).add("inst", "free", "inst", "setup=0").set(params).add("free")
    s.add("inst", "setup=0").set(params).add("enter", "free")
    s.initialized(params, INPUTS.get(name, ({},))[0]).add("steps=4,0.001", "free")
    s.initialized(params, INPUTS.get(name, ({},))[0]).add("sget", "steps=2,0.001", "sfree", "term", "free")
    _run(exe, md, s.commands)


@pytest.mark.parametrize("name", FMU_NAMES)
def test_wrong_guid_and_calls_before_initialization(hosts, csv_dir, name):
    exe, md, _ = hosts[name]
    s = Script(md, csv_dir).add("inst={00000000-0000-0000-0000-0000000000ff}!", "inst=!")
    s.add("inst", "steps=1,0.001!", "reset", "free")
    s.add("inst", "setup=0", "enter", "steps=1,0.001!", "reset", "free")
    s.add("inst", "exit!", "reset", "free")
    s.add("inst", "term!", "free")
    s.add("inst", "setup=0", "enter", "exit", "enter!", "reset", "free")
    s.add("inst", "setup=0", "enter", "exit", "steps=1,0!", "reset", "setup=0", "enter", "exit",
          "steps=1,-0.001!", "reset", "setup=0", "enter", "exit", "steps=1,inf!", "free")
    _, log = _run(exe, md, s.commands)
    assert "{00000000-0000-0000-0000-0000000000ff}" in log


@pytest.mark.parametrize("name,iid", INVALID_CASES, ids=[f"{n}-{i}" for n, i in INVALID_CASES])
def test_invalid_parameter_is_refused_at_exit_initialization(hosts, csv_dir, name, iid):
    exe, md, _ = hosts[name]
    _, values, words = next(c for c in INVALID[name] if c[0] == iid)
    first = INPUTS.get(name, ({},))[0]
    s = Script(md, csv_dir).add("inst", "setup=0").set(values).add("enter").set(first).add("exit!", "reset")
    s.add("setup=0", "enter").set(first).add("exit", "steps=2,0.001", "term", "free")
    s.add("inst", "setup=0").set(values).add("enter", "exit!", "free")   # freed in the error state
    _, log = _run(exe, md, s.commands)
    refusals = [line for line in log.splitlines() if line.startswith("[host|3|") and all(w in line for w in words)]
    assert refusals, log[-3000:]


# ------------------------------------------------------------------ FMU states nobody can forge (issue 16.4)
#
# The state format of native/fmi2/state.h, read here only to craft states: the header's offsets, the
# body's layer fields, then the values in value-reference order and the model's bytes.

ST_INSTANTIATED, ST_INIT, ST_STEP, ST_TERMINATED, ST_ERROR, ST_FATAL = 1, 2, 4, 8, 16, 32
AT_VERSION, AT_HEADER_SIZE, AT_ID, AT_GUID, AT_TOTAL, AT_SUM, HEADER = 8, 12, 16, 48, 88, 96, 104
AT_NVARS, AT_CODE, AT_SET_UP, AT_STALE, AT_TIME, AT_LAST, AT_VALUES = 104, 108, 112, 116, 120, 128, 136


def _fnv1a(data: bytes, h: int = 0xCBF29CE484222325) -> int:
    for byte in data:
        h = ((h ^ byte) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def _sealed(state: bytes | bytearray) -> bytes:
    """state with its total size and checksum made right again (a forger's state)."""
    b = bytearray(state)
    b[AT_TOTAL:AT_TOTAL + 8] = len(b).to_bytes(8, "little")
    b[AT_SUM:AT_SUM + 8] = _fnv1a(bytes(b[:AT_SUM]) + bytes(b[HEADER:])).to_bytes(8, "little")
    return bytes(b)


def _with(state: bytes, at: int, fmt: str, value) -> bytes:
    import struct
    b = bytearray(state)
    struct.pack_into("<" + fmt, b, at, value)
    return bytes(b)


def _value_offsets(md, state: bytes) -> dict[str, tuple[int, str]]:
    """variable name -> (offset of its value, type); then "<model>" -> offset of the model's size."""
    at, found = AT_VALUES, {}
    for var in sorted(md.modelVariables, key=lambda v: v.valueReference):
        found[var.name] = (at, var.type)
        at += 8 if var.type == "Real" else 4 + int.from_bytes(state[at:at + 4], "little") if var.type == "String" else 4
    found["<model>"] = (at, "model")
    return found


def _crafted(md, fresh: bytes, run: bytes, other_name: str) -> dict[str, bytes]:
    """Sealed states this FMU never wrote, each inconsistent in one way. fresh: a state taken right after
    fmi2SetupExperiment (model not set up); run: one taken after steps (model set up)."""
    nan, inf = float("nan"), float("inf")
    cases = {f"code-{code}": _sealed(_with(fresh, AT_CODE, "i", code))
             for code in (0, 3, ST_FATAL, -1, 1 << 20)}
    cases.update({
        "stepComplete-model-not-set-up": _sealed(_with(fresh, AT_CODE, "i", ST_STEP)),
        "terminated-model-not-set-up": _sealed(_with(fresh, AT_CODE, "i", ST_TERMINATED)),
        "instantiated-model-set-up": _sealed(_with(run, AT_CODE, "i", ST_INSTANTIATED)),
        "set_up-0-with-model-bytes": _sealed(_with(run, AT_SET_UP, "i", 0)),
        "set_up-2": _sealed(_with(run, AT_SET_UP, "i", 2)),
        "outputs_stale-7": _sealed(_with(run, AT_STALE, "i", 7)),
        "time-nan": _sealed(_with(run, AT_TIME, "d", nan)),
        "last-time-inf": _sealed(_with(run, AT_LAST, "d", inf)),
        "n-variables+1": _sealed(_with(run, AT_NVARS, "I", len(md.modelVariables) + 1)),
        "version-1": _sealed(_with(run, AT_VERSION, "I", 1)),
        "version-3": _sealed(_with(run, AT_VERSION, "I", 3)),
        "header-size": _sealed(_with(run, AT_HEADER_SIZE, "I", HEADER + 8)),
        "identifier": _sealed(run[:AT_ID] + other_name.encode().ljust(32, b"\0") + run[AT_ID + 32:]),
        "guid": _sealed(run[:AT_GUID + 1] + bytes([run[AT_GUID + 1] ^ 1]) + run[AT_GUID + 2:]),
        "magic": _sealed(b"MRCOSIMX" + run[8:]),
        "padded": _sealed(run + b"\0"),
        "total-size-lies": _with(run, AT_TOTAL, "Q", len(run) - 1)[:-1],
    })
    offsets = _value_offsets(md, run)
    model_at = offsets["<model>"][0]
    model_size = int.from_bytes(run[model_at:model_at + 8], "little")
    cases["model-size+1"] = _sealed(_with(run, model_at, "Q", model_size + 1))
    strings = [(name, at) for name, (at, kind) in offsets.items() if kind == "String"]
    if strings:
        name, at = strings[0]
        cases["string-length-huge"] = _sealed(_with(run, at, "I", 0xFFFFFFF0))
        text = run[at + 4:at + 4 + int.from_bytes(run[at:at + 4], "little")]
        body = lambda t: _sealed(run[:at] + len(t).to_bytes(4, "little") + t + run[at + 4 + len(text):])  # noqa: E731
        cases["string-with-nul"] = body(b"a\0b")
        cases["string-not-utf8"] = body(b"\xff\xfe")
    return cases


def _crafted_model_parts(md, run: bytes) -> dict[str, bytes]:
    """Sealed states whose format is right but whose model bytes are not the model's: the model
    refuses them when the state is set (only it knows its layout)."""
    model_at = _value_offsets(md, run)["<model>"][0]
    model_size = int.from_bytes(run[model_at:model_at + 8], "little")
    if not model_size:
        return {}
    return {"model-bytes-1": _sealed(_with(run, model_at, "Q", model_size - 1)[:-1]),
            "model-bytes+8": _sealed(_with(run, model_at, "Q", model_size + 8) + bytes(8))}


def _saved_states(exe, md, csv_dir: Path, folder: Path, name: str) -> tuple[bytes, bytes]:
    """(fresh, run): serialized states of name's first variant, as the FMU writes them."""
    params = dict(VARIANTS[name][0][1])
    first = INPUTS.get(name, ({},))[0]
    fresh, run = folder / f"{name}-fresh.state", folder / f"{name}-run.state"
    s = Script(md, csv_dir).add("inst", "setup=0", "sget", "ser", f"save={fresh}", "sfree", "free")
    s.initialized(params, first).add("steps=5,0.001", "sget", "ser", f"save={run}", "sfree", "free")
    _run(exe, md, s.commands)
    return fresh.read_bytes(), run.read_bytes()


STATE_RANDOM_CASES = 48   # per FMU and kind: seeded, so a failure names a reproducible case


@pytest.mark.parametrize("name", FMU_NAMES)
def test_damaged_and_crafted_serialized_states_are_refused(hosts, csv_dir, tmp_path, name):
    import random
    exe, md, _ = hosts[name]
    fresh, run = _saved_states(exe, md, csv_dir, tmp_path, name)
    rng = random.Random(f"state-{name}")
    other = next(n for n in FMU_NAMES if n != name)
    refused = {f"crafted-{k}": v for k, v in _crafted(md, fresh, run, other).items()}
    for bit in sorted(rng.sample(range(8 * len(run)), STATE_RANDOM_CASES)):
        flipped = bytearray(run)
        flipped[bit // 8] ^= 1 << (bit % 8)
        refused[f"flip-bit-{bit}"] = bytes(flipped)
    for n in sorted({0, 1, 7, 8, 9, HEADER - 1, HEADER, HEADER + 1, AT_VALUES, len(run) // 2, len(run) - 9,
                     len(run) - 8, len(run) - 1}):
        refused[f"truncated-to-{n}"] = run[:n]
    # sealed flips in the body pass the checksum: refused, or accepted and then harmless
    either = {}
    for bit in sorted(rng.sample(range(8 * HEADER, 8 * len(run)), STATE_RANDOM_CASES)):
        flipped = bytearray(run)
        flipped[bit // 8] ^= 1 << (bit % 8)
        either[f"sealed-flip-bit-{bit}"] = _sealed(flipped)
    params = dict(VARIANTS[name][0][1])
    first = INPUTS.get(name, ({},))[0]
    s = Script(md, csv_dir).initialized(params, first)
    refused_when_set = {f"crafted-{k}": v for k, v in _crafted_model_parts(md, run).items()}
    for case, data in {**refused, **refused_when_set, **either}.items():
        path = tmp_path / f"{case}.state"
        path.write_bytes(data)
        if case in refused:
            s.add(f"load={path}", "deser!", "reset")
        elif case in refused_when_set:
            s.add(f"load={path}", "deser", "sset!", "sfree", "reset")
        else:
            s.add(f"load={path}", "deser?", "sset?", "steps=3,0.001?", "reset")
    s.add(f"load={tmp_path / f'{name}-run.state'}", "deser", "sset", "steps=2,0.001", "sfree", "free")
    rows, log = _run(exe, md, s.commands)
    assert len(rows) >= 2   # the genuine state, restored after all that, still steps
    assert "not a state this FMU can be in" in log   # the stepComplete-without-model case, in its words
    assert "checksum mismatch" in log and "truncated" in log


FOREIGN_HOST = r"""
/* Two FMUs in one process: each one's in-memory and serialized states given to the other. */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

typedef struct {
    fmi2InstantiateTYPE *instantiate; fmi2FreeInstanceTYPE *free_instance; fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter; fmi2ExitInitializationModeTYPE *exit; fmi2ResetTYPE *reset;
    fmi2DoStepTYPE *step; fmi2GetFMUstateTYPE *get; fmi2SetFMUstateTYPE *set; fmi2FreeFMUstateTYPE *free_state;
    fmi2SerializedFMUstateSizeTYPE *size; fmi2SerializeFMUstateTYPE *serialize;
    fmi2DeSerializeFMUstateTYPE *deserialize; fmi2Component c;
} Fmu;

static void logger(fmi2ComponentEnvironment e, fmi2String name, fmi2Status s, fmi2String cat, fmi2String msg, ...) {
    va_list args; (void)e; va_start(args, msg);
    fprintf(stderr, "[%s|%d|%s] ", name, (int)s, cat); vfprintf(stderr, msg, args); fputc('\n', stderr);
    va_end(args);
}

static void *sym(void *lib, const char *name) {
    void *p = dlsym(lib, name);
    if (!p) { fprintf(stderr, "missing %s\n", name); exit(3); }
    return p;
}
#define LOAD(f, name) do { void *p_ = sym(lib, #name); memcpy(&fmu->f, &p_, sizeof p_); } while (0)

static int failures = 0;
static void expect(int ok, const char *what) {
    if (!ok) { fprintf(stderr, "UNEXPECTED: %s\n", what); failures++; }
}

static void open_fmu(Fmu *fmu, const char *path, const char *guid, const char *name) {
    static const fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); exit(3); }
    LOAD(instantiate, fmi2Instantiate); LOAD(free_instance, fmi2FreeInstance); LOAD(setup, fmi2SetupExperiment);
    LOAD(enter, fmi2EnterInitializationMode); LOAD(exit, fmi2ExitInitializationMode); LOAD(reset, fmi2Reset);
    LOAD(step, fmi2DoStep); LOAD(get, fmi2GetFMUstate); LOAD(set, fmi2SetFMUstate);
    LOAD(free_state, fmi2FreeFMUstate); LOAD(size, fmi2SerializedFMUstateSize);
    LOAD(serialize, fmi2SerializeFMUstate); LOAD(deserialize, fmi2DeSerializeFMUstate);
    fmu->c = fmu->instantiate(name, fmi2CoSimulation, guid, "file:///nonexistent", &cb, fmi2False, fmi2False);
    if (!fmu->c) exit(3);
}

static void initialized(Fmu *f) {
    expect(f->reset(f->c) == fmi2OK && f->setup(f->c, fmi2False, 0, 0, fmi2False, 0) == fmi2OK &&
           f->enter(f->c) == fmi2OK && f->exit(f->c) == fmi2OK, "initialization with the start values");
}

int main(int argc, char **argv) {
    Fmu a, b;
    fmi2FMUstate sa = NULL, sb = NULL, held;
    size_t n = 0;
    unsigned char junk[256];
    if (argc != 5) return 2;
    open_fmu(&a, argv[1], argv[2], "a");
    open_fmu(&b, argv[3], argv[4], "b");
    initialized(&a); initialized(&b);
    expect(a.get(a.c, &sa) == fmi2OK && b.get(b.c, &sb) == fmi2OK, "each FMU's own state");
    expect(b.set(b.c, sa) == fmi2Error, "b refuses a's in-memory state");
    initialized(&b);
    held = sa;
    expect(b.free_state(b.c, &held) == fmi2Error && held == sa, "b does not free a's state");
    initialized(&b);
    expect(b.size(b.c, sa, &n) == fmi2Error, "b does not size a's state");
    initialized(&b);
    held = sa;
    expect(b.get(b.c, &held) == fmi2Error && held == sa, "b does not overwrite a's state");
    initialized(&b);
    memset(junk, 0, sizeof junk);
    expect(b.set(b.c, junk) == fmi2Error, "b refuses a pointer to zeros");
    initialized(&b);
    expect(a.size(a.c, sa, &n) == fmi2OK, "a sizes its own state");
    {
        char *bytes = malloc(n);
        fmi2FMUstate from_a = NULL;
        expect(bytes && a.serialize(a.c, sa, bytes, n) == fmi2OK, "a serializes its own state");
        expect(b.deserialize(b.c, bytes, n, &from_a) == fmi2Error && from_a == NULL, "b refuses a's bytes");
        free(bytes);
    }
    initialized(&b);
    expect(b.set(b.c, sb) == fmi2OK && b.step(b.c, 0.0, 1e-3, fmi2True) == fmi2OK, "b still takes its own");
    expect(a.set(a.c, sa) == fmi2OK && a.step(a.c, 0.0, 1e-3, fmi2True) == fmi2OK, "a still takes its own");
    expect(a.free_state(a.c, &sa) == fmi2OK && b.free_state(b.c, &sb) == fmi2OK, "each frees its own");
    a.free_instance(a.c); b.free_instance(b.c);
    fprintf(stderr, "unexpected: %d\n", failures);
    return failures ? 4 : 0;
}
"""


@pytest.fixture(scope="module")
def foreign_host(hosts, gcc, tmp_path_factory):
    """(driver executable, FMU name -> (sanitized shared library, GUID))."""
    root = tmp_path_factory.mktemp("foreign-states")
    libraries = {}
    for name in FMU_NAMES:
        _, md, folder = hosts[name]
        src = folder / "sources"
        lib = root / f"{name}.so"
        done = subprocess.run([gcc, *SANITIZE_FLAGS, "-shared", "-fPIC", "-Wl,-Bsymbolic", f"-I{src}", "-o", str(lib),
                               *sorted(str(p) for p in src.glob("*.c") if p.name not in INCLUDED_ONLY), "-lm"],
                              capture_output=True, text=True)
        assert done.returncode == 0, done.stderr[-3000:]
        libraries[name] = (lib, md.guid)
    (root / "foreign.c").write_text(FOREIGN_HOST, encoding="utf-8")
    exe = root / "foreign"
    include = hosts[FMU_NAMES[0]][2] / "sources"
    flags = [f for f in SANITIZE_FLAGS if f != "-pedantic"]   # dlsym's void * -> function pointer
    done = subprocess.run([gcc, *flags, f"-I{include}", "-o", str(exe), str(root / "foreign.c"), "-ldl"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    return exe, libraries


FOREIGN_PAIRS = [(a, b) for a in FMU_NAMES for b in FMU_NAMES if a != b]


@pytest.mark.parametrize("source,target", FOREIGN_PAIRS, ids=[f"{a}-into-{b}" for a, b in FOREIGN_PAIRS])
def test_a_state_of_another_fmu_type_is_refused(foreign_host, source, target):
    exe, libraries = foreign_host
    (lib_a, guid_a), (lib_b, guid_b) = libraries[source], libraries[target]
    done = subprocess.run([str(exe), str(lib_a), guid_a, str(lib_b), guid_b], capture_output=True, text=True,
                          env={**os.environ, **SANITIZER_ENV}, timeout=120)
    found = [w for w in SANITIZER_WORDS if w in done.stderr]
    assert not found, f"sanitizer findings {found}:\n{done.stderr[-4000:]}"
    assert done.returncode == 0 and "unexpected: 0" in done.stderr, done.stderr[-3000:]
    refusals = [line for line in done.stderr.splitlines() if line.startswith("[b|3|")]
    assert any(f"the state is of FMU '{source}', not of {target}" in line for line in refusals), refusals
    assert any("not an FMU state of an mrcosim FMU" in line for line in refusals), refusals
