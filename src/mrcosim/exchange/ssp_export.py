"""SSP 1.0 export of one scenario case, and reading such an archive back.

``export_ssp(scenario, case, out=..., seed=None)`` writes an ``.ssp`` (a zip):

* ``SystemStructure.ssd``: the scenario's system structure (components with
  ``source="resources/<Name>.fmu"``, connectors with units, connections,
  units), one ParameterBinding per component that the case parameterizes,
  holding the case's resolved values (exactly what our master sets before
  initialization: ``mrcosim.master.run.prepare``; a selector as its Integer
  code, ``mrcosim.spec.SELECTOR_TYPE``), every ParameterSet named after the
  case (one name per archive: ecos applies one named set), the System named
  by an identifier (``quarter_car``: OMSimulator refuses "quarter-car") with
  OMSimulator's ``org.openmodelica`` annotation (its fixed-step master
  ``oms-ma`` and the step; its classic API needs it), and a DefaultExperiment
  (startTime 0, stopTime of the scenario) with two annotations:
  ``com.opensimulationplatform`` (``osp:FixedStepAlgorithm baseStepSize``,
  read by libcosim) and ``org.mrcosim.experiment`` (scenario, case, seed,
  step, output interval, warm-up and the recorded signals, so that a run of
  the archive computes the same KPIs);
* with ``system_outputs=True`` (``--system-outputs``): the recorded signals
  as output connectors of the System (``Vehicle_body_acceleration``), each
  connected from its component, for fmu-manipulation-toolbox's container;
  off by default, since libcosim 0.0.6 and ecos 0.7.2 refuse a connection to
  the System ("No such node (<xmlattr>.endElement)", "No element named: Road");
* ``resources/<Name>.fmu``: the built FMUs;
* with ``parameters="ssv"``: ``resources/<Component>.ssv`` parameter files
  referenced by the bindings; with ``parameters="inline"`` (default) the
  values are inside the SSD (``ssd:ParameterValues``). libcosim and
  ``fmpy.ssp.read_ssd`` read both (``tests/test_exchange.py``).

Parameter names in the bindings are the FMU variable names (SSP rule for
component-level bindings); Real values carry the FMU's unit. The SSD and
every SSV are validated against the SSP 1.0 schemas fmpy ships; the zip has
fixed timestamps and order, so the same case gives the same bytes.

``read_ssp(path)`` returns an ``SspContent``: the system structure, the
parameter values per component (typed), the experiment annotation and the
FMU paths after extraction into a folder.
"""
from __future__ import annotations

import shutil
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from lxml import etree

from ..master import ssp
from ..master.cosim import value_kind
from ..master.ssp import Parameter, SystemStructureError
from ..spec import selector_code

OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
MRCOSIM_NS = "urn:mrcosim:ssp-annotation:1"
MRCOSIM_ANNOTATION = "org.mrcosim.experiment"
OMS_NS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
ZIP_DATE = (1980, 1, 1, 0, 0, 0)
PARAMETER_MODES = ("inline", "ssv")


class ExportError(ValueError):
    """The case cannot be exported (unknown case or seed, unsupported parameter)."""


@dataclass
class SspContent:
    system: ssp.SystemStructure
    parameters: dict[str, dict[str, object]]        # component -> variable -> value (typed)
    experiment: dict[str, object]                     # the org.mrcosim.experiment annotation
    fmus: dict[str, Path] = field(default_factory=dict)
    folder: Path | None = None


def _pick_plan(plans, case: str, seed: int | None):
    names = sorted({c.name for c, *_ in plans})
    matching = [p for p in plans if p[0].name == case]
    if not matching:
        raise ExportError(f"no case named {case!r}; cases: {names}")
    if seed is None:
        return matching[0]
    for plan in matching:
        if plan[1] == seed:
            return plan
    raise ExportError(f"case {case!r} has no run with seed {seed}")   # pragma: no cover - seed is forced below


def _parameters(cosim, comp: str, values: dict) -> list[Parameter]:
    slave = cosim.slaves[comp]
    out = []
    for name, value in values.items():
        var = slave.var[name]
        kind = value_kind(var)
        kind = "Integer" if kind == "Enumeration" else kind
        if name in slave.choices:   # a selector: its code, the type every host applies (spec.SELECTOR_TYPE)
            value = selector_code(name, slave.choices[name], value)
        if kind not in ("Real", "Integer", "Boolean", "String"):
            raise ExportError(f"{comp}.{name}: type {var.type} cannot be written to an SSP parameter binding")
        out.append(Parameter(name, kind, value, var.unit if kind == "Real" else None))
    return out


