"""An exported ``.ssp`` as an fmu-manipulation-toolbox assembly that keeps the case's parameter values.

fmu-manipulation-toolbox 2.0 builds an FMU container from an SSP but its SSP reader takes the
Components and Connections only: no ParameterBinding is applied, so the container runs every FMU
on its defaults (the fuzzy case as passive, measured in docs/exchange.md). Two ways around it
were measured:

* Writing the case's values as start values into the modelDescription of copies of the FMUs
  ("baking"): changes nothing. Neither the container nor fmusim sets an embedded FMU's start
  values from its modelDescription (FMI 2.0 leaves that to the host), and the native FMUs take
  their defaults from the variable table compiled into them, not from the XML: the baked fuzzy
  case still ran passive (Controller.current 0 A over 2 s, KPIs identical to the unbaked run).
  So no FMU is rewritten here and no GUID changes.
* The toolbox's own assembly format (JSON) has a ``start`` block: start values the container
  sets on its embedded FMUs through fmi2Set* while it initializes them, the path its runtime
  guarantees. ``toolbox_assembly(ssp, folder)`` writes that JSON from the archive: every FMU
  (``<Component>.fmu``), every connection as a ``link``, the recorded signals as container
  outputs (``Vehicle_body_acceleration``, the names ``--system-outputs`` gives), the step, and
  every bound parameter of every component as a ``start`` entry (Real as the shortest
  round-trip decimal, Integer codes, Boolean true/false, String as written).

Then ``fmucontainer -container quarter_car.json -fmu-directory FOLDER`` builds
``quarter_car.fmu``, which fmusim runs with the case's parameters (``mrcosim export-toolbox``;
docs/exchange.md, "fmu-manipulation-toolbox").
"""
from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

from .ssp_export import ExportError, read_ssp, remove

_PLAIN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _start_text(comp: str, name: str, value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    text = str(value)
    if any(ch.isspace() for ch in text) or not text:
        # the toolbox splits a start value at spaces into array elements (container/builder.py)
        raise ExportError(f"parameter {comp}.{name} = {text!r}: the toolbox cannot take an empty String start "
                          f"value or one with white space")
    return text


def assembly(content, sequential: bool = False) -> dict:
    """The toolbox assembly (its JSON layout) of an archive read by ``read_ssp``; ``sequential``: the
    container's sequential mode (default: its parallel mode)."""
    system = content.system
    fmus = [c.name for c in system.components]
    for name in fmus:
        if not _PLAIN.match(name):
            raise ExportError(f"component name {name!r} is not a plain identifier: it names the FMU file "
                              f"in the toolbox's assembly")
    links = [[f"{c.start_element}.fmu", c.start_connector, f"{c.end_element}.fmu", c.end_connector]
             for c in system.connections if c.start_element in fmus and c.end_element in fmus]
    outputs = {f"{c.name}.{k.name}" for c in system.components for k in c.connectors if k.kind == "output"}
    record = [r for r in content.experiment.get("record", ()) if r in outputs]
    step = content.experiment.get("step")
    if not step:
        raise ExportError("the archive has no step (org.mrcosim.experiment annotation): export it with "
                          "mrcosim export-ssp")
    start = [[f"{comp}.fmu", name, _start_text(comp, name, value)]
             for comp in fmus for name, value in sorted(content.parameters.get(comp, {}).items())]
    return {"name": f"{system.name}.fmu", "step_size": float(step), "auto_link": False, "auto_input": False,
            "auto_output": False, "auto_parameter": False, "auto_local": False, "sequential": bool(sequential),
            "fmu": [f"{n}.fmu" for n in fmus], "link": links,
            "output": [[f"{r.split('.', 1)[0]}.fmu", r.split(".", 1)[1], r.replace(".", "_", 1)] for r in record],
            "start": start}


def toolbox_assembly(ssp_path, folder, sequential: bool = False) -> Path:
    """Write ``<system>.json`` and the FMUs of ``ssp_path`` into ``folder``; returns the JSON's path.

    The folder must not hold any of those files yet (nothing of the user's is overwritten)."""
    folder = Path(folder)
    content = read_ssp(ssp_path)
    try:
        data = assembly(content, sequential)
        targets = [folder / f"{n}.fmu" for n in (c.name for c in content.system.components)]
        target_json = folder / f"{content.system.name}.json"
        there = [p.name for p in targets + [target_json] if p.exists()]
        if there:
            raise ExportError(f"{folder}: already holds {', '.join(there)}; give an empty or new folder")
        folder.mkdir(parents=True, exist_ok=True)
        for comp, target in zip(content.system.components, targets):
            part = target.with_name(f".{target.name}.part")
            shutil.copyfile(content.fmus[comp.name], part)
            part.replace(target)
        part = target_json.with_name(f".{target_json.name}.part")
        part.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
        part.replace(target_json)
        return target_json
    finally:
        remove(content)
