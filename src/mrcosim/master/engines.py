"""Engines: what steps a prepared run (``experiment.engine`` of a scenario, ``mrcosim run --engine``).

* ``"compiled"`` (default): the same ``CoSimulation`` and its plan, the macro steps
  executed in C (``mrcosim.master.cengine``); the Python master where it cannot load.
* ``"master"``: ``mrcosim.master.cosim.CoSimulation``, every FMI call
  of the coupling from Python through the planned ctypes calls (the readable reference).
* ``"container"``: fmpy's container FMU (Rust) around the run's own FMUs
  (``mrcosim.master.container``), built for the run in a scratch folder
  and stepped with ONE fmi2DoStep per macro step; the container steps the
  FMUs and transfers the connections itself, in the order of the run's
  coupling written into its connection list (``transfer_order``). Jacobi or
  sequential-transfer, single rate, no linear transformations, the
  ``product`` clock (the container's own: startTime + nSteps*fixedStepSize,
  each FMU stepped by fixedStepSize); anything else is refused before the
  first run starts.

Call order of ``ContainerRun`` (the CoSimulation interface that ``run_loop``,
the recorder and the plausibility checks use):

1. ``initialize()``: write the container FMU (every Real input and output of
   the nested FMUs exposed as ``Component.variable``, the case's values as
   start values), instantiate, setupExperiment, enter and exit
   initialization mode (the container transfers once, in initialization
   mode); for Jacobi, transfer once more through the exposed ports, in the
   same order, now with the FMUs' outputs after initialization: the
   master's propagate at t0.
2. per macro step: ``propagate()`` does nothing (the container's pass after
   the previous step was it); observers read through the container
   (``reader``, ``get``); ``step()``: one fmi2DoStep of the container.
3. ``terminate()``: free the container, remove its folder (also after errors).

So the container engine computes exactly what the master computes for the
same coupling, bit for bit (``tests/test_engines.py`` over every case of the
shipped quarter-car scenarios), and its accuracy against the monolithic
reference is the master's (docs/convergence.md); what changes is the cost of
a macro step (tools/bench.py: about a third of the master's with the
native FMUs). A nested FMU that fails makes the container's doStep fail: the
run stops with a CoSimulationError naming the container, the time and the
messages the FMUs logged through the container.
"""
from __future__ import annotations

import math
import shutil
from ctypes import c_double, c_uint
from pathlib import Path

from ..archive import scratch_dir
from .container import ContainerError, transfer_order, write_container
from .cosim import ConfigurationError, CoSimulation, CoSimulationError, Slave, _failure

CONTAINER_NAME = "container_fmu"   # the container's instance name (its log messages come under it)


