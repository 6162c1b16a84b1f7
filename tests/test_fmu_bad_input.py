"""Bad input at the FMI boundary, through fmpy's FMU2Slave with a logger callback.

- A NaN or infinite input: fmi2DoStep refuses with fmi2Error (the slave's
  False, which pythonfmu reports as fmi2Discard, is mapped by the FMI 2.0
  guard, native/fmi2_guard.c), a log message names the variable and the
  time, the outputs read afterwards are the last finite ones, the instance
  is in the error state (the next fmi2DoStep is refused too, FMI 2.0
  section 2.1.3), and after fmi2Reset it runs again.
- An out-of-range Damper current is clamped (the force equals the force at
  the clamp value computed with mrcosim.physics.damper) and logged once per
  instance.
- An invalid parameter fails at fmi2ExitInitializationMode with fmi2Error
  (pythonfmu alone: fmi2Fatal) and a log message naming it; fmi2Reset then
  gives a working instance, and freeing failed instances keeps the process
  sound (the slave class keeps its reference count).
"""
from __future__ import annotations

import math

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

from fmu_harness import _COUNT, _LOG, logging_callbacks   # the one logger callback of the process
from mrcosim.build import all_specs
from mrcosim.physics import damper
from mrcosim.master.cosim import selector_choices
from mrcosim.spec import NOMINAL_INPUTS, selector_code

SPECS = all_specs()
ERROR, FATAL = 3, 4
STEP = 1e-3


@pytest.fixture(scope="module")
def unzipped(fmu_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("unzipped")
    out = {}
    for name in SPECS:
        path = fmu_dir / f"{name}.fmu"
        out[name] = (read_model_description(str(path)), extract(str(path), unzipdir=str(root / name)))
    return out


class Instance:
    """One FMU instance; ``messages`` are the (status, text) pairs it logged."""

    def __init__(self, unzipped, name: str, label: str = "under_test"):
        self.md, directory = unzipped[name]
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.choices = selector_choices(self.md)   # a selector is set by its name, as the master does
        self.instance_name = f"{label}_{next(_COUNT)}"   # unique: messages are routed by it
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=directory,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=self.instance_name)
        self._callbacks = logging_callbacks()
        self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        self.fmu.setupExperiment(startTime=0.0)

    @property
    def messages(self) -> list[tuple[int, str]]:
        return [(status, text) for who, status, _, text in _LOG if who == self.instance_name]

    def set(self, **values):
        for name, value in values.items():
            setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
                      "String": self.fmu.setString}[self.types[name]]
            if isinstance(value, str) and name in self.choices:
                value = selector_code(name, self.choices[name], value)
            setter([self.vr[name]], [value])

    def initialize(self, **values):
        self.set(**values)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def outputs(self) -> dict:
        names = [v.name for v in self.md.modelVariables if v.causality == "output"]
        return dict(zip(names, self.fmu.getReal([self.vr[n] for n in names])))

    def logged(self, *words) -> list[str]:
        return [text for _, text in self.messages if all(w in text for w in words)]

    def close(self, terminate: bool = True):
        if terminate:
            self.fmu.terminate()
        self.fmu.freeInstance()


GOOD_INPUTS = NOMINAL_INPUTS   # finite inputs of a normal step for each FMU with inputs (mrcosim.spec)
NON_FINITE_CASES = [(name, var.name, value)
                    for name in sorted(SPECS) for var in SPECS[name].by_causality("input")
                    for value in (math.nan, math.inf)]


def test_every_fmu_with_inputs_has_good_inputs_here():
    assert sorted(GOOD_INPUTS) == sorted(n for n in SPECS if SPECS[n].by_causality("input"))


@pytest.mark.parametrize("name,variable,value", NON_FINITE_CASES,
                         ids=[f"{n}.{v}={x}" for n, v, x in NON_FINITE_CASES])
