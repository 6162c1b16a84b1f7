"""SSP 1.0 system structure (SystemStructure.ssd): read, validate, write, derive.

The system structure says which components exist and how their connectors
are wired; it knows nothing of parameters or experiments (those belong to a
scenario). The quarter-car loop lives in ``models/quarter-car.ssd``.

For export to other tools (``mrcosim export-ssp``), ``ssd_bytes`` can also
write ParameterBindings: per component either inline ParameterValues (an
``ssv:ParameterSet`` inside the SSD) or a reference to a ``.ssv`` file made
with ``ssv_bytes``. Parameter names are the FMU's variable names (the SSP
rule for component-level bindings), values in the unit the FMU declares.
"""
from __future__ import annotations

import posixpath
import re
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree.ElementTree import Element, SubElement, indent, tostring

import fmpy
from lxml import etree

from ..spec import UNITS

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
SCHEMA = Path(fmpy.__file__).parent / "ssp" / "schema" / "SystemStructureDescription.xsd"
SSV_SCHEMA = SCHEMA.with_name("SystemStructureParameterValues.xsd")


_NOT_IDENT = re.compile(r"[^A-Za-z0-9_]")


def identifier(name: str) -> str:
    """``name`` as an identifier every SSP host takes for a system or a parameter set (OMSimulator's
    classic API refuses "quarter-car": letters, digits and '_', not starting with a digit)."""
    ident = _NOT_IDENT.sub("_", name) or "_"
    return "_" + ident if ident[0].isdigit() else ident


class SystemStructureError(ValueError):
    """The SSD is unreadable, invalid against the SSP schema, or inconsistent."""


@dataclass(frozen=True)
class Connector:
    name: str
    kind: str           # "input" | "output" | "parameter"
    type: str = "Real"
    unit: str | None = None


@dataclass(frozen=True)
class Component:
    name: str
    source: str         # e.g. "resources/Damper.fmu"
    connectors: tuple[Connector, ...] = ()

    @property
    def fmu_name(self) -> str:
        return Path(self.source).name


@dataclass(frozen=True)
class Connection:
    start_element: str
    start_connector: str
    end_element: str
    end_connector: str
    factor: float | None = None   # ssc:LinearTransformation: end = factor*start + offset
    offset: float | None = None

    def __str__(self) -> str:
        return f"{self.start_element}.{self.start_connector} -> {self.end_element}.{self.end_connector}"


@dataclass(frozen=True)
class Parameter:
    """One value of a parameter binding: ``type`` is Real, Integer, Boolean or String."""
    name: str
    type: str
    value: object
    unit: str | None = None


@dataclass(frozen=True)
class SystemStructure:
    name: str
    components: tuple[Component, ...]
    connections: tuple[Connection, ...]
    path: Path | None = field(default=None, compare=False)

    def component(self, name: str) -> Component:
        for comp in self.components:
            if comp.name == name:
                return comp
        raise SystemStructureError(f"{self.path or self.name}: no component named '{name}'")


_SCHEMA_CACHE: list = []


def _schema() -> etree.XMLSchema:
    if not _SCHEMA_CACHE:
        _SCHEMA_CACHE.append(etree.XMLSchema(etree.parse(str(SCHEMA))))
    return _SCHEMA_CACHE[0]


def validate_ssd_bytes(data: bytes, origin: str) -> etree._Element:
    try:
        root = etree.fromstring(data)
    except etree.XMLSyntaxError as exc:
        raise SystemStructureError(f"{origin}: not well-formed XML: {exc}") from None
    schema = _schema()
    if not schema.validate(root):
        first = schema.error_log[0]
        raise SystemStructureError(f"{origin}: fails the SSP 1.0 schema at line {first.line}: {first.message}")
    return root


def source_problem(source: str) -> str | None:
    """Why a component ``source`` could reach outside the SSD's folder (or its archive), or None.

    Sources are relative references inside the SSP (``resources/Damper.fmu``): no scheme or drive
    (``file:``, ``C:``), no absolute path, no backslash, no ``..`` that climbs above the SSD's folder."""
    if "\\" in source:
        return "has a backslash (separators must be '/')"
    if ":" in source:
        return "has a scheme or drive (only paths relative to the SSD are accepted)"
    if source.startswith("/"):
        return "is an absolute path"
    normal = posixpath.normpath(source)
    if normal == ".." or normal.startswith("../"):
        return "climbs out of the SSD's folder with '..'"
    return None


def resolve_source(source: str, folder: Path) -> Path:
    """The file a component ``source`` names, inside ``folder`` (the SSD's folder or extracted archive)."""
    why = source_problem(source)
    if why is not None:
        raise SystemStructureError(f"component source {source!r} {why}")
    return Path(folder) / posixpath.normpath(source)


def read_ssd(path: str | Path) -> SystemStructure:
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SystemStructureError(f"cannot read system structure {path}: {exc.strerror}") from None
    root = validate_ssd_bytes(data, str(path))
    ns = {"ssd": SSD_NS, "ssc": SSC_NS}
    system = root.find("ssd:System", ns)
    components = []
    for comp in system.findall("ssd:Elements/ssd:Component", ns):
        connectors = []
        for conn in comp.findall("ssd:Connectors/ssd:Connector", ns):
            typed = next(iter(conn), None)
            ctype = etree.QName(typed).localname if typed is not None else "Real"
            unit = typed.get("unit") if typed is not None else None
            connectors.append(Connector(conn.get("name"), conn.get("kind"), ctype, unit))
        source = comp.get("source")
        why = source_problem(source) if source is not None else None
        if why is not None:
            raise SystemStructureError(f"{path}: component '{comp.get('name')}': source {source!r} {why}; "
                                       f"refused: FMUs are loaded from inside the SSP or the SSD's folder only")
        components.append(Component(comp.get("name"), source, tuple(connectors)))
    names = [c.name for c in components]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise SystemStructureError(f"{path}: duplicate component name(s) {dupes}")
    connections = []
    for conn in system.findall("ssd:Connections/ssd:Connection", ns):
        if not conn.get("startElement") or not conn.get("endElement"):
            continue   # to or from a connector of the system itself: what the system shows outside, no wiring
        lin = conn.find("ssc:LinearTransformation", ns)
        factor = offset = None
        if lin is not None:
            factor, offset = float(lin.get("factor", "1")), float(lin.get("offset", "0"))
        c = Connection(conn.get("startElement"), conn.get("startConnector"),
                       conn.get("endElement"), conn.get("endConnector"), factor, offset)
        for element in (c.start_element, c.end_element):
            if element not in names:
                raise SystemStructureError(f"{path}: connection {c} names unknown component '{element}'")
        connections.append(c)
    return SystemStructure(root.get("name"), tuple(components), tuple(connections), path)


def _literal(p: Parameter) -> str:
    if p.type == "Boolean":
        return "true" if p.value else "false"
    if p.type == "Real":
        return repr(float(p.value))
    return str(int(p.value)) if p.type == "Integer" else str(p.value)


def _parameter_set(parent, name: str, parameters) -> Element:
    attrs = {"version": "1.0", "name": name}
    pset = Element(f"{{{SSV_NS}}}ParameterSet", attrs) if parent is None else \
        SubElement(parent, f"{{{SSV_NS}}}ParameterSet", attrs)
    params = SubElement(pset, f"{{{SSV_NS}}}Parameters")
    units = set()
    for p in parameters:
        if p.type not in ("Real", "Integer", "Boolean", "String"):
            raise SystemStructureError(f"parameter '{p.name}': type {p.type!r} cannot be written to an SSV")
        attrs = {"value": _literal(p)}
        if p.type == "Real" and p.unit:
            attrs["unit"] = p.unit
            units.add(p.unit)
        SubElement(SubElement(params, f"{{{SSV_NS}}}Parameter", {"name": p.name}), f"{{{SSV_NS}}}{p.type}", attrs)
    if units:
        _units(pset, f"{{{SSV_NS}}}Units", units)
    return pset


def _units(parent, tag: str, units) -> None:
    units_el = SubElement(parent, tag)
    for unit in sorted(units):
        u_el = SubElement(units_el, f"{{{SSC_NS}}}Unit", {"name": unit})
        SubElement(u_el, f"{{{SSC_NS}}}BaseUnit", {k: str(v) for k, v in UNITS.get(unit, {}).items()})


def _serialize(root: Element) -> bytes:
    from xml.etree.ElementTree import register_namespace
    for prefix, ns in (("ssd", SSD_NS), ("ssc", SSC_NS), ("ssv", SSV_NS)):
        register_namespace(prefix, ns)
    indent(root, space="  ")
    return tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


def ssv_bytes(name: str, parameters) -> bytes:
    """A parameter values file (``.ssv``), valid against the SSP 1.0 schema."""
    data = _serialize(_parameter_set(None, name, parameters))
    schema = etree.XMLSchema(etree.parse(str(SSV_SCHEMA)))
    root = etree.fromstring(data)
    if not schema.validate(root):
        raise SystemStructureError(f"generated SSV '{name}' fails the SSP 1.0 schema: {schema.error_log[0].message}")
    return data


def ssd_bytes(system: SystemStructure, default_experiment: dict | None = None,
              parameter_bindings: dict | None = None, parameter_set: str | None = None,
              outputs: tuple[str, ...] = ()) -> bytes:
    """The SSD of ``system``; ``parameter_bindings``: component -> a ``.ssv`` path inside the SSP
    (str, e.g. "resources/Road.ssv") or a list of Parameter (written inline), every inline set named
    ``parameter_set`` (default: the system's name; ecos applies the one set of a name it is given);
    ``outputs``: "Component.connector" items the system shows as its own output connectors
    ("Component_connector"), each with a connection from the component (what a host that builds one
    FMU or one result of the system sees of it: fmu-manipulation-toolbox's container)."""
    name = identifier(system.name)
    root = Element(f"{{{SSD_NS}}}SystemStructureDescription", {"version": "1.0", "name": name})
    sys_el = SubElement(root, f"{{{SSD_NS}}}System", {"name": name})
    shown = []
    for item in outputs:
        comp_name, _, conn_name = item.partition(".")
        conn = next((c for c in system.component(comp_name).connectors if c.name == conn_name), None)
        if conn is None or conn.kind != "output":
            raise SystemStructureError(f"{system.path or system.name}: '{item}' is not an output connector")
        shown.append((comp_name, conn, identifier(f"{comp_name}_{conn_name}")))
    if shown:
        sys_conns = SubElement(sys_el, f"{{{SSD_NS}}}Connectors")
        for _, conn, ident in shown:
            SubElement(SubElement(sys_conns, f"{{{SSD_NS}}}Connector", {"name": ident, "kind": "output"}),
                       f"{{{SSC_NS}}}{conn.type}", {"unit": conn.unit} if conn.unit else {})
    elements = SubElement(sys_el, f"{{{SSD_NS}}}Elements")
    units = set()
    for comp in system.components:
        comp_el = SubElement(elements, f"{{{SSD_NS}}}Component",
                             {"name": comp.name, "type": "application/x-fmu-sharedlibrary",
                              "source": comp.source})
        if comp.connectors:
            conns = SubElement(comp_el, f"{{{SSD_NS}}}Connectors")
            for c in comp.connectors:
                c_el = SubElement(conns, f"{{{SSD_NS}}}Connector", {"name": c.name, "kind": c.kind})
                attrs = {"unit": c.unit} if c.unit else {}
                SubElement(c_el, f"{{{SSC_NS}}}{c.type}", attrs)
                if c.unit:
                    units.add(c.unit)
        binding = (parameter_bindings or {}).get(comp.name)
        if binding is not None:
            b_el = SubElement(SubElement(comp_el, f"{{{SSD_NS}}}ParameterBindings"), f"{{{SSD_NS}}}ParameterBinding",
                              {"source": binding} if isinstance(binding, str) else {})
            if not isinstance(binding, str):
                _parameter_set(SubElement(b_el, f"{{{SSD_NS}}}ParameterValues"), parameter_set or name, binding)
    unknown = sorted(set(parameter_bindings or {}) - {c.name for c in system.components})
    if unknown:
        raise SystemStructureError(f"parameter bindings for unknown component(s) {unknown}")
    if system.connections or shown:
        conns = SubElement(sys_el, f"{{{SSD_NS}}}Connections")
        for comp_name, conn, ident in shown:
            SubElement(conns, f"{{{SSD_NS}}}Connection",
                       {"startElement": comp_name, "startConnector": conn.name, "endConnector": ident})
        for c in system.connections:
            c_el = SubElement(conns, f"{{{SSD_NS}}}Connection",
                              {"startElement": c.start_element, "startConnector": c.start_connector,
                               "endElement": c.end_element, "endConnector": c.end_connector})
            if c.factor is not None:
                SubElement(c_el, f"{{{SSC_NS}}}LinearTransformation",
                           {"factor": repr(c.factor), "offset": repr(c.offset or 0.0)})
    if units:
        _units(root, f"{{{SSD_NS}}}Units", units)
    if default_experiment:
        SubElement(root, f"{{{SSD_NS}}}DefaultExperiment",
                   {k: repr(float(v)) for k, v in default_experiment.items()})
    data = _serialize(root)
    validate_ssd_bytes(data, f"generated SSD '{name}'")
    return data


def write_ssd(system: SystemStructure, path: str | Path, default_experiment: dict | None = None) -> Path:
    path = Path(path)
    path.write_bytes(ssd_bytes(system, default_experiment))
    return path


def derive_system(name: str, specs) -> SystemStructure:
    """Wire components by port name: each input takes the one output of that name.

    The port contract makes this unambiguous; an input with no or several
    candidate outputs is an error naming it.
    """
    components, outputs = [], {}
    for spec in specs:
        connectors = tuple(Connector(v.name, v.causality, v.type, v.unit)
                           for v in spec.variables if v.causality in ("input", "output"))
        components.append(Component(spec.name, f"resources/{spec.name}.fmu", connectors))
        for v in spec.by_causality("output"):
            outputs.setdefault(v.name, []).append(spec.name)
    connections = []
    for spec in specs:
        for v in spec.by_causality("input"):
            sources = [s for s in outputs.get(v.name, []) if s != spec.name]
            if len(sources) > 1:
                raise SystemStructureError(f"input {spec.name}.{v.name} matches outputs of {sources}: ambiguous")
            if sources:
                connections.append(Connection(sources[0], v.name, spec.name, v.name))
    return SystemStructure(identifier(name), tuple(components), tuple(connections))
