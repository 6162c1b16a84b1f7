"""SSD ParameterBindings for ``mrcosim run``, and running an ``.ssp`` archive directly.

Bindings. An SSP 1.0 component may carry ParameterBindings: inline
``ssd:ParameterValues`` (an ``ssv:ParameterSet``) or a ``source`` naming a
``.ssv`` file relative to the SSD. Names are the FMU's variable names (the
SSP rule for component-level bindings, what ``mrcosim export-ssp`` writes),
Real values in the unit the FMU declares (a ``unit`` attribute is checked
against it by ``run.resolve_parameters``; no conversion). ``run.prepare``
applies them BENEATH the scenario: FMU start values < SSD bindings <
scenario components (parameter sets and values) < cases < ``--set``. Not
supported, and refused with a message rather than ignored: a
ParameterMapping, a binding ``prefix``, a binding source outside the SSD's
folder.

Archives. ``open_ssp(path)`` extracts an ``.ssp`` into a temporary folder
(entry names checked first by ``mrcosim.archive.extract``: no absolute
paths, no ``..``, no links or devices) and
returns a scenario dict for ``load_scenario``: the system is the archive's
SystemStructure.ssd, the experiment its DefaultExperiment (start 0, stop
time) with step, output interval, warm-up and recorded signals from the
``org.mrcosim.experiment`` annotation that ``export-ssp`` writes, or the
step of libcosim's ``com.opensimulationplatform`` annotation; the FMUs are
the archive's (every ``source`` in one folder of the archive).
"""
from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

from lxml import etree

from .scenario import SET_MARKER, Value
from .ssp import SSC_NS, SSD_NS, SSV_NS, SystemStructureError

MRCOSIM_NS = "urn:mrcosim:ssp-annotation:1"      # as written by mrcosim.exchange.ssp_export
MRCOSIM_ANNOTATION = "org.mrcosim.experiment"
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
_NS = {"ssd": SSD_NS, "ssc": SSC_NS, "ssv": SSV_NS, "m": MRCOSIM_NS, "osp": OSP_NS}
_SSV_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")


def _typed(typed, origin: str):
    kind = etree.QName(typed).localname
    text = typed.get("value")
    if kind not in _SSV_TYPES or text is None:
        raise SystemStructureError(f"{origin}: expected a Real, Integer, Boolean, String or Enumeration value")
    try:
        if kind == "Real":
            return float(text), typed.get("unit")
        if kind == "Integer":
            return int(text), None
    except ValueError:
        raise SystemStructureError(f"{origin}: {kind} value is not a number") from None
    if kind == "Boolean":
        if text not in ("true", "false", "1", "0"):
            raise SystemStructureError(f"{origin}: Boolean value must be true or false")
        return text in ("true", "1"), None
    return text, None


def _parameter_set(pset, origin: str) -> dict[str, Value]:
    out = {}
    for p in pset.findall("ssv:Parameters/ssv:Parameter", _NS):
        name = p.get("name")
        if not name or len(p) == 0:
            raise SystemStructureError(f"{origin}: a Parameter without a name or a value")
        value, unit = _typed(p[0], f"{origin}: parameter '{name}'")
        out[name] = Value(value, unit, f"{origin}: parameter '{name}'")
    return out


def parameter_bindings(ssd_path: str | Path) -> dict[str, dict[str, Value]]:
    """Component -> variable -> Value from the SSD's ParameterBindings (module docstring)."""
    ssd_path = Path(ssd_path)
    try:
        root = etree.parse(str(ssd_path)).getroot()
    except (OSError, etree.XMLSyntaxError) as exc:
        raise SystemStructureError(f"cannot read system structure {ssd_path}: {type(exc).__name__}") from None
    base = ssd_path.parent.resolve()
    out: dict[str, dict[str, Value]] = {}
    for comp in root.findall("ssd:System/ssd:Elements/ssd:Component", _NS):
        name = comp.get("name")
        values: dict[str, Value] = {}
        for k, binding in enumerate(comp.findall("ssd:ParameterBindings/ssd:ParameterBinding", _NS)):
            where = f"{ssd_path}: component '{name}': ParameterBinding {k + 1}"
            if binding.get("prefix"):
                raise SystemStructureError(f"{where}: a prefix is not supported (names are the FMU's variables)")
            if binding.find("ssd:ParameterMapping", _NS) is not None:
                raise SystemStructureError(f"{where}: ParameterMapping is not supported")
            source = binding.get("source")
            if source:
                path = (base / source).resolve()
                if not path.is_relative_to(base):
                    raise SystemStructureError(f"{where}: source '{source}' is outside the folder of the SSD")
                try:
                    pset = etree.parse(str(path)).getroot()
                except (OSError, etree.XMLSyntaxError) as exc:
                    raise SystemStructureError(f"{where}: cannot read '{source}': {type(exc).__name__}") from None
                if etree.QName(pset).localname != "ParameterSet":
                    raise SystemStructureError(f"{where}: '{source}' is not an SSP parameter values file")
                values.update(_parameter_set(pset, f"{where} ({source})"))
            for pset in binding.findall("ssd:ParameterValues/ssv:ParameterSet", _NS):
                values.update(_parameter_set(pset, where))
        if values:
            out[name] = values
    return out


