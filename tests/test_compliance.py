"""The compliance suite (``mrcosim validate``) over every built FMU, and what it reports.

The suite runs once per module on the session's FMUs. Every check must pass
on every FMU, the call-sequence ones with the exact status the standard asks
for (given by the FMI 2.0 guard in front of the pythonfmu binary,
native/fmi2_guard.c). The same FMU with pythonfmu's own binary in the
guard's place must still fail the three checks the bare runtime cannot pass
(``PYTHONFMU_LIMITATION``), with the statuses it really gives: that is the
evidence that the guard, not a softer check, makes the difference.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
import zipfile

import pytest
from fmpy.cross_check.validate_vendor_repo import validate_test_fmu

from mrcosim.build import INNER_SUFFIX, all_specs
from mrcosim.exchange import compliance
from mrcosim.exchange.compliance import CHECKS, PYTHONFMU_LIMITATION

NAMES = sorted(all_specs())
PASS_CASES = [(n, c) for n in NAMES for c in CHECKS]
ERROR_CASES = [(n, c) for n in NAMES for c in ("dostep-before-init", "getreal-bad-vr")]
# What the bare pythonfmu 0.7.0 binary returns instead of the standard's answer (see mrcosim.fmi_slave).
LIMIT_EVIDENCE = {"dostep-before-init": "returned fmi2Discard", "getreal-bad-vr": "returned fmi2Fatal",
                  "wrong-guid": "fmi2Instantiate accepted GUID"}


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    return tmp_path_factory.mktemp("cross-check")


@pytest.fixture(scope="module")
def report(fmu_dir, tree):
    return compliance.run_suite([fmu_dir / f"{n}.fmu" for n in NAMES], tree=tree)


def _check(report, fmu, name):
    return next(f for f in report.fmus if f.name == fmu).check(name)


def test_the_report_has_every_check_for_every_fmu_in_order(report):
    assert [f.name for f in report.fmus] == NAMES
    for f in report.fmus:
        assert [c.name for c in f.checks] == list(CHECKS)


@pytest.mark.parametrize("fmu,check", PASS_CASES, ids=[f"{f}-{c}" for f, c in PASS_CASES])
def test_every_check_passes(report, fmu, check):
    result = _check(report, fmu, check)
    assert result.ok, result.detail
    assert result.limitation is None


@pytest.mark.parametrize("fmu,check", ERROR_CASES, ids=[f"{f}-{c}" for f, c in ERROR_CASES])
def test_illegal_call_returns_fmi2error_with_a_message_naming_the_fmu(report, fmu, check):
    detail = _check(report, fmu, check).detail
    assert detail.startswith("returned fmi2Error (standard: fmi2Error); log: [fmi2Error] "), detail
    assert f"{fmu} '" in detail


@pytest.mark.parametrize("fmu", NAMES)
def test_wrong_guid_gives_null_and_a_message_with_both_guids(report, fmu):
    detail = _check(report, fmu, "wrong-guid").detail
    assert detail.startswith("fmi2Instantiate returned NULL; log: [fmi2Error] "), detail
    assert "{00000000-0000-0000-0000-000000000000}" in detail and f"{fmu} 'wrong_guid'" in detail


def test_bad_value_reference_is_named_in_the_message(report):
    detail = _check(report, "Vehicle", "getreal-bad-vr").detail
    assert "value reference 1016 is not a variable of Vehicle" in detail
    assert "valid value references: 0..16" in detail
    # after fmi2Error only fmi2Reset and fmi2FreeInstance are allowed (FMI 2.0 section 2.1.3)
    assert "then fmi2Terminate returned fmi2Error and fmi2FreeInstance returned" in detail


def _unguarded(fmu, out):
    """The FMU with pythonfmu's own binary as binaries/linux64/<Model>.so (no guard), GUID unchanged."""
    name = fmu.stem
    inner = f"binaries/linux64/{name}{INNER_SUFFIX}.so"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            if item.filename == inner:
                continue
            data = src.read(inner) if item.filename == f"binaries/linux64/{name}.so" else src.read(item)
            dst.writestr(item, data)
    return out


