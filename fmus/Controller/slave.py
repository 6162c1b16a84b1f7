"""Controller FMU: the semi-active control laws of mrcosim.physics.control behind the CONTROLLER spec.

A sampled controller with one sample of computation delay, as an ECU has: doStep reads the inputs of the
communication point and computes the current the FMU outputs from the end of that step on, so the output
never depends directly on an input (no algebraic loop through the vehicle and the damper for an importer
to solve). Before the first step the output is the law at rest (every input at its start value, 0).
"""
from mrcosim.fmi_slave import SpecSlave
from mrcosim.physics.control import ControllerInputs, make_controller
from mrcosim.spec import CONTROLLER

_AT_REST = {v.name: v.start for v in CONTROLLER.by_causality("input")}


class Controller(SpecSlave):
    spec = CONTROLLER

    def setup(self, params):
        params = dict(params)
        self.law = make_controller(params.pop("variant"), params)
        self.held = self.law.current(ControllerInputs(**_AT_REST))

    def advance(self, t, h, inputs):
        self.held = self.law.current(ControllerInputs(**inputs))

    def compute_outputs(self, inputs):
        return {"current": self.held}
