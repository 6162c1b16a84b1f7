"""One FMU for the whole quarter-car loop: fmpy's container FMU around our four FMUs.

``write_container(cosim, out, ...)`` writes, from a prepared run
(``mrcosim.master.run.prepare``; ``mrcosim.exchange.container.export_container``
does it for a scenario case), ``QuarterCar.fmu`` (FMI
2.0 co-simulation) holding Road, Vehicle, Damper and Controller, wired as the
scenario's SSD says, with the binary of ``fmpy.container_fmu`` (fmpy
0.3.32, Rust) as its implementation:

* ``resources/<Name>/``: each nested FMU, unpacked; ``resources/container.json``:
  the wiring (one connection per SSD connection, in SSD order) and the
  mapping of the container's variables to nested variables, in the format
  of fmpy's ``write_configuration`` (written here directly: for FMI 2.0
  nested FMUs fmpy's writer puts the connection type "Real", which the
  binary's reader does not accept; it expects "Float64");
* ``modelDescription.xml`` written here (units, descriptions, ModelStructure,
  a content GUID as in ``mrcosim.build``), modelIdentifier ``container_fmu``;
* binaries: fmpy's ``container_fmu`` for linux64 and win64, and for darwin64
  ONE universal dylib made here from fmpy's x86_64 and arm64 builds
  (``mrcosim.native.toolchain.write_fat_macho``), so an Apple-silicon host
  loads it natively.

Variables (value reference 0 is ``time``, as the binary requires):

* parameters ``Road.speed``, ``Road.seed``, ``Road.roughness_class``,
  ``Road.profile``, ``Vehicle.ms``/``mu``/``ks``/``kt``, ``Damper.variant``,
  ``Damper.current_max``, ``Controller.variant``, ``Controller.i_max``,
  ``Controller.passive.current``, the fuzzy and improved fuzzy gains
  (``k_velocity``, ``k_acceleration``), ``Controller.skyhook.c_sky``, plus
  every other parameter the case sets; each starts at the case's value (or
  the FMU default) and can be changed before initialization;
* outputs ``body_acceleration``, ``suspension_deflection``,
  ``tyre_deflection``, ``body_velocity``, ``road_height`` (Vehicle/Road),
  ``damper_force``, ``applied_current`` (Damper) and ``current`` (the
  Controller's command).

Coupling semantics of the container (its ``lib.rs``): at exitInitializationMode
it transfers every connection once, in file order (get the source output, set
the destination input; the outputs are the nested FMUs' initialization-mode
values), then exits initialization for all; each doStep steps every nested
FMU with a fixed step (the container's ``fixedStepSize``, here the
scenario's step), then transfers the connections one by one in file order,
so a direct-feedthrough output read late in the pass already reflects inputs
set earlier in it; the nested FMUs get the communication points t0 + k*h.

The file's connection list is therefore a program: ``transfer_order`` writes
the scenario's coupling into it.

* ``coupling = "sequential-transfer"``: the SSD's connections in SSD order;
  the container then reproduces ``mrcosim.master``'s sequential-transfer
  value for value, from the first step on (``tests/test_exchange.py``).
* ``coupling = "jacobi"`` (the default): the master's Jacobi propagate
  (``mrcosim.master.cosim``, call order 3a) flattened to one connection per
  value, in the master's order, a connection appearing again where the
  master sets an input twice (the loop break: 16 transfers for the 12
  connections of the quarter car). The pass after each step is then the
  master's propagate at t_k+1, so every step after the first is the
  master's Jacobi step. The first step is not: the container's pass at
  exitInitializationMode reads the nested FMUs' initialization-mode outputs
  (their start values), so the first step sees, say, the Controller's
  current 0 A and the Damper's force at rest. ``mrcosim.master.engines``
  (``engine = "container"``) also exposes every connected input and output
  and repeats the pass once after exitInitializationMode; that container is
  the master's Jacobi bit for bit (``tests/test_engines.py``).

The container's communication step must be a multiple of the fixed step.

The nested FMUs are whichever flavour ``fmu_dir`` holds (``mrcosim build
--kind native|python``). Built from native FMUs the container needs no
Python at all: fmpy's container binary is Rust (no libpython; its Linux
build needs glibc 2.34 and libgcc_s, which every glibc distribution ships),
the nested binaries are C, and ``needsExecutionTool`` is "false"
(tests/test_native_container.py checks every binary's imports and runs it
in the C host). Built from Python FMUs, the importing machine needs their
CPython (docs/exchange.md) and ``needsExecutionTool`` is "true"; each nested
FMU carries its Python modules under names unique to its content
(``mrcosim.build``), so the four coexist in one process.
"""
from __future__ import annotations

import hashlib
import io
import json
import uuid
import zipfile
from pathlib import Path
from xml.etree.ElementTree import Element, SubElement, indent, tostring