def test_the_bare_pythonfmu_binary_fails_the_three_checks_with_its_own_statuses(fmu_dir, tmp_path):
    checks = {c.name: c for c in compliance.robustness(_unguarded(fmu_dir / "Road.fmu", tmp_path / "Road.fmu"))}
    assert list(checks) == list(compliance.ROBUSTNESS)
    for name, evidence in LIMIT_EVIDENCE.items():
        assert not checks[name].ok, checks[name]
        assert evidence in checks[name].detail
        assert checks[name].limitation == PYTHONFMU_LIMITATION[name]
    assert "Road 'dostep_early'" in checks["dostep-before-init"].detail   # the slave still says why
    assert all(checks[n].ok for n in ("two-instances", "reset-rerun", "terminate-free"))


@pytest.mark.parametrize("name", NAMES)
def test_cross_check_tree_has_the_layout_and_passes_fmpy(report, tree, name):
    model_dir = tree / "fmus" / "2.0" / "cs" / "linux64" / "mrcosim" / "0.1.0" / name
    expected = {f"{name}.fmu", f"{name}_ref.csv", f"{name}_ref.opt", "ReadMe.txt"}
    if all_specs()[name].by_causality("input"):
        expected.add(f"{name}_in.csv")
    assert {p.name for p in model_dir.iterdir()} == expected
    assert validate_test_fmu(str(model_dir)) == []
    assert name in (model_dir / "ReadMe.txt").read_text(encoding="utf-8")


def test_validate_command_prints_the_table_writes_json_and_passes(fmu_dir, tmp_path, capsys):
    from mrcosim.cli import main
    report_file = tmp_path / "report.json"
    code = main(["validate", str(fmu_dir / "Road.fmu"), str(fmu_dir / "Damper.fmu"), "--json", str(report_file),
                 "--cross-check-dir", str(tmp_path / "tree")])
    out = capsys.readouterr().out
    assert code == 0, out
    counts = re.search(rf"(\d+) passed, 0 failed, (\d+) skipped \(2 FMUs x {len(CHECKS)} checks\)", out)
    assert counts and int(counts[1]) + int(counts[2]) == 2 * len(CHECKS), out
    assert "known limitation" not in out
    data = json.loads(report_file.read_text(encoding="utf-8"))
    assert data["passed"] is True and sorted(data["fmus"]) == ["Damper", "Road"]
    assert data["failed"] == []
    assert [c["name"] for c in data["fmus"]["Road"]["checks"]] == list(CHECKS)


def test_validate_command_fails_on_the_bare_pythonfmu_binary(fmu_dir, tmp_path, capsys):
    from mrcosim.cli import main
    fmu = _unguarded(fmu_dir / "Road.fmu", tmp_path / "Road.fmu")
    code = main(["validate", str(fmu), "--json", str(tmp_path / "report.json"),
                 "--cross-check-dir", str(tmp_path / "tree")])
    out = capsys.readouterr().out
    assert code == 1
    counts = re.search(r"(\d+) passed, 4 failed, (\d+) skipped", out)
    assert counts and int(counts[1]) + int(counts[2]) == len(CHECKS) - 4 and "known limitation" in out
    data = json.loads((tmp_path / "report.json").read_text(encoding="utf-8"))
    # and the C host (RTLD_LOCAL) cannot load Python's extension modules: the guard's constructor
    # is what re-opens libpython with RTLD_GLOBAL
    assert sorted(data["failed"]) == sorted(f"Road:{c}" for c in [*PYTHONFMU_LIMITATION, "c-host"])
    c_host = next(c for c in data["fmus"]["Road"]["checks"] if c["name"] == "c-host")
    assert "undefined symbol: Py" in c_host["detail"]


def test_validate_command_names_a_missing_fmu(tmp_path, capsys):
    from mrcosim.cli import main
    assert main(["validate", str(tmp_path / "nope.fmu")]) == 2
    assert "nope.fmu" in capsys.readouterr().err


