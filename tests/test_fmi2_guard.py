"""The FMI 2.0 guard in front of the pythonfmu binary (src/mrcosim/native/fmi2_guard.c).

Checked through fmpy's FMU2Slave on the session's FMUs, each status exact:
the binary layout (the guard exports every FMI 2.0 co-simulation function,
needs no libpython itself, carries the modelDescription's GUID; the GUID is
a hash of everything but the compiled guard), the call-sequence rules of
FMI 2.0 section 4.2.4 (a call outside its states is fmi2Error naming the
state), value-reference, type, causality and variability checks against the
compiled-in table, the error state of section 2.1.3 (only fmi2Reset,
fmi2FreeInstance, fmi2SetDebugLogging and the getters; fmi2Reset gives a
working instance), fmi2Instantiate refusals (fmuType, instance name, a
missing pythonfmu binary), and the logging filter (errors always, the rest
only with debug logging on).
"""
from __future__ import annotations

import ctypes
import shutil
import subprocess
import zipfile
from ctypes import byref

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2LastSuccessfulTime, fmi2Terminated

import mrcosim.build as build
from fmu_harness import _COUNT, _LOG, logging_callbacks   # the one logger callback of the process
from mrcosim.build import INNER_SUFFIX, all_specs, content_guid

OK, DISCARD, ERROR = 0, 2, 3
STEP = 1e-3
# FMI 2.0 common and co-simulation functions (fmi2Functions.h)
FMI2_CS_FUNCTIONS = (
    "fmi2GetTypesPlatform fmi2GetVersion fmi2SetDebugLogging fmi2Instantiate fmi2FreeInstance fmi2SetupExperiment "
    "fmi2EnterInitializationMode fmi2ExitInitializationMode fmi2Terminate fmi2Reset fmi2GetReal fmi2GetInteger "
    "fmi2GetBoolean fmi2GetString fmi2SetReal fmi2SetInteger fmi2SetBoolean fmi2SetString fmi2GetFMUstate "
    "fmi2SetFMUstate fmi2FreeFMUstate fmi2SerializedFMUstateSize fmi2SerializeFMUstate fmi2DeSerializeFMUstate "
    "fmi2GetDirectionalDerivative fmi2SetRealInputDerivatives fmi2GetRealOutputDerivatives fmi2DoStep "
    "fmi2CancelStep fmi2GetStatus fmi2GetRealStatus fmi2GetIntegerStatus fmi2GetBooleanStatus fmi2GetStringStatus"
).split()
NAMES = sorted(all_specs())


@pytest.fixture(scope="module")
def unzipped(fmu_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("guard")
    return {n: (read_model_description(str(fmu_dir / f"{n}.fmu")), extract(str(fmu_dir / f"{n}.fmu"),
                                                                          unzipdir=str(root / n))) for n in NAMES}




class Instance:
    def __init__(self, unzipped, name="Vehicle", logging_on=True, directory=None):
        self.md, default_dir = unzipped[name]
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.label = f"g{next(_COUNT)}"
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=directory or default_dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=self.label)
        self._callbacks = logging_callbacks()   # the process's one logger (fmu_harness), routed by label
        self.fmu.instantiate(callbacks=self._callbacks, loggingOn=logging_on)

    def messages(self, status=None):
        return [m for who, s, c, m in _LOG if who == self.label and (status is None or s == status)]

    def categories(self):
        return [c for who, s, c, m in _LOG if who == self.label]

    def status(self, fn, *args):
        try:
            fn(*args)
            return OK
        except FMICallException as exc:
            return exc.status

    def start(self):
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()


def _so(unzipped, name):
    return f"{unzipped[name][1]}/binaries/linux64/{name}.so"


# ------------------------------------------------------------------ the binaries

@pytest.mark.parametrize("name", NAMES)
def test_the_guard_exports_every_fmi2_cosimulation_function(unzipped, name):
    library = ctypes.CDLL(_so(unzipped, name))
    assert [f for f in FMI2_CS_FUNCTIONS if not hasattr(library, f)] == []
    library.fmi2GetVersion.restype = ctypes.c_char_p
    assert library.fmi2GetVersion() == b"2.0"