from .. import __version__
from ..spec import UNITS, selector_code

MODEL_NAME = "QuarterCar"
MODEL_IDENTIFIER = "container_fmu"
GUID_NAMESPACE = uuid.UUID("6f1c1b52-3d0e-4d55-9a57-6d7263736d01")
ZIP_DATE = (1980, 1, 1, 0, 0, 0)
PARAMETERS = {   # component -> parameters always exposed (besides those the case sets)
    "Road": ("profile", "roughness_class", "speed", "seed"),
    "Vehicle": ("ms", "mu", "ks", "kt"),
    "Damper": ("variant", "current_max"),
    "Controller": ("variant", "i_max", "passive.current", "fuzzy.k_velocity", "fuzzy.k_acceleration",
                   "improved_fuzzy.k_velocity", "improved_fuzzy.k_acceleration", "skyhook.c_sky"),
}
OUTPUTS = (  # container output -> (component, variable)
    ("body_acceleration", "Vehicle", "body_acceleration"),
    ("suspension_deflection", "Vehicle", "suspension_deflection"),
    ("tyre_deflection", "Vehicle", "tyre_deflection"),
    ("body_velocity", "Vehicle", "body_velocity"),
    ("road_height", "Road", "road_height"),
    ("damper_force", "Damper", "damper_force"),
    ("applied_current", "Damper", "applied_current"),
    ("current", "Controller", "current"),
)
_JSON_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}


class ContainerError(ValueError):
    """The container cannot be built from this scenario case."""


def _binaries(platforms=("linux64", "win64", "darwin64"), required=("linux64",)) -> dict[str, bytes]:
    """fmpy's container binaries of ``platforms`` (FMI platform folders); a ``required`` one missing is an
    error. darwin64 is one universal dylib made from fmpy's two macOS builds."""
    import fmpy.container_fmu as cf
    from ..native.toolchain import write_fat_macho
    src = Path(cf.__file__).parent / "binaries"
    out = {}
    for tuple_, fmi2, lib in (("x86_64-linux", "linux64", "container_fmu.so"),
                              ("x86_64-windows", "win64", "container_fmu.dll")):
        path = src / tuple_ / lib
        if fmi2 in platforms and path.is_file():
            out[f"binaries/{fmi2}/{lib}"] = path.read_bytes()
    slices = [src / t / "container_fmu.dylib" for t in ("x86_64-darwin", "aarch64-darwin")]
    present = [p.read_bytes() for p in slices if "darwin64" in platforms and p.is_file()]
    if len(present) == 2:
        out["binaries/darwin64/container_fmu.dylib"] = write_fat_macho(present)
    elif present:
        out["binaries/darwin64/container_fmu.dylib"] = present[0]
    for fmi2 in required:
        if not any(name.startswith(f"binaries/{fmi2}/") for name in out):
            raise ContainerError(f"fmpy's container binary for {fmi2} is missing in {src}")
    return out


def _fmt(var, value) -> str:
    if var.type == "Real":
        return repr(float(value))
    if var.type == "Boolean":
        return "true" if value else "false"
    return str(int(value)) if var.type == "Integer" else str(value)


def _binary_platform(name: str) -> str | None:
    """The FMI platform folder of an archive entry under ``binaries/`` (the container's or a nested FMU's);
    None for any other entry."""
    parts = name.split("/")
    return next((parts[i + 1] for i, part in enumerate(parts[:-2]) if part == "binaries"), None)


def transfer_order(cosim) -> list[tuple]:
    """The container's connection list for the run's coupling (module docstring): one
    (source slave, output name, destination slave, input name) per transfer, in order."""
    coupling = cosim.coupling
    newer = sorted(n for n, s in cosim.slaves.items() if s.md.fmiVersion != "2.0")
    if newer:   # the container's modelDescription and configuration are written for FMI 2.0 nested FMUs
        raise ContainerError(f"the container holds FMI 2.0 FMUs only; {', '.join(newer)} "
                             f"{'is' if len(newer) == 1 else 'are'} FMI {cosim.slaves[newer[0]].md.fmiVersion}")
    if coupling not in ("jacobi", "sequential-transfer"):
        raise ContainerError(f"coupling '{coupling}' cannot be written into the container; it does "
                             f"'jacobi' or 'sequential-transfer'")
    multiples = sorted(n for n, s in cosim.slaves.items() if s.step_multiple != 1)
    if multiples:
        raise ContainerError(f"the container is single-rate: step multiple of {', '.join(multiples)} is not 1")
    for conn in cosim.system.connections:
        if conn.factor is not None or conn.offset is not None:
            raise ContainerError(f"connection {conn}: the container FMU has no linear transformations")
    if coupling == "sequential-transfer":
        return [(cosim.slaves[c.start_element], c.start_connector, cosim.slaves[c.end_element], c.end_connector)
                for c in cosim.system.connections]
    from .cosim import _naive
    propagate, _, _ = _naive(cosim, 0)   # the calls as the coupling defines them, one get/set pair per link
    return [(slot.slave, slot.name, call.slave, name)
            for call in propagate if call.kind == "setReal" for _, name, slot, _ in call.inputs]


