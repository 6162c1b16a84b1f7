"""Thin pythonfmu base class that turns a ComponentSpec into an FMI 2.0 slave.

Subclasses set ``spec`` and implement ``setup(params)`` (build the physics
object; raise ValueError naming a bad parameter), ``advance(t, h, inputs)``
(integrate over one communication step) and ``compute_outputs(inputs)``
(return the output dict for the current state and inputs). Everything FMI,
logging, input checking and value storage happens here, once.

Call-order guarantees this class adds on top of pythonfmu:
- parameters are validated in exit_initialization_mode; an invalid one
  makes it fail with a log message naming it (a refusal, below);
- a NaN or infinite input makes doStep fail (return False) with a message
  naming the variable and the communication point; nothing is propagated;
- outputs are computed lazily, once per change: doStep and a set input
  whose value changes mark them stale, and the first get of a stale output
  computes them all (``compute_outputs``) for the current state and inputs.
  A master that steps, sets inputs and then reads computes them once, not
  once after the step and again after the inputs; an FMU nobody reads
  computes nothing. Same values as computing them eagerly: compute_outputs
  is a function of state and inputs;
- an output that the computation makes NaN or infinite is never published:
  the get fails (fmi2Error behind the guard) with a message naming the
  output and the time, and the outputs keep their last finite values.

Statuses. pythonfmu 0.7.0 maps every Python exception to fmi2Fatal and a
False from do_step to fmi2Discard, and never passes the fmuGUID of
fmi2Instantiate to Python. On Linux the FMU's binary is the FMI 2.0 guard
(``native/fmi2_guard.c``, built by ``mrcosim.build``) in front of
pythonfmu's: it keeps the FMI state machine and checks value references,
types and the GUID itself, so those calls never reach Python, and it maps
the slave's answers to the standard's: a refused step (False, always
logged here first) is fmi2Error; a refusal (``FmuRefusal``, below) is
fmi2Error with the instance in the error state, from which fmi2Reset
re-creates this slave. Any other exception stays fmi2Fatal. The win64
binary is pythonfmu's alone and gives pythonfmu's statuses.

pythonfmu 0.7.0 defect worked around here: when a Python exception reaches
its C++ wrapper (``PySlaveInstance::handle_py_exception``), the wrapper drops
its references to the slave class, the slave instance and its log queue, and
its destructor (``fmi2FreeInstance``) drops them AGAIN (and ``fmi2Reset``
drops the instance and queue again before making a new one). Each object
loses one reference too many, live objects get freed, and the host process
crashes at a later garbage collection (seen as a segfault in the test suite
after a failed initialization was freed). Every exception this class raises
on purpose to the host is an ``FmuRefusal`` made by ``_refusal``, which logs
the reason (category ``REFUSAL_CATEGORY``, the guard's cue that the
instance is sound), then takes one extra reference to each of the three
objects for the wrapper's extra release to consume. (With a pythonfmu that
fixes the double release this leaks one failed instance.) The getters and
setters check the value references first for the same reason: pythonfmu's
own KeyError for an unknown value reference, or its TypeError for setting
an output, would reach the wrapper uncompensated. Behind the guard these
checks are a second line that is not reached; they stay for the win64
binary, and cost about 0.3 us per get/set call (a frozenset ``issuperset``
on the value references).
"""
from __future__ import annotations

import ctypes
import math
from pathlib import Path

from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.fmi2slave import Fmi2Slave
from pythonfmu.variables import Boolean, Integer, Real, String

from .physics.params import add_search_dir
from .spec import INTEGER, REAL, STRING, ComponentSpec, selector_name

_TYPES = {REAL: Real, INTEGER: Integer, STRING: String}
_CAUSALITY = {"parameter": Fmi2Causality.parameter, "input": Fmi2Causality.input,
              "output": Fmi2Causality.output}
_VARIABILITY = {"fixed": Fmi2Variability.fixed, "continuous": Fmi2Variability.continuous,
                "discrete": Fmi2Variability.discrete}
_Py_IncRef = ctypes.PYFUNCTYPE(None, ctypes.py_object)(("Py_IncRef", ctypes.pythonapi))


REFUSAL_CATEGORY = "mrcosimRefusal"   # the contract with native/fmi2_guard.c (REFUSAL_CATEGORY)