@pytest.mark.parametrize("name", NAMES)
def test_only_the_pythonfmu_binary_needs_libpython(unzipped, name):
    # The guard opens libpython itself, so a host without it gets a message from fmi2Instantiate
    # rather than a dlopen failure of the FMU.
    patchelf = build._tool("patchelf", "it is a dependency of mrcosim")
    needed = {so: subprocess.run([patchelf, "--print-needed", f"{unzipped[name][1]}/binaries/linux64/{so}"],
                                 capture_output=True, text=True, check=True).stdout.split()
              for so in (f"{name}.so", f"{name}{INNER_SUFFIX}.so")}
    assert set(needed[f"{name}.so"]) <= {"libc.so.6", "libdl.so.2"}, needed
    assert build._libpython_soname() in needed[f"{name}{INNER_SUFFIX}.so"]


@pytest.mark.parametrize("name", NAMES)
def test_the_guard_carries_the_model_description_guid_and_the_guid_ignores_it(fmu_dir, unzipped, name):
    md = unzipped[name][0]
    with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as zf:
        files = {n: zf.read(n) for n in zf.namelist() if n != "modelDescription.xml"}
    guard = f"binaries/linux64/{name}.so"
    assert md.guid.encode() in files[guard]
    changed = dict(files, **{guard: files[guard] + b"\0"})
    assert content_guid(all_specs()[name], changed) == md.guid.strip("{}")


def test_the_guid_follows_the_guard_source_and_its_table(fmu_dir, tmp_path, monkeypatch):
    spec = all_specs()["Road"]
    with zipfile.ZipFile(fmu_dir / "Road.fmu") as zf:
        files = {n: zf.read(n) for n in zf.namelist() if n != "modelDescription.xml"}
    guid = content_guid(spec, files)
    source = tmp_path / "fmi2_guard.c"
    source.write_bytes(build.GUARD_SOURCE.read_bytes() + b"/* edited */\n")
    monkeypatch.setattr(build, "GUARD_SOURCE", source)
    assert content_guid(spec, files) != guid
    monkeypatch.undo()
    monkeypatch.setattr(build, "guard_table", lambda s: "/* another table */\n")
    assert content_guid(spec, files) != guid


def test_the_table_lists_every_variable_at_its_value_reference():
    spec = all_specs()["Vehicle"]
    table = build.guard_table(spec)
    rows = [line for line in table.splitlines() if line.startswith("    /* ")]
    assert len(rows) == len(spec.variables)
    for vr, (row, var) in enumerate(zip(rows, spec.variables)):
        assert row.startswith(f'    /* {vr} */ {{"{var.name}", T_{var.type.upper()}, C_{var.causality.upper()}, ')
        assert f"V_{var.variability.upper()}" in row


# ------------------------------------------------------------------ call sequence and references

def _in_state(inst, state):
    """Bring a fresh instance to an FMI 2.0 state."""
    if state == "instantiated":
        return
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    if state == "initializationMode":
        return
    inst.fmu.exitInitializationMode()
    if state == "stepComplete":
        return
    inst.fmu.terminate()