def _variables(cosim, case_values: dict, ports: bool = False) -> list[dict]:
    """Container variables in value-reference order (1...): parameters, then outputs (the loop's
    OUTPUTS under their short names). ``ports``: instead of OUTPUTS, every input and output of every
    nested FMU, named ``Component.variable`` (the engine's container, mrcosim.master.engines)."""
    out = []
    for comp in () if ports else ("Road", "Vehicle", "Damper", "Controller"):   # the exported loop's OUTPUTS
        if comp not in cosim.slaves:
            raise ContainerError(f"the container needs a component '{comp}'; the system has {sorted(cosim.slaves)}")
    for comp, slave in cosim.slaves.items():
        values = case_values.get(comp, {})
        names = list(PARAMETERS.get(comp, ())) + [n for n in values if n not in PARAMETERS.get(comp, ())]
        for name in names:
            var = slave.variable(name, "container parameter")
            if var.causality != "parameter":
                continue   # an input given a start value by the case: stays the nested FMU's business
            value = values.get(name, var.start)
            if name in slave.choices and name in values:   # the case names a selector: its Integer code
                value = selector_code(name, slave.choices[name], value)
            out.append({"name": f"{comp}.{name}", "causality": "parameter", "component": comp, "var": var,
                        "start": _fmt(var, value),
                        "description": f"{comp}: {var.description}"})
    if ports:
        for causality in ("input", "output"):
            for comp, slave in cosim.slaves.items():
                for var in slave.md.modelVariables:
                    if var.causality == causality and var.type == "Real":
                        given = case_values.get(comp, {}).get(var.name, var.start)
                        start = _fmt(var, given) if causality == "input" else None
                        out.append({"name": f"{comp}.{var.name}", "causality": causality, "component": comp,
                                    "var": var, "start": start, "description": f"{comp}: {var.description}"})
        return out
    for name, comp, vname in OUTPUTS:
        var = cosim.slaves[comp].variable(vname, "container output")
        out.append({"name": name, "causality": "output", "component": comp, "var": var, "start": None,
                    "description": f"{comp}.{vname}: {var.description}"})
    return out


def _model_description(variables: list[dict], guid: str, step: float, stop: float, description: str,
                       needs_execution_tool: bool = True) -> bytes:
    root = Element("fmiModelDescription", {
        "fmiVersion": "2.0", "modelName": MODEL_NAME, "guid": "{" + guid + "}", "description": description,
        "author": "mrcosim", "version": __version__, "license": "MIT",
        "generationTool": f"mrcosim {__version__} (fmpy container_fmu)",
        "variableNamingConvention": "structured", "numberOfEventIndicators": "0"})
    SubElement(root, "CoSimulation", {
        "modelIdentifier": MODEL_IDENTIFIER, "needsExecutionTool": "true" if needs_execution_tool else "false",
        "canHandleVariableCommunicationStepSize": "true", "canInterpolateInputs": "false",
        "maxOutputDerivativeOrder": "0", "canRunAsynchronuously": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false", "canNotUseMemoryManagementFunctions": "true",
        "canGetAndSetFMUstate": "false", "canSerializeFMUstate": "false"})
    units = sorted({v["var"].unit for v in variables if v["var"].unit} | ({"s"} if "s" in UNITS else set()))
    unit_defs = SubElement(root, "UnitDefinitions")
    for unit in units:
        SubElement(SubElement(unit_defs, "Unit", {"name": unit}), "BaseUnit",
                   {k: str(e) for k, e in UNITS.get(unit, {}).items()})
    SubElement(root, "DefaultExperiment", {"startTime": "0.0", "stopTime": repr(float(stop)),
                                           "stepSize": repr(float(step))})
    mvars = SubElement(root, "ModelVariables")
    sv = SubElement(mvars, "ScalarVariable", {"name": "time", "valueReference": "0", "causality": "independent",
                                              "variability": "continuous", "description": "Simulation time"})
    SubElement(sv, "Real", {"unit": "s"} if "s" in UNITS else {})
    outputs = []
    for vr, v in enumerate(variables, start=1):
        attrs = {"name": v["name"], "valueReference": str(vr), "description": v["description"],
                 "causality": v["causality"]}
        if v["causality"] == "parameter":
            attrs.update(variability="fixed", initial="exact")
        elif v["causality"] == "input":
            attrs.update(variability="continuous")
        else:
            attrs.update(variability="continuous", initial="calculated")
            outputs.append(vr + 1)   # ModelStructure index: 1-based position in ModelVariables
        el = SubElement(mvars, "ScalarVariable", attrs)
        type_attrs = {}
        if v["var"].unit:
            type_attrs["unit"] = v["var"].unit
        if v["start"] is not None:
            type_attrs["start"] = v["start"]
        SubElement(el, v["var"].type, type_attrs)
    structure = SubElement(root, "ModelStructure")
    outs = SubElement(structure, "Outputs")
    for index in outputs:
        SubElement(outs, "Unknown", {"index": str(index), "dependencies": ""})
    init = SubElement(structure, "InitialUnknowns")
    for index in outputs:
        SubElement(init, "Unknown", {"index": str(index)})
    indent(root, space="  ")
    return tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