def beneath(bindings: dict[str, dict[str, Value]], values: dict[str, dict[str, Value]],
            variant_keys: dict[str, str | None] | None = None) -> dict:
    """``values`` (the scenario's, per component) over ``bindings`` (the SSD's).

    A parameter set named by the scenario for a component brings its own variant (``SET_MARKER``):
    the binding's variant (``variant_keys[component]``) then yields to it, as every binding does.
    """
    merged = {comp: dict(v) for comp, v in bindings.items()}
    for comp, v in values.items():
        own = merged.setdefault(comp, {})
        key = (variant_keys or {}).get(comp)
        if SET_MARKER in v and key and key not in v:
            own.pop(key, None)
        own.update(v)
    return merged


# ------------------------------------------------------------------ .ssp archives

def open_ssp(path: str | Path):
    """Extract an SSP and describe it for ``load_scenario`` -> (scenario dict, FMU folder, extraction folder).

    The caller removes the extraction folder (``shutil.rmtree``) when the run is over.
    """
    path = Path(path)
    if not zipfile.is_zipfile(path):
        raise SystemStructureError(f"{path} is not an SSP archive (zip)")
    from ..archive import ArchiveError, extract, scratch_dir
    folder = scratch_dir("mrcosim-ssp-")   # names its owner: a kill -9's is removed later
    try:
        with zipfile.ZipFile(path) as zf:
            if "SystemStructure.ssd" not in zf.namelist():
                raise SystemStructureError(f"{path} is not an SSP archive: it has no SystemStructure.ssd")
        try:
            extract(path, folder)   # every entry name checked before anything is written
        except ArchiveError as exc:
            raise SystemStructureError(str(exc)) from None
        ssd = folder / "SystemStructure.ssd"
        try:
            root = etree.parse(str(ssd)).getroot()
        except etree.XMLSyntaxError:
            raise SystemStructureError(f"{path}: SystemStructure.ssd is not well-formed XML") from None
        sources = {Path(c.get("source", "")).parent for c in root.findall("ssd:System/ssd:Elements/ssd:Component", _NS)}
        if len(sources) != 1:
            raise SystemStructureError(f"{path}: the components' sources must share one folder of the archive, "
                                       f"got {sorted(map(str, sources))}")
        fmu_dir = (folder / next(iter(sources))).resolve()
        if not fmu_dir.is_relative_to(folder.resolve()):
            raise SystemStructureError(f"{path}: component sources point outside the archive")
        return _scenario_dict(path, root, ssd), fmu_dir, folder
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise


def _scenario_dict(path: Path, root, ssd: Path) -> dict:
    de = root.find("ssd:DefaultExperiment", _NS)
    own = root.find(f"ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation[@type='{MRCOSIM_ANNOTATION}']/m:Experiment",
                    _NS)
    osp = root.find("ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation/osp:Algorithm/osp:FixedStepAlgorithm", _NS)
    experiment: dict = {}

    def number(element, key, attribute):
        text = element.get(attribute) if element is not None else None
        if text:
            try:
                experiment[key] = float(text)
            except ValueError:
                raise SystemStructureError(f"{path}: DefaultExperiment {attribute} is not a number") from None
    if de is not None and float(de.get("startTime", "0") or 0) != 0.0:
        raise SystemStructureError(f"{path}: DefaultExperiment startTime must be 0 (the master starts at t = 0)")
    number(de, "stop_time", "stopTime")
    number(osp, "step", "baseStepSize")
    record = None
    name = path.stem
    if own is not None:
        number(own, "stop_time", "stopTime")
        number(own, "step", "step")
        number(own, "output_interval", "outputInterval")
        number(own, "warmup", "warmup")
        record = own.get("record", "").split() or None
        name = own.get("scenario") or name
        if own.get("case"):
            name = f"{name}-{own.get('case')}"
    data = {"scenario": {"name": name, "description": f"SSP archive {path.name}", "system": str(ssd)},
            "experiment": experiment}
    if record:
        data["record"] = record
    return data