def _drop_repeated_path(folder: str) -> None:
    """pythonfmu inserts the resources folder at sys.path[0] at every fmi2Instantiate: keep one entry."""
    import sys
    while sys.path.count(folder) > 1:
        sys.path.remove(folder)


class FmuRefusal(Exception):
    """A call the slave refuses on purpose, raised to pythonfmu only through ``SpecSlave._refusal``.

    ``_refusal`` logs the reason with category REFUSAL_CATEGORY just before; pythonfmu flushes that
    message, then reports the exception as fmi2Fatal. The FMI 2.0 guard (native/fmi2_guard.c) sees
    the category and, since the Python objects were kept alive, returns fmi2Error instead and
    allows fmi2Reset.
    """


def _same(a, b) -> bool:
    """a and b are the same float, bit for bit (-0.0 is not 0.0; NaN is never the same)."""
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


class _OneClassPerModule(type(Fmi2Slave)):
    """Metaclass of SpecSlave: pythonfmu's class lookup runs the slave module again, and gets the class.

    pythonfmu 0.7.0's ``findClass`` (PySlaveInstance.cpp), run by every fmi2Instantiate, executes the
    slave module's source once more with the module's dict as globals and a fresh dict as locals, scans
    the classes defined there, then takes the class from the module. Three defects come with it: the
    class defined by that run stays alive (a list of its MRO is never released), so each instantiate
    leaks one more slave class with its methods (measured: about 8 KB per instantiate/free cycle, linear,
    ``tests/test_resources.py``); the module's dict, a borrowed reference, is released once per call
    (hidden today by the leaked methods, which hold it; without them it would be freed under the live
    module); and the resources folder is inserted into sys.path again each time.

    Here, a class statement run by that lookup (its frame has the module's dict as globals but other
    locals; an import runs with one dict) returns the class the import defined instead of building a
    new one, and takes the reference to the module's dict that ``findClass`` will drop. Each slave module
    defines one SpecSlave class (fmus/<Name>/slave.py), so it is one reference per call. What is left
    per instantiate is pythonfmu's: the MRO list and its repr strings, a few hundred bytes.
    """

    def __new__(mcls, name, bases, namespace, **kwargs):
        import sys
        caller = sys._getframe(1)
        module = sys.modules.get(namespace.get("__module__", ""))
        existing = getattr(module, name, None) if module is not None else None
        if isinstance(existing, mcls) and caller.f_globals is module.__dict__ \
                and caller.f_locals is not caller.f_globals:
            _Py_IncRef(module.__dict__)
            return existing
        return super().__new__(mcls, name, bases, namespace, **kwargs)