def _configuration(cosim, variables: list[dict], guid: str, step: float) -> bytes:
    import fmpy.container_fmu as cf
    names = list(cosim.slaves)
    components = [{"fmiMajorVersion": "2", "name": n, "instantiationToken": cosim.slaves[n].md.guid,
                   "modelIdentifier": cosim.slaves[n].md.coSimulation.modelIdentifier, "path": n} for n in names]
    variables_json = []
    for v in variables:
        entry = {"variableType": _JSON_TYPES[v["var"].type],
                 "mappings": [[names.index(v["component"]), v["var"].valueReference]]}
        if v["start"] is not None:
            entry["start"] = [v["start"]]
        variables_json.append(entry)
    connections = []
    for src, out_name, dst, in_name in transfer_order(cosim):
        out, inp = src.var[out_name], dst.var[in_name]
        connections.append({"variableType": _JSON_TYPES[out.type], "srcComponent": names.index(src.name),
                            "dstComponent": names.index(dst.name), "srcValueReferences": [out.valueReference],
                            "dstValueReferences": [inp.valueReference], "size": 1})
    data = {"containerVersion": cf.__version__, "instantiationToken": "{" + guid + "}", "fixedStepSize": step,
            "parallelDoStep": False, "components": components, "variables": variables_json,
            "connections": connections}
    return (json.dumps(data, indent=2) + "\n").encode()


def write_container(cosim, out, *, step: float, stop: float, description: str, ports: bool = False,
                    unpacked: bool = False) -> Path:
    """The container FMU of one prepared run (``mrcosim.master.run.prepare``): its FMUs, its parameter
    values, its coupling as the connection list (``transfer_order``); ``ports``: see ``_variables``.
    ``unpacked``: ``out`` is a new folder holding the FMU's files, as an importer unpacks them, with the
    binaries of this machine's platform only (the engine's container, written for each run: no
    compression, no extraction, and a third of the bytes)."""
    from fmpy import platform as this_platform
    platforms = (this_platform,) if unpacked else ("linux64", "win64", "darwin64")
    variables = _variables(cosim, cosim.parameters, ports)
    files: dict[str, bytes] = _binaries(platforms, required=platforms if unpacked else ("linux64",))
    for name, slave in cosim.slaves.items():
        with zipfile.ZipFile(slave.path) as zf:
            for item in zf.namelist():
                if not item.endswith("/") and _binary_platform(item) in (None, *platforms):
                    files[f"resources/{name}/{item}"] = zf.read(item)
    # a Python-flavour FMU needs its CPython (needsExecutionTool="true"); the container needs what they need
    needs_tool = any(slave.md.coSimulation.needsExecutionTool for slave in cosim.slaves.values())
    digest = hashlib.sha256(_model_description(variables, "0" * 8 + "-0000-0000-0000-" + "0" * 12,
                                               step, stop, description, needs_tool))
    for name in sorted(files):
        digest.update(name.encode() + hashlib.sha256(files[name]).digest())
    # the configuration carries the GUID: hash it without, then write it with
    digest.update(_configuration(cosim, variables, "", step))
    guid = str(uuid.uuid5(GUID_NAMESPACE, digest.hexdigest()))
    files["resources/container.json"] = _configuration(cosim, variables, guid, step)
    files["modelDescription.xml"] = _model_description(variables, guid, step, stop, description, needs_tool)
    out = Path(out)
    if unpacked:
        for name, data in files.items():
            target = out / name
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
            if name.startswith("binaries/") or "/binaries/" in name:
                target.chmod(0o755)
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(files):
            info = zipfile.ZipInfo(name, date_time=ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = (0o755 if name.startswith("binaries/") or "/binaries/" in name else 0o644) << 16
            info.create_system = 3
            zf.writestr(info, files[name])
    tmp = out.with_name(out.name + ".part")
    tmp.write_bytes(buffer.getvalue())
    tmp.replace(out)
    return out

