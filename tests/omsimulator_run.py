"""Run an .ssp in OMSimulator (../shared/hosts/omsimulator) with its default settings; print one JSON line.

    PYTHONPATH=<hosts>/omsimulator python tests/omsimulator_run.py ssp|capi X.ssp STOP_TIME WORKDIR

Run in a subprocess by tests/test_omsimulator.py: the library keeps global state (one model, one log file)
and a crash in it must fail the test, not end the suite. The new Python API (``OMSimulator.SSP``) reads the
archive as exported. It drops String ParameterBindings (it applies Real, Integer and Boolean start values
only, issue 14), so any String parameter of the SSD is applied through its ``setValue`` after
instantiation; the output ``strings_set`` lists them (none since the selectors are Integer codes). In
``capi`` mode the same system is built with the classic calls from the archive's own SSD: a weakly coupled system (its default master), one
``oms_addSubModel`` per component with the archive's FMU, one ``oms_addConnection`` per SSD connection,
every binding set with ``oms_setReal``/``oms_setInteger``/``oms_setString``, the exported step as its fixed
step; nothing else is set (the algebraic-loop solver stays the default). Printed: the messages of the log counted
(``KINSol failed``, ``warning:``, ``error:``, ``Alg. loop``), the log's warning/error lines, and the result
file's columns (time and every recorded signal, as Component.variable).
"""
from __future__ import annotations

import json
import re
import sys
import zipfile
import xml.etree.ElementTree as ET
from pathlib import Path

from OMSimulator import SSP, Capi, CRef
from OMSimulator.capi import Status

SSD = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"
SSV = "{http://ssp-standard.org/SSP1/SystemStructureParameterValues}"
COUNTED = ("KINSol failed", "warning:", "error:", "Alg. loop")


def string_bindings(path: Path) -> tuple[str, list[tuple[str, str, str]]]:
    root = ET.fromstring(zipfile.ZipFile(path).read("SystemStructure.ssd"))
    system = root.find(f"{SSD}System").get("name")
    found = []
    for comp in root.iter(f"{SSD}Component"):
        for par in comp.iter(f"{SSV}Parameter"):
            value = par.find(f"{SSV}String")
            if value is not None:
                found.append((comp.get("name"), par.get("name"), value.get("value")))
    return system, found


def run_ssp_api(path: Path, stop: float, work: Path, log: Path, result: Path) -> list[str]:
    system, strings = string_bindings(path)
    model = SSP(str(path), temp_dir=str(work))
    inst = model.instantiate()
    for comp, name, value in strings:
        inst.setValue(CRef(system, comp, name), value)
    inst.setLogFile(str(log))
    inst.setResultFile(str(result))
    inst.setStopTime(stop)
    inst.initialize()
    inst.simulate()
    inst.terminate()
    inst.delete()
    return [f"{c}.{n}={v}" for c, n, v in strings]


def _check(status, call: str) -> None:
    if status != Status.ok:
        raise RuntimeError(f"{call}: {status}")


def run_classic_api(path: Path, stop: float, work: Path, log: Path, result: Path) -> list[str]:
    archive = zipfile.ZipFile(path)
    root = ET.fromstring(archive.read("SystemStructure.ssd"))
    archive.extractall(work / "archive")
    algorithm = root.find(".//{*}FixedStepAlgorithm")   # the OSP annotation, else our experiment annotation
    step = float(algorithm.get("baseStepSize") if algorithm is not None else root.find(".//{*}Experiment").get("step"))
    _check(Capi.setLogFile(str(log)), "oms_setLogFile")
    _check(Capi.setTempDirectory(str(work / "oms-temp")), "oms_setTempDirectory")
    _check(Capi.newModel("m"), "oms_newModel")
    _check(Capi.addSystem("m.root", 1), "oms_addSystem")   # 1 = oms_system_wc, the co-simulation master
    values = []
    for comp in root.iter(f"{SSD}Component"):
        name = comp.get("name")
        _check(Capi.addSubModel(f"m.root.{name}", str(work / "archive" / comp.get("source"))), "oms_addSubModel")
        for par in comp.iter(f"{SSV}Parameter"):
            value = next(iter(par))
            values.append((name, par.get("name"), value.tag.split("}")[1], value.get("value")))
    for conn in root.iter(f"{SSD}Connection"):
        _check(Capi.addConnection(f"m.root.{conn.get('startElement')}.{conn.get('startConnector')}",
                                  f"m.root.{conn.get('endElement')}.{conn.get('endConnector')}"), "oms_addConnection")
    _check(Capi.setFixedStepSize("m.root", step), "oms_setFixedStepSize")
    _check(Capi.setStopTime("m", stop), "oms_setStopTime")
    _check(Capi.setResultFile("m", str(result)), "oms_setResultFile")
    _check(Capi.instantiate("m"), "oms_instantiate")
    setters = {"Real": lambda c, v: Capi.setReal(c, float(v)), "Integer": lambda c, v: Capi.setInteger(c, int(v)),
               "String": Capi.setString}
    for comp, name, kind, value in values:
        _check(setters[kind](f"m.root.{comp}.{name}", value), f"oms_set{kind} {comp}.{name}")
    _check(Capi.initialize("m"), "oms_initialize")
    _check(Capi.simulate("m"), "oms_simulate")
    _check(Capi.terminate("m"), "oms_terminate")
    _check(Capi.delete("m"), "oms_delete")
    return [f"{c}.{n}={v}" for c, n, kind, v in values if kind == "String"]


def main(api: str, path: str, stop: str, work: str) -> None:
    path, work = Path(path), Path(work)
    log, result = work / "omsimulator.log", work / "result.csv"
    run = {"ssp": run_ssp_api, "capi": run_classic_api}[api]
    strings = run(path, float(stop), work, log, result)
    prefix = "m.root." if api == "capi" else string_bindings(path)[0] + "."
    text = log.read_text(encoding="utf-8", errors="replace")
    lines = result.read_text(encoding="utf-8").splitlines()
    header = [h.strip('"') for h in lines[0].split(",")]
    header = [h[len(prefix):] if h.startswith(prefix) else h for h in header]   # Component.variable
    columns = {h: [float(row.split(",")[i]) for row in lines[1:]] for i, h in enumerate(header)}
    print(json.dumps({
        "counts": {c: len(re.findall(re.escape(c), text)) for c in COUNTED},
        "problems": [ln for ln in text.splitlines() if re.search(r"\| (warning|error):", ln)][:20],
        "strings_set": strings,
        "columns": columns,
    }))


if __name__ == "__main__":
    main(*sys.argv[1:5])