def test_non_finite_input_refuses_the_step_and_names_variable_and_time(unzipped, name, variable, value):
    inst = Instance(unzipped, name)
    try:
        inst.initialize(**GOOD_INPUTS[name])
        inst.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=STEP)
        before = inst.outputs()
        inst.set(**{variable: value})
        with pytest.raises(FMICallException) as info:
            inst.fmu.doStep(currentCommunicationPoint=STEP, communicationStepSize=STEP)
        assert info.value.status == ERROR
        named = inst.logged(f"'{variable}'", repr(value), f"t = {STEP:.9g} s")
        assert named, inst.messages
        after = inst.outputs()   # the getters stay allowed in the error state
        assert all(math.isfinite(v) for v in after.values()), after
        assert after == before   # nothing advanced, nothing half-computed
        with pytest.raises(FMICallException) as again:   # error state: no further step, even with good inputs
            inst.fmu.doStep(currentCommunicationPoint=STEP, communicationStepSize=STEP)
        assert again.value.status == ERROR
        assert inst.logged("fmi2DoStep", "illegal call sequence", "state error"), inst.messages
        inst.fmu.reset()
        inst.fmu.setupExperiment(startTime=0.0)
        inst.initialize(**GOOD_INPUTS[name])
        inst.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=STEP)   # runs again after reset
        assert inst.outputs() == before
    finally:
        inst.close()


# ------------------------------------------------------------------ current clamp

X, V = 0.002, 0.05   # m, m/s


def _tanh_force(current: float) -> float:
    model = damper.make_damper("tanh", damper.default_parameters("tanh"))
    return model.force([], X, V, current)


@pytest.mark.parametrize("commanded,clamped", [(0.5, 0.3), (-0.1, 0.0), (1e6, 0.3)],
                         ids=["0.5A", "-0.1A", "1e6A"])
def test_out_of_range_current_is_clamped_to_the_force_at_the_limit(unzipped, commanded, clamped):
    inst = Instance(unzipped, "Damper")
    try:
        inst.initialize(suspension_deflection=X, suspension_velocity=V, current=commanded)
        inst.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=STEP)
        out = inst.outputs()
        assert out["applied_current"] == clamped
        assert out["damper_force"] == pytest.approx(_tanh_force(clamped), rel=1e-14)
        assert out["damper_force"] != pytest.approx(_tanh_force(commanded), rel=1e-6)
    finally:
        inst.close()


def test_clamping_is_logged_once_per_instance(unzipped):
    first, second = Instance(unzipped, "Damper", "first"), Instance(unzipped, "Damper", "second")
    try:
        for inst in (first, second):
            inst.initialize(suspension_deflection=X, suspension_velocity=V, current=0.0)
        t = 0.0
        for current in (0.5, 0.6, -0.1, 0.2, 0.7):   # several out-of-range values, several steps each
            for inst in (first, second):
                inst.set(current=current)
            for _ in range(3):
                for inst in (first, second):
                    inst.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
                    inst.outputs()
                t += STEP
        for inst in (first, second):
            clamps = inst.logged("clamped")
            assert len(clamps) == 1, inst.messages
            assert f"'{inst.instance_name}'" in clamps[0] and "0.5" in clamps[0]
    finally:
        first.close()
        second.close()


def test_current_inside_the_range_is_not_logged(unzipped):
    inst = Instance(unzipped, "Damper")
    try:
        inst.initialize(suspension_deflection=X, suspension_velocity=V, current=0.3)
        inst.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=STEP)
        assert inst.outputs()["damper_force"] == pytest.approx(_tanh_force(0.3), rel=1e-14)
        assert inst.logged("clamped") == []
    finally:
        inst.close()


# ------------------------------------------------------------------ invalid parameters

INVALID_PARAMETERS = [
    ("Vehicle", {"ms": -1.0}, ("'ms'", "-1.0")),
    # a selector's code out of range (spec.SELECTOR_TYPE): a name the FMU cannot take is refused by the
    # master before it reaches an FMU (tests/test_master.py)
    ("Road", {"roughness_class": 9}, ("parameter 'roughness_class' = 9 is not one of", "8 = H")),
    ("Road", {"profile": 0}, ("parameter 'profile' = 0 is not one of", "1 = iso8608")),
    ("Damper", {"variant": 5}, ("parameter 'variant' = 5", "4 = linear")),
    ("Damper", {"variant": "linear", "linear.c": -1.0}, ("'linear.c'", "-1.0")),
    ("Controller", {"variant": -1}, ("parameter 'variant' = -1", "9 = sh_add")),
    ("Controller", {"fuzzy.rule_pb_pb": 4}, ("parameter 'fuzzy.rule_pb_pb' = 4", "1 = S, 2 = M, 3 = H")),
]


@pytest.mark.parametrize("name,parameters,words", INVALID_PARAMETERS,
                         ids=[f"{n}:{','.join(f'{k}={v}' for k, v in p.items())}" for n, p, _ in INVALID_PARAMETERS])