# A stand-in FMU binary (Road's modelDescription) that is fine except that fmi2DoStep before
# initialization crashes the process: unprototyped definitions take any arguments.
_CRASHING_BINARY = r"""
#include <signal.h>
#include <stdlib.h>
#include <string.h>
typedef struct { void *logger, *allocate, *free_, *step_finished, *env; } callbacks;
typedef void logger_t(void *, const char *, int, const char *, const char *, ...);
typedef struct { int initialized; } model;
const char *fmi2GetTypesPlatform(void) { return "default"; }
const char *fmi2GetVersion(void) { return "2.0"; }
void *fmi2Instantiate(const char *name, int type, const char *guid, const char *res, const callbacks *f) {
    (void)type; (void)res;
    if (strcmp(guid, GUID) != 0) { ((logger_t *)f->logger)(f->env, name, 3, "logStatusError", "wrong GUID"); return NULL; }
    return calloc(1, sizeof(model));
}
void fmi2FreeInstance(void *c) { free(c); }
int fmi2ExitInitializationMode(model *m) { m->initialized = 1; return 0; }
int fmi2Reset(model *m) { m->initialized = 0; return 0; }
int fmi2GetReal(model *m, const unsigned *vr, size_t n, double *v) {
    (void)m;
    for (size_t i = 0; i < n; i++) { if (vr[i] > 18) return 3; v[i] = 0.0; }
    return 0;
}
int fmi2DoStep(model *m) { if (!m->initialized) raise(SIGSEGV); return 0; }
int fmi2SetDebugLogging() { return 0; }
int fmi2SetupExperiment() { return 0; }
int fmi2EnterInitializationMode() { return 0; }
int fmi2Terminate() { return 0; }
#define UNSUPPORTED(name) int name() { return 3; }
UNSUPPORTED(fmi2GetInteger) UNSUPPORTED(fmi2GetBoolean) UNSUPPORTED(fmi2GetString) UNSUPPORTED(fmi2SetReal)
UNSUPPORTED(fmi2SetInteger) UNSUPPORTED(fmi2SetBoolean) UNSUPPORTED(fmi2SetString) UNSUPPORTED(fmi2GetFMUstate)
UNSUPPORTED(fmi2SetFMUstate) UNSUPPORTED(fmi2FreeFMUstate) UNSUPPORTED(fmi2SerializedFMUstateSize)
UNSUPPORTED(fmi2SerializeFMUstate) UNSUPPORTED(fmi2DeSerializeFMUstate) UNSUPPORTED(fmi2GetDirectionalDerivative)
UNSUPPORTED(fmi2SetRealInputDerivatives) UNSUPPORTED(fmi2GetRealOutputDerivatives) UNSUPPORTED(fmi2CancelStep)
UNSUPPORTED(fmi2GetStatus) UNSUPPORTED(fmi2GetRealStatus) UNSUPPORTED(fmi2GetIntegerStatus)
UNSUPPORTED(fmi2GetBooleanStatus) UNSUPPORTED(fmi2GetStringStatus)
"""


def test_a_crash_fails_only_the_check_it_happened_in(fmu_dir, tmp_path):
    import shutil
    from fmpy import read_model_description
    source = tmp_path / "crash.c"
    source.write_text(_CRASHING_BINARY, encoding="utf-8")
    guid = read_model_description(str(fmu_dir / "Road.fmu")).guid
    binary = tmp_path / "Road.so"
    subprocess.run([shutil.which("cc"), "-shared", "-fPIC", "-o", str(binary), f'-DGUID="{guid}"', str(source)],
                   check=True, capture_output=True)
    fmu = tmp_path / "Road.fmu"
    with zipfile.ZipFile(fmu_dir / "Road.fmu") as src, zipfile.ZipFile(fmu, "w") as dst:
        for item in src.infolist():
            if item.filename.startswith("binaries/linux64/"):
                continue
            dst.writestr(item, src.read(item))
        dst.writestr("binaries/linux64/Road.so", binary.read_bytes())
    checks = {c.name: c for c in compliance.robustness(fmu)}
    assert list(checks) == list(compliance.ROBUSTNESS)
    assert not checks["dostep-before-init"].ok and "signal 11" in checks["dostep-before-init"].detail
    # each check after the crash ran in a process of its own, and they pass on this binary
    assert all(checks[n].ok for n in ("two-instances", "reset-rerun", "terminate-free", "wrong-guid")), checks
    assert checks["getreal-bad-vr"].detail.startswith("returned fmi2Error")


