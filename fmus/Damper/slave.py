"""Damper FMU: the MR damper models of mrcosim.physics.damper behind the DAMPER spec."""
import math

from pythonfmu.enums import Fmi2Status

from mrcosim.fmi_slave import SpecSlave
from mrcosim.physics.damper import make_damper
from mrcosim.physics.limits import substeps
from mrcosim.physics.vehicle import rk4_step
from mrcosim.spec import DAMPER


class Damper(SpecSlave):
    spec = DAMPER

    def setup(self, params):
        self.current_max = float(params["current_max"])
        if not (self.current_max > 0.0 and math.isfinite(self.current_max)):
            raise ValueError(f"damper parameter 'current_max' must be > 0 A, got {self.current_max!r}")
        self.max_internal_step = float(params["max_internal_step"])
        if not (self.max_internal_step > 0.0):
            raise ValueError(f"damper parameter 'max_internal_step' must be > 0 s, got {self.max_internal_step!r}")
        self.model = make_damper(params["variant"], params)
        self.clamp_logged = False
        self.state = self.model.initial_state(self.values["suspension_deflection"], self._clamped(0.0))

    def _clamped(self, current):
        clamped = min(max(current, 0.0), self.current_max)
        if clamped != current and not self.clamp_logged:
            self.clamp_logged = True
            self.log(f"Damper '{self.instance_name}': current {current!r} A at t = {self._time:.9g} s is "
                     f"outside [0, {self.current_max}] A and is clamped (logged once)", Fmi2Status.warning)
        return clamped

    def advance(self, t, h, inputs):
        if not self.model.n_states:
            return
        x0, v, current = inputs["suspension_deflection"], inputs["suspension_velocity"], \
            self._clamped(inputs["current"])
        n = substeps(h, self.max_internal_step, "damper step")   # bounded: limits.MAX_SUBSTEPS_PER_STEP
        sub = h / n
        model, state = self.model, self.state
        for i in range(n):
            base = x0 + v * i * sub
            state = rk4_step(state, sub, lambda tl, s, base=base: model.derivative(s, base + v * tl, v, current))
        self.state = state

    def compute_outputs(self, inputs):
        x, v = inputs["suspension_deflection"], inputs["suspension_velocity"]
        current = self._clamped(inputs["current"])
        return {"damper_force": self.model.force(self.state, x, v, current),
                "damper_force_velocity_gradient": self.model.force_velocity_gradient(self.state, x, v, current),
                "applied_current": self.model.effective_current(self.state, current)}