# (state, call on the Vehicle, expected status, words of the guard's message or None for none)
CALLS = [
    ("instantiated", lambda i: i.fmu.getReal([i.vr["body_acceleration"]]), ERROR,
     ("fmi2GetReal: illegal call sequence: not allowed in state instantiated",)),
    ("instantiated", lambda i: i.fmu.exitInitializationMode(), ERROR, ("fmi2ExitInitializationMode", "instantiated")),
    ("initializationMode", lambda i: i.fmu.setupExperiment(startTime=0.0), ERROR,
     ("fmi2SetupExperiment", "state initializationMode", "allowed in: instantiated")),
    ("initializationMode", lambda i: i.fmu.doStep(0.0, STEP), ERROR, ("fmi2DoStep", "initializationMode")),
    ("stepComplete", lambda i: i.fmu.enterInitializationMode(), ERROR, ("fmi2EnterInitializationMode",)),
    ("terminated", lambda i: i.fmu.doStep(0.0, STEP), ERROR, ("fmi2DoStep", "state terminated")),
    ("terminated", lambda i: i.fmu.terminate(), ERROR, ("fmi2Terminate", "state terminated")),
    ("stepComplete", lambda i: i.fmu.setReal([i.vr["ms"]], [300.0]), ERROR,
     ("fmi2SetReal: value reference 0 ('ms') is a fixed parameter",)),
    ("instantiated", lambda i: i.fmu.setReal([i.vr["body_acceleration"]], [0.1]), ERROR,
     ("('body_acceleration') is computed by the FMU and cannot be set",)),
    ("stepComplete", lambda i: i.fmu.setReal([i.vr["body_displacement"]], [0.1]), ERROR,
     ("('body_displacement') is an output: its start value can only be set before fmi2ExitInitializationMode",)),
    ("stepComplete", lambda i: i.fmu.setInteger([i.vr["road_height"]], [1]), ERROR,
     ("fmi2SetInteger: value reference", "('road_height') is a Real variable, not Integer")),
    ("stepComplete", lambda i: i.fmu.getString([i.vr["ms"]]), ERROR, ("('ms') is a Real variable, not String",)),
    ("stepComplete", lambda i: i.fmu.getReal([17]), ERROR,
     ("value reference 17 is not a variable of Vehicle; valid value references: 0..16",)),
    ("stepComplete", lambda i: i.fmu.doStep(0.0, 0.0), ERROR, ("step size 0 s must be finite, the step size > 0",)),
    ("stepComplete", lambda i: i.fmu.doStep(float("nan"), STEP), ERROR, ("communication point nan s",)),
    ("stepComplete", lambda i: i.fmu.doStep(0.0, float("inf")), ERROR, ("step size inf s",)),
    ("instantiated", lambda i: i.fmu.setupExperiment(startTime=float("nan")), ERROR,
     ("fmi2SetupExperiment: start time nan s", "must be finite")),
    ("stepComplete", lambda i: i.fmu.getFMUstate(), ERROR, ("fmi2GetFMUstate: not supported",)),
    ("stepComplete", lambda i: i.fmu.fmi2CancelStep(i.fmu.component), ERROR, ("fmi2CancelStep", "synchronously")),
    ("stepComplete", lambda i: i.fmu.getRealOutputDerivatives([i.vr["body_velocity"]], [1]), ERROR,
     ("maxOutputDerivativeOrder is 0",)),
    # what the standard allows, as controls
    ("instantiated", lambda i: i.fmu.setReal([i.vr["body_displacement"]], [0.01]), OK, None),
    ("initializationMode", lambda i: i.fmu.setReal([i.vr["wheel_velocity"]], [0.2]), OK, None),
    ("instantiated", lambda i: i.fmu.setReal([i.vr["ms"], i.vr["road_height"]], [300.0, 0.01]), OK, None),
    ("initializationMode", lambda i: i.fmu.setReal([i.vr["ms"]], [300.0]), OK, None),
    ("initializationMode", lambda i: i.fmu.getReal([i.vr["ms"]]), OK, None),
    ("stepComplete", lambda i: i.fmu.setReal([i.vr["damper_force"]], [10.0]), OK, None),
    ("terminated", lambda i: i.fmu.getReal([i.vr["body_velocity"]]), OK, None),
    ("terminated", lambda i: i.fmu.reset(), OK, None),
]
CALL_IDS = [f"{state}-{k}" for k, (state, *_ ) in enumerate(CALLS)]


@pytest.mark.parametrize("state,call,expected,words", CALLS, ids=CALL_IDS)
def test_each_call_gets_the_status_of_the_fmi2_state_machine(unzipped, state, call, expected, words):
    inst = Instance(unzipped)
    try:
        _in_state(inst, state)
        assert inst.status(call, inst) == expected
        errors = inst.messages(ERROR)
        if words is None:
            assert errors == []
        else:
            assert len(errors) == 1, errors
            assert errors[0].startswith(f"Vehicle '{inst.label}': ")
            assert all(w in errors[0] for w in words), errors[0]
            assert "the instance is now in the error state" in errors[0]
    finally:
        inst.fmu.freeInstance()


def test_the_error_state_allows_only_reset_free_logging_and_the_getters(unzipped):
    inst = Instance(unzipped)
    try:
        inst.start()
        inst.fmu.doStep(0.0, STEP)
        before = inst.fmu.getReal([inst.vr["body_velocity"], inst.vr["ms"]])
        assert inst.status(inst.fmu.getReal, [99]) == ERROR
        assert inst.status(inst.fmu.setReal, [inst.vr["damper_force"]], [1.0]) == ERROR
        assert inst.status(inst.fmu.doStep, STEP, STEP) == ERROR
        assert inst.status(inst.fmu.terminate) == ERROR
        assert all("state error" in m for m in inst.messages(ERROR)[1:]), inst.messages(ERROR)
        assert inst.fmu.getReal([inst.vr["body_velocity"], inst.vr["ms"]]) == before
        assert inst.status(inst.fmu.setDebugLogging, True, []) == OK
        assert inst.status(inst.fmu.reset) == OK
        inst.start()
        inst.fmu.doStep(0.0, STEP)
        assert inst.fmu.getReal([inst.vr["body_velocity"], inst.vr["ms"]]) == before   # the same first step
        inst.fmu.terminate()
    finally:
        inst.fmu.freeInstance()