class ContainerRun:
    """One run of a prepared CoSimulation inside fmpy's container FMU (module docstring)."""

    def __init__(self, cosim: CoSimulation, record: list[tuple[str, str]] = ()):
        self.cosim = cosim
        try:
            self.transfers = transfer_order(cosim)
        except ContainerError as exc:
            raise ConfigurationError(f"engine 'container': {exc}") from None
        if cosim.clock.kind != "product":   # after the coupling: a coupling the container cannot
            # carry is the first thing to change; then the clock (its FMUs step on its own, whatever we pass)
            raise ConfigurationError(f"engine 'container' cannot honour clock '{cosim.clock.kind}' "
                                     f"(experiment.clock): fmpy's container steps its FMUs from startTime + "
                                     f"nSteps*fixedStepSize by fixedStepSize, the 'product' clock; use engine "
                                     f"\"compiled\" or \"master\"")
        for comp, name in record:   # the container exposes the nested FMUs' Real inputs and outputs only
            var = cosim.slaves[comp].variable(name, "recorder") if comp in cosim.slaves else None
            if var is not None and (var.type != "Real" or var.causality not in ("input", "output")):
                raise ConfigurationError(f"engine 'container' records Real inputs and outputs only; "
                                         f"{comp}.{name} is a {var.causality} ({var.type})")
        self.container: Slave | None = None
        self._folder: str | None = None
        self.time = cosim.start_time
        self.steps_done = 0

    # what the recorder, the plausibility checks and run() read of a run: the CoSimulation's
    slaves = property(lambda self: self.cosim.slaves)
    parameters = property(lambda self: self.cosim.parameters)
    order = property(lambda self: self.cosim.order)
    loop_breaks = property(lambda self: self.cosim.loop_breaks)
    warnings = property(lambda self: self.cosim.warnings)
    coupling = property(lambda self: self.cosim.coupling)
    system = property(lambda self: self.cosim.system)
    start_time = property(lambda self: self.cosim.start_time)
    stop_time = property(lambda self: self.cosim.stop_time)
    step_size = property(lambda self: self.cosim.step_size)

    def plan(self) -> str:
        lines = [f"engine container (fmpy container FMU), coupling {self.coupling}, macro step "
                 f"{self.step_size:g} s: per macro step one doStep of the container, which steps "
                 f"{', '.join(self.slaves)} and then makes these {len(self.transfers)} transfers in order "
                 f"(get, then set):"]
        lines += [f"  {n:2d}. {src.name}.{out} -> {dst.name}.{inp}"
                  for n, (src, out, dst, inp) in enumerate(self.transfers, start=1)]
        if self.coupling == "jacobi":
            lines.append("  after exitInitializationMode the engine makes the same transfers once through the "
                         "container (the propagate at t0)")
        return "\n".join(lines)

    # ------------------------------------------------------------------ run
    def initialize(self):
        cosim = self.cosim
        self._folder = str(scratch_dir("mrcosim-container-"))   # names its owner: a kill -9's is removed later
        try:
            path = write_container(cosim, Path(self._folder) / "QuarterCar", step=cosim.step_size,
                                   stop=cosim.stop_time, ports=True, unpacked=True,
                                   description="mrcosim engine 'container': one run's FMUs in fmpy's container")
            self.container = slave = Slave(CONTAINER_NAME, path)
            slave.load()
            # logging off: with it on, the container logs every nested FMI call (48 messages a macro
            # step, half the cost of a step; its fmi2SetDebugLogging is not implemented). A failing FMU's
            # error still reaches the log (tests/test_engines.py).
            slave.instantiate(cosim.start_time, cosim.stop_time, logging_on=False)
            slave.call("enterInitializationMode", cosim.start_time, slave.fmu.enterInitializationMode)
            slave.call("exitInitializationMode", cosim.start_time, slave.fmu.exitInitializationMode)
            if cosim.coupling == "jacobi":
                for src, out, dst, inp in self.transfers:
                    source, target = [slave.vr[f"{src.name}.{out}"]], [slave.vr[f"{dst.name}.{inp}"]]
                    value = slave.call("getReal", self.time, lambda: slave.fmu.getReal(source))[0]
                    if not math.isfinite(value):
                        raise CoSimulationError(f"non-finite value {value!r} for input {dst.name}.{inp} from "
                                                f"{src.name} at t = {self.time:.9g} s", dst.name, self.time)
                    slave.call("setReal", self.time, lambda: slave.fmu.setReal(target, [value]))
            do_step, component, tail, _ = slave.fmu.raw_step()   # the container is FMI 2.0: no flags
            self._step = (do_step, component, c_double(cosim.step_size), tail)
        except Exception:
            self.terminate()
            raise

    def propagate(self):
        """Nothing: the container's transfer pass after the last step (or initialize) made the inputs
        consistent at t_k."""

    def step(self):
        do_step, component, h, tail = self._step
        mark = self.container.logged
        status = do_step(component, c_double(self.time), h, *tail)
        if status > 1:
            raise _failure(self.container, "doStep", status, self.time, mark)
        self.steps_done += 1
        self.time = self.start_time + self.steps_done * self.step_size

    def reader(self, component: str, names: list[str], values) -> tuple:
        slave = self.container
        n = len(names)
        return (*slave.fmu.raw_get((c_uint * n)(*(slave.vr[f"{component}.{name}"] for name in names)), values),
                slave)

    def observed_every(self, component: str) -> int:
        """Every macro step (``CoSimulation.observed_every``): the container engine is single-rate."""
        return 1

    def get(self, component: str, names: list[str]) -> list[float]:
        slave = self.container
        vrs = [slave.vr[f"{component}.{n}"] for n in names]
        return slave.call("getReal", self.time, lambda: slave.fmu.getReal(vrs))

    def terminate(self):
        if self.container is not None:
            self.container.free()
            self.container = None
        if self._folder is not None:
            shutil.rmtree(self._folder, ignore_errors=True)
            self._folder = None