def test_invalid_parameter_fails_at_exit_initialization_naming_it(unzipped, name, parameters, words):
    inst = Instance(unzipped, name)
    try:
        inst.set(**parameters)              # setting is accepted: values are checked at initialization
        inst.fmu.enterInitializationMode()
        with pytest.raises(FMICallException) as info:
            inst.fmu.exitInitializationMode()
        assert info.value.status == ERROR
        named = [text for status, text in inst.messages
                 if status == ERROR and all(w in text for w in words)]
        assert named, inst.messages
        assert not [text for status, text in inst.messages if status == FATAL], inst.messages
        inst.fmu.reset()                    # a fresh slave with the default parameters
        inst.fmu.setupExperiment(startTime=0.0)
        inst.initialize(**GOOD_INPUTS.get(name, {}))
        inst.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=STEP)
        assert all(math.isfinite(v) for v in inst.outputs().values())
    finally:
        inst.close()


def test_a_percent_sign_in_a_message_reaches_the_host_unchanged(unzipped):
    # The host's logger formats the message like printf (fmpy's proxy does); pythonfmu passes the
    # text as the format, so "%d" printed a stray integer. The guard doubles every '%'.
    inst = Instance(unzipped, "Road")
    try:
        inst.set(**{"profile": "csv", "csv.file": "50%d.csv"})
        inst.fmu.enterInitializationMode()
        with pytest.raises(FMICallException):
            inst.fmu.exitInitializationMode()
        assert inst.logged("50%d.csv"), inst.messages
    finally:
        inst.close(terminate=False)   # the error state allows no fmi2Terminate


_FAILED_INSTANCES_SCRIPT = """
import gc, sys
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
directory, then = sys.argv[1], sys.argv[2]
md = read_model_description(directory)
vr = {v.name: v.valueReference for v in md.modelVariables}

def instance(k):
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=directory, modelIdentifier="Road", instanceName=f"r{k}")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    return fmu

def run(fmu):
    fmu.enterInitializationMode(); fmu.exitInitializationMode()
    fmu.doStep(0.0, 1e-3)
    return fmu.getReal([vr["road_height"], vr["distance"]])

fmu = instance(0)
reference = run(fmu)
fmu.terminate(); fmu.freeInstance()
module = open(directory + "/resources/slavemodule.txt").read().strip()
cls = getattr(sys.modules[module], "Road")
gc.collect()
# pythonfmu's class lookup keeps one reference to the class per fmi2Instantiate (a list of its MRO it
# never releases; mrcosim.fmi_slave): measured on a good instance, it is the allowance per instance
start = sys.getrefcount(cls)
fmu = instance(9)
run(fmu)
fmu.terminate(); fmu.freeInstance()
gc.collect()
before = sys.getrefcount(cls)
per_instance = before - start
for k in range(1, 4):
    fmu = instance(k)
    fmu.setInteger([vr["roughness_class"]], [9])
    fmu.enterInitializationMode()
    try:
        fmu.exitInitializationMode()
    except FMICallException as exc:
        assert exc.status == 3, exc.status
    else:
        raise SystemExit("exitInitializationMode accepted roughness_class 9")
    if then == "reset":
        fmu.reset()
        fmu.setupExperiment(startTime=0.0)
        assert run(fmu) == reference, "the reset instance differs from a fresh one"
        fmu.terminate()
    fmu.freeInstance()
    gc.collect()
print(before + 3 * per_instance, sys.getrefcount(cls))
"""


@pytest.mark.parametrize("then", ["free", "reset"])
def test_failed_instances_are_freed_or_reset_and_the_process_stays_sound(unzipped, tmp_path, then):
    # pythonfmu 0.7.0 releases the slave class, instance and log queue twice after a Python exception
    # (see mrcosim.fmi_slave); uncompensated, the class loses a reference per failed instance and the
    # process crashes in the garbage collector, and fmi2Reset would release the instance a third time.
    # A subprocess, so a crash is a failure, not the end.
    import subprocess
    import sys
    script = tmp_path / "failed_instances.py"
    script.write_text(_FAILED_INSTANCES_SCRIPT, encoding="utf-8")
    done = subprocess.run([sys.executable, str(script), str(unzipped["Road"][1]), then], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    before, after = map(int, done.stdout.splitlines()[-1].split())   # fmpy's default logger prints above
    assert after == before
