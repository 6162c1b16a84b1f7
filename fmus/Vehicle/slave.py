"""Vehicle FMU: the quarter car of mrcosim.physics.vehicle behind the VEHICLE spec."""
from mrcosim.fmi_slave import SpecSlave
from mrcosim.physics.vehicle import QuarterCar, QuarterCarParameters
from mrcosim.spec import VEHICLE


class Vehicle(SpecSlave):
    spec = VEHICLE

    STATES = ("body_displacement", "body_velocity", "wheel_displacement", "wheel_velocity")
    DERIVED = {"suspension_deflection": ("body_displacement", "wheel_displacement"),
               "suspension_velocity": ("body_velocity", "wheel_velocity")}

    def setup(self, params):
        # the states' start values (outputs with initial="exact", settable before initialization)
        x0 = [float(self.values[name]) for name in self.STATES]
        for name, (a, b) in self.DERIVED.items():
            if name in self.starts_given:
                implied = self.values[a] - self.values[b]
                if abs(self.values[name] - implied) > 1e-12 * max(1.0, abs(implied)):
                    raise ValueError(f"start value of '{name}' ({self.values[name]!r}) contradicts "
                                     f"{a} - {b} = {implied!r}; set the states {', '.join(self.STATES)}")
        self.car = QuarterCar(QuarterCarParameters.from_dict(params), params["max_internal_step"], x0)

    def advance(self, t, h, inputs):
        self.car.step(h, inputs["road_height"], inputs["road_velocity"], inputs["damper_force"],
                      inputs["damper_force_velocity_gradient"])

    def compute_outputs(self, inputs):
        return self.car.outputs(inputs["road_height"], inputs["damper_force"])