class SpecSlave(Fmi2Slave, metaclass=_OneClassPerModule):
    spec: ComponentSpec  # set by each FMU's slave class

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        if self.resources:
            _drop_repeated_path(str(self.resources))
        if self.resources:
            add_search_dir(Path(self.resources) / "models")
        self.modelName = self.spec.name
        self.description = self.spec.description
        self.author = "mrcosim"
        self.license = "MIT"
        self.version = "0.1.0"
        self.values: dict[str, object] = {}
        self._inputs = self.spec.by_causality("input")
        self._input_names = tuple(v.name for v in self._inputs)
        # spec.by_causality rebuilds every Variable from the parameter declarations: not in doStep
        self._output_names = tuple(v.name for v in self.spec.by_causality("output"))
        self._outputs_stale = True
        self._initialized = False
        self._time = 0.0
        self._stop_time = None
        self._started = False          # exit_initialization_mode succeeded once: start values are fixed
        self.starts_given: set[str] = set()
        for var in self.spec.variables:
            self.values[var.name] = var.start
            self.register_variable(_TYPES[var.type](
                var.name,
                causality=_CAUSALITY[var.causality],
                variability=_VARIABILITY[var.variability],
                description=var.description,
                initial=Fmi2Initial.exact if var.causality != "output" else None,
                getter=self._getter(var.name),
                setter=self._setter(var),
            ), nested=False)
        # value references a getter / setter of each type accepts (the check is a C-level issuperset)
        self._readable = {kind: frozenset(vr for vr, v in self.vars.items() if isinstance(v, kind))
                          for kind in (Real, Integer, Boolean, String)}
        self._writable = {kind: frozenset(vr for vr in vrs if self.vars[vr].setter is not None)
                          for kind, vrs in self._readable.items()}
        self._real_names = {vr: self.vars[vr].name for vr in self._readable[Real]}

    # ----------------------------------------------------------- accessors
    def _getter(self, name):
        def get():
            if self._outputs_stale and self._initialized:
                try:
                    self._refresh_outputs()
                except (ValueError, ArithmeticError) as exc:   # an answer (fmi2Error), not a fatal exception
                    raise self._refusal(f"outputs at t = {self._time:.9g} s cannot be computed: {exc}") from None
            return self.values[name]
        return get

    def _setter(self, var):
        if var.causality == "output":
            return self._start_setter(var.name) if var.exact_start else None
        name, is_input, is_parameter = var.name, var.causality == "input", var.causality == "parameter"

        def set_(value):
            if is_parameter and self._initialized:
                raise self._refusal(f"parameter '{name}' is fixed and cannot be changed after initialization")
            if is_input and not _same(value, self.values[name]):
                self._outputs_stale = True
            self.values[name] = value
        return set_

    def _start_setter(self, name):
        """An output with initial="exact" takes a start value before initialization (FMI 2.0 allows it in
        instantiated and initializationMode); the slave's ``setup`` starts from ``self.values`` and may
        refuse an inconsistent set (``self.starts_given`` names the outputs set)."""
        def set_start(value):
            if self._initialized or self._started:
                raise self._refusal(f"output '{name}' takes a start value only before fmi2ExitInitializationMode")
            self.values[name] = value
            self.starts_given.add(name)
        return set_start

    def _refresh_outputs(self):
        inputs = self._input_values()
        bad = [name for name, value in inputs.items() if not math.isfinite(value)]
        if bad:
            # Keep the last finite outputs rather than publish NaN; doStep refuses to go on.
            self.log(f"{self.spec.name} '{self.instance_name}': input '{bad[0]}' is {inputs[bad[0]]!r} "
                     f"at t = {self._time:.9g} s; outputs not updated", Fmi2Status.error)
            return
        try:
            outputs = self.compute_outputs(inputs)
        except ArithmeticError as exc:   # e.g. math.exp overflow on a diverged state: a refusal, not fatal
            raise self._refusal(f"outputs at t = {self._time:.9g} s failed: {exc}") from None
        for name in self._output_names:
            value = outputs[name]
            if not math.isfinite(value):
                raise self._refusal(f"output '{name}' became {value!r} at t = {self._time:.9g} s")
        self.values.update(outputs)
        self._outputs_stale = False

    def _input_values(self) -> dict:
        return {name: self.values[name] for name in self._input_names}

    def _refusal(self, message: str) -> "FmuRefusal":
        """An FmuRefusal to raise to the pythonfmu host, ``message`` logged at fmi2Error.

        Takes one extra reference to the slave class, the instance and its log queue for pythonfmu's
        extra release to consume (module doc). The only way an FmuRefusal is made.
        """
        text = message if message.startswith(f"{self.spec.name} '") else \
            f"{self.spec.name} '{self.instance_name}': {message}"
        self.log(text, Fmi2Status.error, REFUSAL_CATEGORY)
        for obj in (type(self), self, self.log_queue):
            _Py_IncRef(obj)
        return FmuRefusal(text)

    def _refuse_references(self, call: str, vrs, kind, setting: bool = False) -> None:
        """Raise the refusal for the first value reference in ``vrs`` that ``call`` cannot take."""
        for vr in vrs:
            var = self.vars.get(vr)
            if var is None or not isinstance(var, kind):
                what = "is not a variable" if var is None else f"is not a {kind.__name__} (it is '{var.name}')"
                raise self._refusal(f"{call}: value reference {vr} {what}; "
                                    f"valid value references: 0..{len(self.vars) - 1}")
            if setting and var.setter is None:
                raise self._refusal(f"{call}: value reference {vr} ('{var.name}') is an output and cannot be set")

    def get_real(self, vrs):
        if not self._readable[Real].issuperset(vrs):
            self._refuse_references("fmi2GetReal", vrs, Real)
        # What the per-variable getters return, with the stale check once per call, not per variable.
        if self._outputs_stale and self._initialized:
            self._refresh_outputs()
        values, names = self.values, self._real_names
        return [float(values[names[vr]]) for vr in vrs]

    def get_integer(self, vrs):
        if not self._readable[Integer].issuperset(vrs):
            self._refuse_references("fmi2GetInteger", vrs, Integer)
        return super().get_integer(vrs)

    def get_string(self, vrs):
        if not self._readable[String].issuperset(vrs):
            self._refuse_references("fmi2GetString", vrs, String)
        return super().get_string(vrs)

    def get_boolean(self, vrs):
        if not self._readable[Boolean].issuperset(vrs):
            self._refuse_references("fmi2GetBoolean", vrs, Boolean)
        return super().get_boolean(vrs)   # pragma: no cover - no Boolean variables today

    def set_real(self, vrs, values):
        if not self._writable[Real].issuperset(vrs):
            self._refuse_references("fmi2SetReal", vrs, Real, True)
        return super().set_real(vrs, values)

    def set_integer(self, vrs, values):
        if not self._writable[Integer].issuperset(vrs):
            self._refuse_references("fmi2SetInteger", vrs, Integer, True)
        return super().set_integer(vrs, values)

    def set_string(self, vrs, values):
        if not self._writable[String].issuperset(vrs):
            self._refuse_references("fmi2SetString", vrs, String, True)
        return super().set_string(vrs, values)

    def set_boolean(self, vrs, values):
        if not self._writable[Boolean].issuperset(vrs):
            self._refuse_references("fmi2SetBoolean", vrs, Boolean, True)
        return super().set_boolean(vrs, values)   # pragma: no cover - no Boolean variables today

    def _fail(self, message: str) -> bool:
        self.log(f"{self.spec.name} '{self.instance_name}': {message}", Fmi2Status.error)
        return False

    # ----------------------------------------------------------- FMI calls
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if not math.isfinite(start_time) or (stop_time is not None and not math.isfinite(stop_time)):
            raise self._refusal(f"fmi2SetupExperiment: start time {start_time!r} s and stop time {stop_time!r} s "
                                f"must be finite")
        self._time = float(start_time)
        self._stop_time = None if stop_time is None else float(stop_time)   # bounds work at setup (Road)

    def exit_initialization_mode(self):
        variables = self.spec.by_causality("parameter")
        params = {v.name: self.values[v.name] for v in variables}
        try:
            # a selector arrives as its code (spec.SELECTOR_TYPE); the physics reads the name
            selection = {v.name: selector_name(v.name, v.choices, params[v.name]) for v in variables if v.choices}
            if selection:
                self.log(f"{self.spec.name} '{self.instance_name}': selection: " + ", ".join(
                    f"{k} = {params[k]} ({name})" for k, name in selection.items()), Fmi2Status.ok)
            params.update(selection)
            self.setup(params)
            self._initialized = self._started = True
            self._refresh_outputs()
        except (ValueError, ArithmeticError) as exc:
            self._initialized = False
            # pythonfmu: fmi2Fatal; the guard in front of it: fmi2Error (an FmuRefusal). The log names it.
            raise self._refusal(f"invalid parameter: {exc}") from None

    def do_step(self, current_time, step_size):
        if not self._initialized:
            return self._fail("doStep called before successful initialization")
        inputs = self._input_values()
        for name, value in inputs.items():
            if not math.isfinite(value):
                return self._fail(f"input '{name}' is {value!r} at t = {current_time:.9g} s; step refused")
        if not (step_size > 0.0 and math.isfinite(step_size) and math.isfinite(current_time)):
            return self._fail(f"communication point {current_time!r} s and step size {step_size!r} s must be "
                              f"finite, the step size > 0; step refused")
        try:
            self.advance(current_time, step_size, inputs)
        except (ValueError, ArithmeticError) as exc:
            return self._fail(f"step from t = {current_time:.9g} s failed: {exc}")
        self._time = current_time + step_size
        self._outputs_stale = True   # computed when first read (module doc)
        return True

    def terminate(self):
        self._initialized = False

    # ------------------------------------------------------ subclass hooks
    def setup(self, params: dict) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def advance(self, t: float, h: float, inputs: dict) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def compute_outputs(self, inputs: dict) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError
