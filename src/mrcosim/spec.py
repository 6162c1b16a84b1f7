"""Declarative component specs: the single source of every FMU variable.

A component's ports are declared here; its parameters come from the named
parameter sets in ``models/`` (value, unit and description written once, in
TOML). From a spec derive: the FMU's registered variables and value
references (``mrcosim.fmi_slave``), its modelDescription.xml
(``mrcosim.build``), the README ports table, and the contract tests.

Plausibility bounds. An output port may declare ``plausible``: a bound on
|value| beyond which the run cannot be physical, so a master that sees it has
a numerically diverged coupling, not a result (``mrcosim.master.plausibility``
checks them as an observer and stops the run with "diverged at t = ...").
Bounds are generous on purpose: no physical run comes near them, and a
diverged one passes them within a few oscillations (it grows without
bound or settles at tens of g). Each is scaled by the component's parameters
where the physics gives a scale (g0 = 9.80665 m/s2):

- Vehicle body_acceleration: 10 g0. A passenger car body sees peaks of 1-2
  g0 on a severe pothole; 10 g0 is crash level, and a quarter car without
  bump stops says nothing trustworthy there. Measured margins: the largest
  peak of a shipped scenario is 6.8 g0 (on-off skyhook over the 50 mm bump of
  scenarios/bump.toml, its force jumps at every switch; the other laws stay
  below 3 g0); the unstable runs of that bump at 10 ms jacobi-transfer reach
  15-40 g0. A bound of 20 g0 let the diverged fuzzy run (peak 18 g0) pass.
  A scenario that means to go beyond (a curb strike) turns the checks off
  with ``experiment.check_plausibility = false``.
- Vehicle suspension_deflection: 3 static suspension deflections, 3*ms*g0/ks
  (192 mm for the Meng & Zhou car). Real wheel travel is about one static
  sag each way (bump and rebound stops); three is far past both stops.
- Vehicle tyre_deflection: 4 static tyre deflections, 4*(ms+mu)*g0/kt (96 mm
  for the Meng & Zhou car). Beyond one static deflection in extension the tyre
  has left the road (brief lift-off on a bump is physical, so not that one);
  compressed by four the tyre (section height about 100 mm, static deflection
  about 20-25 mm) is flat on its rim.
- Vehicle suspension_velocity: 10 m/s. Road inputs at 200 km/h over a
  50 mm bump give about 3 m/s; 10 m/s is a mechanical impossibility for a
  wheel on a road.

The damper force has no bound: it scales with the damper's size (a car MR
damper gives a few kN, a seismic one 200 kN) and no parameter states that
size; a diverged loop shows in the vehicle's bounds first.

Standard library only: this module is bundled into every FMU.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from .physics import actuator, control, damper, road, vehicle

# SI unit name (FMI/Modelica spelling) -> exponents of the SI base units.
UNITS: dict[str, dict[str, int]] = {
    "1": {},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "Hz": {"s": -1},
    "rad/s": {"s": -1, "rad": 1},
    "kg": {"kg": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N/m": {"kg": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "N.s/(m.A)": {"kg": 1, "s": -1, "A": -1},
    "N.s/(m.A2)": {"kg": 1, "s": -1, "A": -2},
    "N/(m.A)": {"kg": 1, "s": -2, "A": -1},
    "N/(m.A2)": {"kg": 1, "s": -2, "A": -2},
    "N/A": {"kg": 1, "m": 1, "s": -2, "A": -1},
    "N/A2": {"kg": 1, "m": 1, "s": -2, "A": -2},
    "s/m": {"s": 1, "m": -1},
    "m/(s.A)": {"m": 1, "s": -1, "A": -1},
    "m/(s.A2)": {"m": 1, "s": -1, "A": -2},
    "A": {"A": 1},
    "A/s": {"A": 1, "s": -1},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "V/s": {"kg": 1, "m": 2, "s": -4, "A": -1},
    "V/A": {"kg": 1, "m": 2, "s": -3, "A": -2},
    "1/V": {"kg": -1, "m": -2, "s": 3, "A": 1},
    "N.s/(m.V)": {"s": 2, "m": -2, "A": 1},
    "N/(m.V)": {"s": 1, "m": -2, "A": 1},
    "m-2": {"m": -2},
    "m3": {"m": 3},
    "m/m": {},
    "cycle/m": {"m": -1},
    "s/m2": {"s": 1, "m": -2},
    "1/m": {"m": -1},
    "s2/m": {"s": 2, "m": -1},
    "A.s/m": {"A": 1, "s": 1, "m": -1},
    "A.s2/m": {"A": 1, "s": 2, "m": -1},
}

REAL, INTEGER, BOOLEAN, STRING = "Real", "Integer", "Boolean", "String"

SELECTOR_TYPE = INTEGER
"""The FMI type of a selector (a String parameter of the physics that picks behaviour: a variant,
a profile, a roughness class, a fuzzy rule), code k = the k-th name of its choices (1-based, as a
Modelica enumeration counts). Measured (docs/exchange.md, "Selectors"): OMSimulator (both APIs),
ecos, libcosim and fmpy.ssp all apply an ssv:Integer binding to an Integer; an FMI Enumeration is
not applied by ecos or libcosim even from ssv:Integer, and an ssv:Enumeration binding is applied by
none of them (OMSimulator ignores it, ecos and fmpy refuse it, libcosim aborts). The one place that
says so: the modelDescription writer (``mrcosim.build``), the C tables, the Python slave and the
master take the type from here; an FMI 3.0 writer maps it as it maps INTEGER."""
G0 = 9.80665   # m/s2, standard gravity (the static loads of vehicle.QuarterCarParameters)


@dataclass(frozen=True)
class Plausible:
    """|value| <= bound(parameters) in every physical run (module docstring: the bounds and why).

    ``bound`` takes the component's parameters (name -> value, SI; every parameter present) and returns
    the bound in the port's unit; ``reason`` says what it is, for the divergence message.
    """
    bound: Callable[[dict], float]
    reason: str


@dataclass(frozen=True)
class Variable:
    name: str
    type: str
    causality: str            # "parameter" | "input" | "output"
    description: str
    unit: str | None = None   # Real variables only; None for Integer/String
    start: object = None
    depends_on: tuple[str, ...] = ()   # outputs: inputs with direct feedthrough
    exact_start: bool = False          # outputs: value known before initialization (initial="exact")
    plausible: "Plausible | None" = None   # outputs: bound of a physical run (module docstring)
    choices: tuple[str, ...] = ()      # selectors: the names of codes 1, 2, ... (SELECTOR_TYPE)

    @property
    def variability(self) -> str:
        if self.causality == "parameter":
            return "fixed"
        return "continuous" if self.type == REAL else "discrete"


@dataclass(frozen=True)
class State:
    """A continuous state of the component's Model Exchange interface (FMI 2.0 and 3.0).

    ``name`` is an output port of the spec (the Vehicle's states are its outputs) or, when
    ``description`` is given, a local variable declared here (the Damper's internal states). Its
    derivative is the local variable ``der(<name>)`` in ``unit``/s (``derivative_name``,
    ``derivative_unit``): written down here once, never by hand elsewhere. ``nominal`` is its
    order of magnitude (fmi2GetNominalsOfContinuousStates; a host scales its absolute tolerance
    by it)."""
    name: str
    nominal: float = 1.0
    description: str = ""      # a local state only
    unit: str | None = None    # a local state only (a port's unit is the port's)

    @property
    def derivative_name(self) -> str:
        return f"der({self.name})"


DERIVATIVE_UNITS = {"m": "m/s", "m/s": "m/s2", "V": "V/s", "A": "A/s"}
"""The unit of d(x)/dt for a state in unit x (the derivative variables' units; UNITS names each)."""


@dataclass(frozen=True)
class ModelExchange:
    """What a component's Model Exchange interface needs beyond its co-simulation ports, declared once.

    ``states``: its continuous states in state-vector order (``State``), the maximum over its
    variants; ``states_note`` says which a variant uses (the others have derivative 0).
    ``sample_period``: a sampled component (the Controller) has time events every ``sample_period``
    seconds, a parameter declared here (name, default, description); co-simulation samples at each
    doStep instead. ``time_events``: what else makes time events, for the README and the notes.
    The FMU has no event indicators: every event of these components is a time event."""
    states: tuple[State, ...] = ()
    states_note: str = ""
    sample_period: "tuple[str, float, str] | None" = None
    time_events: str = ""


@dataclass(frozen=True)
class ComponentSpec:
    name: str                          # FMU model name and model identifier
    kind: str                          # "road" | "vehicle" | "damper" | "controller" | "actuator"
    description: str
    ports: tuple[Variable, ...]
    # Parameter declarations, key -> (default, unit, description), owned by the
    # physics module that reads them (a callable, so importing a spec is cheap).
    parameters: Callable[[], dict]
    variant_key: str | None = None     # String parameter that selects the variant
    variants: dict = field(default_factory=dict)   # variant -> description
    # Integer parameter key -> the name of the mrcosim.physics.limits bound that is its maximum
    # (both flavours refuse a larger value; the native one reads it from model_vars.h).
    parameter_limits: Callable[[], dict] = lambda: {}
    # String parameters of the physics that pick behaviour, key -> names in code order (SELECTOR_TYPE);
    # the FMU declares them as codes, the master and the slaves speak names.
    selectors: Callable[[], dict] = lambda: {}
    # Model Exchange: states, sample period, time events (ModelExchange); me_variables derive from it.
    me: ModelExchange = field(default_factory=ModelExchange)

    @property
    def variables(self) -> tuple[Variable, ...]:
        """Every variable in value-reference order: parameters, then inputs, then outputs."""
        params = []
        selectors = self.selectors()
        for key, (default, unit, description) in self.parameters().items():
            if isinstance(default, bool):
                raise TypeError(f"{self.name}: Boolean parameter '{key}' is not supported")
            if key in selectors:
                names = tuple(selectors[key])
                params.append(Variable(key, SELECTOR_TYPE, "parameter", f"{description} (codes: {codes_text(names)})",
                                       None, selector_code(key, names, default), choices=names))
            elif isinstance(default, str):
                params.append(Variable(key, STRING, "parameter", description, None, default))
            elif isinstance(default, int):
                params.append(Variable(key, INTEGER, "parameter", description, None, default))
            else:
                params.append(Variable(key, REAL, "parameter", description, unit, float(default)))
        inputs = [p for p in self.ports if p.causality == "input"]
        outputs = [p for p in self.ports if p.causality == "output"]
        return tuple(params + inputs + outputs)

    @property
    def me_variables(self) -> tuple[Variable, ...]:
        """The variables the native FMUs add for Model Exchange, after ``variables`` in value-reference
        order (so every co-simulation value reference stays): the sample-period parameter, the local
        states, then one derivative per state (``State.derivative_name``). The Python flavour
        (co-simulation only) has none of them."""
        ports = {v.name: v for v in self.variables}
        extra = []
        if self.me.sample_period:
            name, default, description = self.me.sample_period
            extra.append(Variable(name, REAL, "parameter", description, "s", float(default)))
        for state in self.me.states:
            if state.description:
                extra.append(Variable(state.name, REAL, "local", state.description, state.unit, 0.0))
        for state in self.me.states:
            unit = ports[state.name].unit if state.name in ports else state.unit
            extra.append(Variable(state.derivative_name, REAL, "local",
                                  f"Time derivative of {state.name} (Model Exchange)", DERIVATIVE_UNITS[unit], 0.0))
        return tuple(extra)

    @property
    def native_variables(self) -> tuple[Variable, ...]:
        """Every variable of a native FMU (both interfaces): ``variables`` then ``me_variables``."""
        return self.variables + self.me_variables

    def by_causality(self, causality: str) -> tuple[Variable, ...]:
        return tuple(v for v in self.variables if v.causality == causality)

    def defaults(self) -> dict:
        """Parameter -> default as the physics reads it (a selector by its name)."""
        return {v.name: v.choices[v.start - 1] if v.choices else v.start
                for v in self.variables if v.causality == "parameter"}


def codes_text(names) -> str:
    """'1 = tanh, 2 = bouc_wen, ...': the codes of a selector as the README and the messages show them."""
    return ", ".join(f"{k} = {name}" for k, name in enumerate(names, 1))


def selector_code(key: str, names, value) -> int:
    """The code of ``value`` (a name or a code) for selector ``key``; ValueError naming ``key`` otherwise."""
    names = tuple(names)
    if isinstance(value, str) and value in names:
        return names.index(value) + 1
    if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= len(names):
        return value
    raise ValueError(f"parameter '{key}' = {value!r} is not one of its names or codes ({codes_text(names)})")


def selector_name(key: str, names, value) -> str:
    """The name of ``value`` (a name or a code) for selector ``key``; ValueError naming ``key`` otherwise."""
    return tuple(names)[selector_code(key, names, value) - 1]


def _in(name, description, unit, start=0.0):
    return Variable(name, REAL, "input", description, unit, start)


def _out(name, description, unit, depends_on=(), exact_start=False, plausible=None):
    return Variable(name, REAL, "output", description, unit, 0.0, tuple(depends_on), exact_start, plausible)


# ---------------------------------------------------------------- components

ROAD = ComponentSpec(
    name="Road",
    kind="road",
    description="Road profile under a wheel travelling at constant speed: ISO 8608 random road "
                "(filtered white noise or sum of sinusoids), half-cosine bump, sinusoid or CSV playback.",
    ports=(
        _out("road_height", "Road height under the tyre, positive up", "m"),
        _out("road_velocity", "Time derivative of the road height (speed times profile slope)", "m/s"),
        _out("distance", "Distance travelled along the road", "m"),
    ),
    parameters=lambda: road.PARAMETERS,
    parameter_limits=lambda: road.PARAMETER_LIMITS,
    variant_key="profile",
    selectors=lambda: {"profile": road.PROFILES, "roughness_class": tuple(road.ROUGHNESS_CLASSES)},
    variants={
        "iso8608": "ISO 8608 random road, filtered white noise in the spatial domain (exact discretisation)",
        "iso8608_sines": "ISO 8608 random road as a sum of sinusoids with random phases",
        "bump": "single half-cosine bump (negative height: pothole)",
        "sine": "sinusoidal road",
        "csv": "playback of a measured profile, CSV with columns distance,height (m)",
    },
    me=ModelExchange(time_events="a function of time without states; time events where the profile has "
                                 "corners (a kink in the height, so a jump in road_velocity): the start and end "
                                 "of the bump, every point of a CSV profile and every grid node of the filtered "
                                 "ISO 8608 road (linear between nodes); none for the smooth sine and sum of sines"),
)

VEHICLE = ComponentSpec(
    name="Vehicle",
    kind="vehicle",
    description="Two-degree-of-freedom quarter car (Meng & Zhou 2019, eq. 10-11) integrated with "
                "RK4 sub-steps; displacements from static equilibrium.",
    ports=(
        _in("road_height", "Road height under the tyre", "m"),
        _in("road_velocity", "Road height rate, used for a first-order hold of the road within a step "
                             "(leave unconnected for a zero-order hold)", "m/s"),
        _in("damper_force", "Damper force Fd of eq. 10-11, acting against extension: F = c*(zs_d - zu_d) "
                            "for a linear damper", "N"),
        _in("damper_force_velocity_gradient",
            "dF/d(suspension velocity) from the damper, used to integrate the damper force "
            "implicitly within a step (0 = force held constant)", "N.s/m"),
        _out("body_displacement", "Sprung-mass displacement zs from static equilibrium", "m", exact_start=True),
        _out("body_velocity", "Sprung-mass velocity", "m/s", exact_start=True),
        _out("body_acceleration", "Sprung-mass acceleration (depends directly on the damper force input)",
             "m/s2", depends_on=("damper_force",),
             plausible=Plausible(lambda p: 10.0 * G0, "10 g0")),
        _out("wheel_displacement", "Unsprung-mass displacement zu from static equilibrium", "m", exact_start=True),
        _out("wheel_velocity", "Unsprung-mass velocity", "m/s", exact_start=True),
        _out("suspension_deflection", "Suspension deflection zs - zu (damper relative displacement)", "m",
             exact_start=True,
             plausible=Plausible(lambda p: 3.0 * p["ms"] * G0 / p["ks"], "3 static suspension deflections ms*g0/ks")),
        _out("suspension_velocity", "Suspension velocity zs_d - zu_d (damper relative velocity)", "m/s",
             exact_start=True, plausible=Plausible(lambda p: 10.0, "10 m/s")),
        _out("tyre_deflection", "Dynamic tyre deflection zu - zr (negative = tyre compressed further)", "m",
             depends_on=("road_height",),
             plausible=Plausible(lambda p: 4.0 * (p["ms"] + p["mu"]) * G0 / p["kt"],
                                 "4 static tyre deflections (ms+mu)*g0/kt")),
    ),
    parameters=lambda: vehicle.PARAMETERS,
    me=ModelExchange(
        states=(State("body_displacement", 0.01), State("body_velocity", 0.1),
                State("wheel_displacement", 0.01), State("wheel_velocity", 0.1)),
        states_note="the states are the outputs zs, vs, zu, vu; in Model Exchange the derivatives are eq. 10-11 "
                    "with the damper_force and road_height inputs as they are (road_velocity and "
                    "damper_force_velocity_gradient serve co-simulation's sub-stepping only)"),
)

_DAMPER_INPUTS = ("suspension_deflection", "suspension_velocity", "current")

DAMPER = ComponentSpec(
    name="Damper",
    kind="damper",
    description="MR damper: hyperbolic tangent model (Meng & Zhou 2019, eq. 3; default), Spencer "
                "modified Bouc-Wen, Bingham or linear passive, with an optional first-order current lag.",
    ports=(
        _in("suspension_deflection", "Damper relative displacement x = zs - zu", "m"),
        _in("suspension_velocity", "Damper relative velocity v = zs_d - zu_d", "m/s"),
        _in("current", "Commanded coil current; clamped to [0, current_max]", "A"),
        _out("damper_force", "Damper force F(x, v, I), positive in extension (resists v > 0)", "N",
             depends_on=_DAMPER_INPUTS),
        _out("damper_force_velocity_gradient",
             "dF/dv at the current operating point, for implicit coupling in the vehicle", "N.s/m",
             depends_on=_DAMPER_INPUTS),
        _out("applied_current", "Coil current the model uses: clamped and, with a lag, filtered", "A",
             depends_on=("current",)),
    ),
    parameters=lambda: damper.PARAMETERS,
    variant_key="variant",
    selectors=lambda: {"variant": tuple(damper.VARIANTS)},
    variants={
        "tanh": "hyperbolic tangent model, eq. 3, parameters quadratic in current (readings A and B in models/)",
        "bouc_wen": "Spencer et al. 1997 modified Bouc-Wen model (3 internal states)",
        "bingham": "Bingham plastic model F = c0*v + fc*sgn(v) + f0",
        "linear": "linear passive damper F = c*v (ignores the current)",
    },
    me=ModelExchange(
        states=(State("bouc_wen.z", 0.001, "Bouc-Wen hysteretic variable z (bouc_wen variant; else 0)", "m"),
                State("bouc_wen.y", 0.01, "Bouc-Wen internal displacement y (bouc_wen variant; else 0)", "m"),
                State("bouc_wen.u", 1.0, "Bouc-Wen filtered command voltage u (bouc_wen variant; else 0)", "V"),
                State("lag.i_eff", 0.1, "Effective coil current of the first-order current lag "
                                        "(lag.time_constant > 0; else 0)", "A")),
        states_note="the maximum over the variants: bouc_wen uses z, y, u; a lag (lag.time_constant > 0) adds "
                    "i_eff; tanh, bingham and linear without a lag have no states. An unused state stays 0 "
                    "with derivative 0"),
)

CONTROLLER = ComponentSpec(
    name="Controller",
    kind="controller",
    description="Semi-active MR damper controller: passive (constant current), fuzzy and improved fuzzy "
                "(Meng & Zhou 2019, Tables 2-3), skyhook on-off and continuous, groundhook, hybrid, ADD, SH-ADD. "
                "Output current clamped to [i_min, i_max].",
    ports=(
        _in("body_acceleration", "Sprung-mass acceleration zs_dd", "m/s2"),
        _in("body_velocity", "Sprung-mass velocity zs_d", "m/s"),
        _in("wheel_velocity", "Unsprung-mass velocity zu_d", "m/s"),
        _in("suspension_deflection", "Suspension deflection zs - zu", "m"),
        _in("suspension_velocity", "Suspension velocity zs_d - zu_d", "m/s"),
        _out("current", "Commanded damper coil current, in [i_min, i_max]: the law of the inputs set before the "
                        "last doStep (one sample of computation delay, no direct feedthrough; before the first "
                        "step the law at rest, every input 0)", "A"),
    ),
    parameters=lambda: control.PARAMETERS,
    variant_key="variant",
    selectors=lambda: {"variant": tuple(control.VARIANTS), "fuzzy.rule_pb_pb": control.CURRENT_SETS},
    variants=control.VARIANTS,
    me=ModelExchange(sample_period=(
        "sample_period", 0.001,
        "Model Exchange only: the law samples its inputs every sample_period s (time events from the start "
        "time; the output holds the previous sample's current, one sample of computation delay). "
        "Co-simulation samples at each doStep instead and ignores it")),
)

ACTUATOR = ComponentSpec(
    name="Actuator",
    kind="actuator",
    description="Damper test machine: sinusoidal relative displacement and a staircase of coil currents "
                "(Meng & Zhou 2019 section 3.1: 4 mm, 2 Hz, 0..0.3 A); drives the Damper FMU's ports.",
    ports=(
        _out("suspension_deflection", "Imposed damper displacement x(t) = amplitude*sin(2*pi*f*t)", "m"),
        _out("suspension_velocity", "Imposed damper velocity dx/dt", "m/s"),
        _out("current", "Coil current of the level being run", "A"),
    ),
    parameters=lambda: actuator.PARAMETERS,
    me=ModelExchange(time_events="a function of time without states; a time event at each change of current "
                                 "level"),
)

COMPONENTS = (ROAD, VEHICLE, DAMPER, CONTROLLER, ACTUATOR)

NOMINAL_INPUTS = {
    "Vehicle": {"road_height": 0.01, "road_velocity": 0.1, "damper_force": 80.0,
                "damper_force_velocity_gradient": 1500.0},
    "Damper": {"suspension_deflection": 0.002, "suspension_velocity": 0.05, "current": 0.2},
    "Controller": {"body_acceleration": 0.8, "body_velocity": 0.12, "wheel_velocity": -0.05,
                   "suspension_deflection": 0.004, "suspension_velocity": 0.17},
}
"""One finite, ordinary value of every input of each FMU that has inputs (SI, the ports' units): what a
test or a tool sets for a normal step (the bad-input tests, the sanitizer runs, the wine comparison)."""