def test_the_container_fmu_passes_our_fmus_errors_through(fmu_dir, tmp_path):
    # fmpy's container FMU (0.3.32) used to die with SIGSEGV on fmi2DoStep before initialization, when
    # its FMUs answered fmi2Discard; with fmi2Error from the guard it returns fmi2Error. Its own
    # getReal check returns fmi2Error without a log message: that check fails, on its account.
    from mrcosim.build import REPO
    from mrcosim.exchange.container import export_container
    fmu = export_container(REPO / "scenarios" / "paper-table4.toml", "passive", out=tmp_path / "QuarterCar.fmu",
                           seed=1, fmu_dir=fmu_dir)
    checks = {c.name: c for c in compliance.robustness(fmu)}
    assert checks["dostep-before-init"].ok, checks["dostep-before-init"]
    assert "Road 'Road': fmi2DoStep: illegal call sequence" in checks["dostep-before-init"].detail
    assert not checks["getreal-bad-vr"].ok
    assert checks["getreal-bad-vr"].detail.startswith("returned fmi2Error (standard: fmi2Error); log: none")
    assert checks["wrong-guid"].ok and "instantiation token" in checks["wrong-guid"].detail
    assert checks["reset-rerun"].ok and checks["two-instances"].ok and checks["terminate-free"].ok


_RELEASE_SCRIPT = """
import gc, sys
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
path, binary = sys.argv[1], sys.argv[2]
md = read_model_description(path)
directory = str(extract(path))
module = open(directory + "/resources/slavemodule.txt").read().strip()
fmu = FMU2Slave(guid=md.guid, unzipDirectory=directory, modelIdentifier=binary, instanceName="r")
fmu.instantiate()
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode(); fmu.exitInitializationMode()
cls = getattr(sys.modules[module], "Road")
slave = next(o for o in gc.get_objects() if type(o) is cls)
before = (sys.getrefcount(cls), sys.getrefcount(slave))
try:
    fmu.getReal([100000])
except FMICallException as exc:
    status = exc.status
else:
    raise SystemExit("getReal of value reference 100000 succeeded")
after = (sys.getrefcount(cls), sys.getrefcount(slave))
del slave
try:
    fmu.doStep(0.0, 1e-3)
    step = 0
except FMICallException as exc:
    step = exc.status
if step:
    fmu.reset()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode(); fmu.exitInitializationMode()
    fmu.doStep(0.0, 1e-3)
fmu.terminate(); fmu.freeInstance()
gc.collect()
print(status, step, *before, *after)
"""

# binary (modelIdentifier the script loads) -> (status of the bad getReal, status of the next doStep)
RELEASE_CASES = {"Road": (3, 3),                     # the guard: fmi2Error, then the error state refuses
                 f"Road{INNER_SUFFIX}": (4, 0)}      # pythonfmu alone: fmi2Fatal, and it keeps stepping


@pytest.mark.parametrize("binary", sorted(RELEASE_CASES))
def test_a_bad_value_reference_costs_the_slave_no_reference(fmu_dir, tmp_path, binary):
    # pythonfmu drops its references to the slave class and instance after any Python exception, and
    # again when the instance is freed (mrcosim.fmi_slave). The guard refuses the call before Python
    # sees it; behind it, the slave's own check (reached here through pythonfmu's binary alone) raises
    # through the compensation, so the refusal is fmi2Fatal but the slave keeps its references and
    # still steps, terminates and is freed. With pythonfmu's own KeyError both counts dropped by one.
    script = tmp_path / "release.py"
    script.write_text(_RELEASE_SCRIPT, encoding="utf-8")
    import os
    done = subprocess.run([sys.executable, str(script), str(fmu_dir / "Road.fmu"), binary], capture_output=True,
                          text=True, timeout=120, env=dict(os.environ, TMPDIR=str(tmp_path)))   # its extract()
    assert done.returncode == 0, done.stderr[-2000:]
    status, step, cls_before, slave_before, cls_after, slave_after = map(int, done.stdout.splitlines()[-1].split())
    assert (status, step) == RELEASE_CASES[binary]
    assert (cls_after, slave_after) == (cls_before, slave_before)
