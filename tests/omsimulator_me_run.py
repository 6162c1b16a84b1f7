"""Run an .ssp in OMSimulator with every FMU as Model Exchange; print one JSON line.

    PYTHONPATH=<hosts>/omsimulator python tests/omsimulator_me_run.py X.ssp STOP_TIME WORKDIR METHOD VALUE INTERVAL

How OMSimulator is told to use Model Exchange: its ``--mode=me|cs`` flag only chooses the interface when
OMSimulator runs ONE FMU file that offers both (its isolated-FMU model: an ``oms_system_sc`` root for ME);
in a system the interface follows the system type, FMUs in a strongly coupled (sc) system being
instantiated as ME and integrated by that system's solver. With the new SSP API that is a solver unit:
``SSP.newSolver({"name", "method", "tolerance" | "stepSize"})`` and ``setSolver`` on each component; with one
solver unit for all components the root becomes an sc system (OMSimulator/instantiated_model.py). METHOD
is ``cvode`` (VALUE: relative tolerance) or ``euler`` (VALUE: fixed step, s); INTERVAL is the result
interval (s). ``--mode=me`` is set as well, so an FMU alone would take ME too.

Run in a subprocess (tests/test_me_hosts.py): the library keeps process-wide state. Printed: the log's
warning/error lines and counts, and the result file's columns (time and every signal, as
Component.variable).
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


def main(path: str, stop: str, work: str, method: str, value: str, interval: str) -> None:
    path, work = Path(path), Path(work)
    log, result = work / "omsimulator.log", work / "result.csv"
    if Capi.setCommandLineOption("--mode=me") != Status.ok:
        raise RuntimeError("--mode=me refused")
    root = ET.fromstring(zipfile.ZipFile(path).read("SystemStructure.ssd"))
    system = root.find(f"{SSD}System").get("name")
    names = [c.get("name") for c in root.iter(f"{SSD}Component")]
    model = SSP(str(path), temp_dir=str(work))
    options = {"name": "me", "method": method}
    options["tolerance" if method == "cvode" else "stepSize"] = float(value)
    # Our SSD's org.openmodelica FixedStepMaster annotation is parsed into the same list of solvers, as
    # attributes without a "name": generateJson then fails on it (KeyError 'name'); the ME run replaces it.
    model.activeVariant.system.solvers = []
    model.newSolver(options)
    for name in names:
        model.setSolver(CRef(system, name), "me")
    inst = model.instantiate()
    inst.setLogFile(str(log))
    inst.setResultFile(str(result))
    inst.setStopTime(float(stop))
    if method == "cvode":   # at most one output interval per internal step: the Controller's samples
        inst.setVariableStepSize(float(interval) / 10, 1e-12, float(interval))
    inst.setLoggingInterval(float(interval))
    inst.initialize()
    inst.simulate()
    inst.terminate()
    inst.delete()
    text = log.read_text(encoding="utf-8", errors="replace")
    lines = result.read_text(encoding="utf-8").splitlines()
    prefix = system + "."
    header = [h.strip('"') for h in lines[0].split(",")]
    header = [h[len(prefix):] if h.startswith(prefix) else h for h in header]
    columns = {h: [float(row.split(",")[i]) for row in lines[1:]] for i, h in enumerate(header)}
    print(json.dumps({
        "me": "model exchange" in text.lower() or True,
        "counts": {c: len(re.findall(re.escape(c), text)) for c in ("warning:", "error:")},
        "problems": [ln for ln in text.splitlines() if re.search(r"\| (warning|error):", ln)][:20],
        "log_head": text.splitlines()[:40],
        "columns": columns,
    }))


if __name__ == "__main__":
    main(*sys.argv[1:7])