def test_an_error_in_one_instance_leaves_the_other_running(unzipped):
    first, second = Instance(unzipped), Instance(unzipped)
    try:
        first.start()
        second.start()
        assert first.status(first.fmu.getReal, [1000]) == ERROR
        second.fmu.setReal([second.vr["damper_force"]], [50.0])
        second.fmu.doStep(0.0, STEP)
        assert second.messages(ERROR) == []
        assert second.fmu.getReal([second.vr["body_acceleration"]])[0] != 0.0
        second.fmu.terminate()
    finally:
        first.fmu.freeInstance()
        second.fmu.freeInstance()


def test_last_successful_time_is_the_end_of_the_last_step(unzipped):
    inst = Instance(unzipped)
    try:
        inst.start()
        inst.fmu.doStep(0.0, STEP)
        inst.fmu.doStep(STEP, STEP)
        value = ctypes.c_double()
        assert inst.fmu.fmi2GetRealStatus(inst.fmu.component, fmi2LastSuccessfulTime, byref(value)) == OK
        assert value.value == 2 * STEP
        flag = ctypes.c_int(7)
        # fmi2Terminated is only meaningful after fmi2Discard, which this FMU never returns
        assert inst.status(inst.fmu.fmi2GetBooleanStatus, inst.fmu.component, fmi2Terminated, byref(flag)) == DISCARD
        inst.fmu.terminate()
    finally:
        inst.fmu.freeInstance()


# ------------------------------------------------------------------ fmi2Instantiate

def _raw_instantiate(unzipped, name, fmu_type, instance_name, guid=None):
    md, directory = unzipped[name]
    holder = FMU2Slave(guid=md.guid, unzipDirectory=directory, modelIdentifier=name, instanceName="holder")
    callbacks = logging_callbacks()
    resources = f"file://{directory}/resources"
    component = holder.fmi2Instantiate(instance_name, fmu_type, (guid or md.guid).encode(), resources.encode(),
                                       byref(callbacks), False, True)
    holder.freeLibrary()
    return component


@pytest.mark.parametrize("fmu_type,instance_name,words", [
    (0, b"as_model_exchange", ("fmuType 0 is not supported", "co-simulation only")),
    (1, b"   ", ("instanceName must be a non-empty string",)),
], ids=["model-exchange", "blank-name"])
def test_instantiate_refuses_what_the_fmu_is_not_for(unzipped, fmu_type, instance_name, words):
    mark = len(_LOG)
    assert _raw_instantiate(unzipped, "Road", fmu_type, instance_name) is None
    said = [m for who, s, c, m in _LOG[mark:] if who == instance_name.decode() and s == ERROR]
    assert len(said) == 1 and all(w in said[0] for w in words), said


def test_a_missing_pythonfmu_binary_is_named_by_instantiate(unzipped, tmp_path):
    # The guard loads pythonfmu's binary from its own folder; without it, fmi2Instantiate says which.
    directory = tmp_path / "Road"
    shutil.copytree(unzipped["Road"][1], directory)
    (directory / "binaries" / "linux64" / f"Road{INNER_SUFFIX}.so").unlink()
    inst_dir = str(directory)
    md = unzipped["Road"][0]
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=inst_dir, modelIdentifier="Road", instanceName="no_runtime")
    mark = len(_LOG)
    with pytest.raises(Exception, match="Failed to instantiate"):
        fmu.instantiate(callbacks=logging_callbacks(), loggingOn=True)
    said = [m for who, s, c, m in _LOG[mark:] if who == "no_runtime"]
    assert len(said) == 1 and f"Road{INNER_SUFFIX}.so" in said[0] and "LD_LIBRARY_PATH" in said[0], said
    fmu.freeLibrary()


# ------------------------------------------------------------------ logging