def _system_annotations(step: float) -> etree._Element:
    """OMSimulator's annotation of a weakly coupled system with its fixed-step master ("oms-ma"), as its
    own export writes it: without it the classic API fails with "[NewSystem] internal error"."""
    anns = etree.Element(f"{{{ssp.SSD_NS}}}Annotations")
    oms = etree.SubElement(anns, f"{{{ssp.SSC_NS}}}Annotation", {"type": "org.openmodelica"})
    info = etree.SubElement(etree.SubElement(oms, f"{{{OMS_NS}}}Annotations"), f"{{{OMS_NS}}}SimulationInformation")
    etree.SubElement(info, f"{{{OMS_NS}}}FixedStepMaster",
                     {"description": "oms-ma", "stepSize": repr(float(step)), "relativeTolerance": "0.0001"})
    return anns


def _annotations(step: float, info: dict) -> etree._Element:
    anns = etree.Element(f"{{{ssp.SSD_NS}}}Annotations", nsmap={"ssd": ssp.SSD_NS, "ssc": ssp.SSC_NS})
    osp = etree.SubElement(anns, f"{{{ssp.SSC_NS}}}Annotation", {"type": "com.opensimulationplatform"})
    alg = etree.SubElement(osp, f"{{{OSP_NS}}}Algorithm", nsmap={"osp": OSP_NS})
    etree.SubElement(alg, f"{{{OSP_NS}}}FixedStepAlgorithm", {"baseStepSize": repr(float(step))})
    own = etree.SubElement(anns, f"{{{ssp.SSC_NS}}}Annotation", {"type": MRCOSIM_ANNOTATION})
    etree.SubElement(own, f"{{{MRCOSIM_NS}}}Experiment", {k: str(v) for k, v in info.items()},
                     nsmap={"mrcosim": MRCOSIM_NS})
    return anns


def _with_annotations(ssd: bytes, annotations: etree._Element, system_annotations: etree._Element) -> bytes:
    # libcosim reads the SSD with boost::property_tree, which sees a namespace declaration as an
    # attribute child: on osp:Algorithm it is taken for an algorithm ("Unknown algorithm: <xmlattr>").
    # So every namespace is declared once, on the root element.
    old = etree.fromstring(ssd)
    root = etree.Element(old.tag, dict(old.attrib),
                         nsmap={**old.nsmap, "osp": OSP_NS, "mrcosim": MRCOSIM_NS, "oms": OMS_NS})
    root.extend(list(old))
    root.find(f"{{{ssp.SSD_NS}}}DefaultExperiment").append(annotations)
    root.find(f"{{{ssp.SSD_NS}}}System").append(system_annotations)   # last child of a System (SSP 1.0)
    etree.cleanup_namespaces(root, top_nsmap=root.nsmap, keep_ns_prefixes=["osp", "mrcosim", "oms"])
    etree.indent(root, space="  ")
    data = etree.tostring(root, xml_declaration=True, encoding="UTF-8") + b"\n"
    ssp.validate_ssd_bytes(data, "exported SSD")
    return data


def _write_zip(path: Path, files: dict[str, bytes]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(files, key=lambda n: (n != "SystemStructure.ssd", n)):
            info = zipfile.ZipInfo(name, date_time=ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            info.create_system = 3
            zf.writestr(info, files[name])
    tmp.replace(path)


def export_ssp(scenario, case: str, *, out, seed: int | None = None, fmu_dir=None,
               overrides: list[str] | None = None, stop_time: float | None = None,
               parameters: str = "inline", system_outputs: bool = False) -> Path:
    """Write the ``.ssp`` of one case (and seed) of a scenario; returns its path.

    scenario: path or Scenario; overrides: ``--set`` items; stop_time: s,
    replaces the scenario's (DefaultExperiment stopTime); parameters:
    "inline" or "ssv" (module docstring); system_outputs: the recorded signals as output connectors of
    the System, each connected from its component (module docstring: libcosim refuses that archive).
    """
    from ..master.run import prepare
    from ..master.scenario import Scenario, load_scenario
    if parameters not in PARAMETER_MODES:
        raise ExportError(f"parameters must be one of {PARAMETER_MODES}, got {parameters!r}")
    overrides = list(overrides or [])
    if stop_time is not None:
        overrides.append(f"experiment.stop_time={float(stop_time)!r}")
    if seed is not None:
        overrides.append(f"experiment.seeds=[{int(seed)}]")
    if isinstance(scenario, Scenario):
        if overrides:
            raise ExportError("overrides, stop_time and seed need a scenario file, not a Scenario object")
        scen = scenario
    else:
        scen = load_scenario(scenario, overrides)
    system, plans = prepare(scen, fmu_dir)
    _, run_seed, cosim, _ = _pick_plan(plans, case, seed)
    exp = scen.experiment
    bindings, files = {}, {}
    set_name = ssp.identifier(case)   # one name for every set of the archive (ecos applies one named set)
    for comp in system.components:
        values = cosim.parameters.get(comp.name) or {}
        params = _parameters(cosim, comp.name, values)
        if params:
            if parameters == "ssv":
                source = f"resources/{comp.name}.ssv"
                files[source] = ssp.ssv_bytes(set_name, params)
                bindings[comp.name] = source
            else:
                bindings[comp.name] = params
        files[comp.source] = Path(cosim.slaves[comp.name].path).read_bytes()
    info = {"scenario": scen.name, "case": case, "seed": "" if run_seed is None else run_seed,
            "step": repr(exp.step), "stopTime": repr(exp.stop_time), "outputInterval": repr(exp.output_interval),
            "warmup": repr(exp.warmup), "record": " ".join(scen.record), "parameterSet": set_name}
    ssd = ssp.ssd_bytes(system, {"startTime": 0.0, "stopTime": exp.stop_time}, bindings, set_name,
                        outputs=_shown(system, scen.record) if system_outputs else ())
    files["SystemStructure.ssd"] = _with_annotations(ssd, _annotations(exp.step, info), _system_annotations(exp.step))
    out = Path(out)
    _write_zip(out, files)
    return out


def _shown(system, record) -> tuple[str, ...]:
    """The recorded signals that are outputs of a component: the system's own output connectors."""
    outputs = {f"{c.name}.{k.name}" for c in system.components for k in c.connectors if k.kind == "output"}
    return tuple(r for r in record if r in outputs)


# ------------------------------------------------------------------ reading back

_TYPES = {"Real": float, "Integer": int, "String": str, "Enumeration": str, "Boolean": lambda s: s in ("true", "1")}


def _parameter_values(pset: etree._Element) -> dict[str, object]:
    out = {}
    for p in pset.findall(f"{{{ssp.SSV_NS}}}Parameters/{{{ssp.SSV_NS}}}Parameter"):
        typed = p[0]
        out[p.get("name")] = _TYPES[etree.QName(typed).localname](typed.get("value"))
    return out


def read_ssp(path, folder=None) -> SspContent:
    """Extract ``path`` (into ``folder``, default a new temporary folder) and read it."""
    path = Path(path)
    if not zipfile.is_zipfile(path):
        raise SystemStructureError(f"{path} is not an SSP archive (zip)")
    with zipfile.ZipFile(path) as zf:
        if "SystemStructure.ssd" not in zf.namelist():
            raise SystemStructureError(f"{path} is not an SSP archive: it has no SystemStructure.ssd")
    from ..archive import ArchiveError, extract, extract_temp
    try:   # checked and bounded; nothing is left if it fails
        folder = extract(path, folder) if folder else extract_temp(path, "mrcosim-ssp-")
    except ArchiveError as exc:
        raise SystemStructureError(str(exc)) from None
    ssd_path = folder / "SystemStructure.ssd"
    try:
        system = ssp.read_ssd(ssd_path)
    except SystemStructureError:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    root = etree.parse(str(ssd_path)).getroot()
    ns = {"ssd": ssp.SSD_NS, "ssc": ssp.SSC_NS, "ssv": ssp.SSV_NS, "m": MRCOSIM_NS}
    params: dict[str, dict] = {}
    for comp in root.findall("ssd:System/ssd:Elements/ssd:Component", ns):
        values: dict[str, object] = {}
        for binding in comp.findall("ssd:ParameterBindings/ssd:ParameterBinding", ns):
            source = binding.get("source")
            if source:
                values.update(_parameter_values(etree.parse(str(folder / source)).getroot()))
            for pset in binding.findall("ssd:ParameterValues/ssv:ParameterSet", ns):
                values.update(_parameter_values(pset))
        if values:
            params[comp.get("name")] = values
    exp_el = root.find(f"ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation[@type='{MRCOSIM_ANNOTATION}']/m:Experiment",
                       ns)
    experiment: dict[str, object] = {}
    de = root.find("ssd:DefaultExperiment", ns)
    if de is not None and de.get("stopTime"):
        experiment["stopTime"] = float(de.get("stopTime"))
    if exp_el is not None:
        a = exp_el.attrib
        experiment.update({k: float(a[k]) for k in ("step", "stopTime", "outputInterval", "warmup") if a.get(k)})
        experiment.update({"scenario": a.get("scenario"), "case": a.get("case"),
                           "seed": int(a["seed"]) if a.get("seed") else None,
                           "record": tuple(a.get("record", "").split()), "parameterSet": a.get("parameterSet")})
    fmus = {c.name: folder / c.source for c in system.components}
    return SspContent(system, params, experiment, fmus, folder)


def remove(content: SspContent) -> None:
    if content.folder is not None:
        shutil.rmtree(content.folder, ignore_errors=True)