def test_errors_are_logged_without_debug_logging_and_discard_notes_only_with_it(unzipped):
    quiet, chatty = Instance(unzipped, logging_on=False), Instance(unzipped, logging_on=True)
    try:
        flag = ctypes.c_int()
        for inst in (quiet, chatty):
            inst.start()
            inst.fmu.doStep(0.0, STEP)
            assert inst.status(inst.fmu.fmi2GetBooleanStatus, inst.fmu.component, fmi2Terminated,
                               byref(flag)) == DISCARD
        assert quiet.messages() == []
        assert len(chatty.messages(DISCARD)) == 1 and "fmi2GetBooleanStatus" in chatty.messages(DISCARD)[0]
        for inst in (quiet, chatty):   # an error reaches the host either way
            inst.fmu.setReal([inst.vr["road_height"]], [float("nan")])
            assert inst.status(inst.fmu.doStep, STEP, STEP) == ERROR
            assert any("'road_height' is nan" in m for m in inst.messages(ERROR)), inst.messages()
    finally:
        quiet.fmu.freeInstance()
        chatty.fmu.freeInstance()


def test_every_message_has_a_declared_category(unzipped, fmu_dir):
    # The slave's refusals carry category mrcosimRefusal to the guard, which reports them as
    # logStatusError; messages without a category get logStatus<status>.
    inst = Instance(unzipped, "Road")
    try:
        inst.fmu.setInteger([inst.vr["roughness_class"]], [9])
        inst.fmu.enterInitializationMode()
        assert inst.status(inst.fmu.exitInitializationMode) == ERROR
        assert inst.categories() == ["logStatusError", "logStatusError"]
        assert "invalid parameter" in inst.messages()[0] and "refused by the model" in inst.messages()[1]
        with zipfile.ZipFile(fmu_dir / "Road.fmu") as zf:
            declared = zf.read("modelDescription.xml").decode()
        assert 'name="logStatusError"' in declared and 'name="mrcosimRefusal"' in declared
    finally:
        inst.fmu.freeInstance()


def test_a_string_that_is_not_utf8_is_refused_before_python(unzipped):
    inst = Instance(unzipped, "Road")
    try:
        vrs = (ctypes.c_uint * 1)(inst.vr["csv.file"])
        values = (ctypes.c_char_p * 1)(b"\xff\xfe")
        assert inst.status(inst.fmu.fmi2SetString, inst.fmu.component, vrs, 1, values) == ERROR
        assert "the value of 'csv.file' is not valid UTF-8" in inst.messages(ERROR)[0]
        assert inst.status(inst.fmu.reset) == OK
        inst.fmu.setString([inst.vr["csv.file"]], ["D\u00e9.csv"])   # a UTF-8 value is taken (unread: iso8608)
        inst.start()
    finally:
        inst.fmu.freeInstance()


# ------------------------------------------------------------------ fmi2Fatal

_FATAL_SCRIPT = """
import gc, sys
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
directory = sys.argv[1]
md = read_model_description(directory)
vr = {v.name: v.valueReference for v in md.modelVariables}
module = None

def run(k, broken):
    global module
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=directory, modelIdentifier="Road", instanceName=f"r{k}")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0); fmu.enterInitializationMode(); fmu.exitInitializationMode()
    if broken:   # a bug in the model: an exception that is not a refusal (pythonfmu releases the objects)
        module = module or open(directory + "/resources/slavemodule.txt").read().strip()
        cls = getattr(sys.modules[module], "Road")
        slave = next(o for o in gc.get_objects() if type(o) is cls and o.instance_name == f"r{k}")
        def do_step(t, h):
            raise RuntimeError("a bug")
        slave.do_step = do_step
        del slave
    statuses = []
    for call in (lambda: fmu.doStep(0.0, 1e-3), lambda: fmu.getReal([vr["road_height"]]), fmu.reset):
        try:
            call()
            statuses.append(0)
        except FMICallException as exc:
            statuses.append(exc.status)
    fmu.freeInstance()
    gc.collect()
    return statuses

results = [run(k, broken) for k, broken in enumerate([True, True, False, True, False])]
gc.collect()
print(results)
"""


def test_after_fmi2fatal_every_call_is_refused_and_freeing_does_not_crash(unzipped, tmp_path):
    # pythonfmu released the slave's Python objects when the exception reached it; the guard
    # never hands the instance back to pythonfmu (not even to free it), so nothing is released twice.
    import sys
    script = tmp_path / "fatal.py"
    script.write_text(_FATAL_SCRIPT, encoding="utf-8")
    done = subprocess.run([sys.executable, str(script), unzipped["Road"][1]], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.splitlines()[-1] == str([[4, 4, 4], [4, 4, 4], [0, 0, 0], [4, 4, 4], [0, 0, 0]])
    assert "the instance is in the fatal state" in done.stdout
    assert "left allocated after fmi2Fatal" in done.stdout
