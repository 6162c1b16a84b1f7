"""An exported ``.ssp`` run as it is in third-party hosts: OMSimulator (both APIs), ecos, and
fmu-manipulation-toolbox's container in fmusim; each result set beside our master's on the same archive.

``run_host(host, ssp, stop)`` -> ``HostRun``: the selections the host holds after initialization
(read back through its own API: the codes it applied from the archive's bindings), the recorded
signals as columns ``time`` + ``Component.variable``, the KPIs (``mrcosim.master.run`` definitions,
the archive's warm-up) and the warning/error lines the host printed (solver messages included).
Each host runs in a child process: OMSimulator and ecos keep process-wide state and print to stdout.

Hosts and how they are found (``available(host)`` says why one is not):

- ``omsimulator`` / ``omsimulator-python``: the classic C API (``oms_importFile``, what OMEdit does)
  and the new Python API (``SSP(path).instantiate()``), from ``OMSIMULATOR_DIR`` (default
  ``<repo>/../shared/hosts/omsimulator``), run with ``--algLoopSolver=fixedpoint``: its default
  KINSOL solver diverges on the Vehicle -> Damper -> Controller loop (docs/exchange.md);
- ``ecos``: the ``ecospy`` package (needs libtbb12), the archive's one ParameterSet applied by name;
- ``toolbox``: fmu-manipulation-toolbox's ``fmucontainer`` builds one FMU from the archive (exported
  with ``system_outputs=True``: its outputs are the System's connectors, which libcosim and ecos
  refuse: "No such node (<xmlattr>.endElement)", "No element named: Road"), run by ``fmusim`` from
  ``FMUSIM`` (default ``<repo>/../shared/hosts/fmusim``). Its SSP reader applies no ParameterBinding
  and its container exposes no parameter, so its selections are the FMUs' defaults (read from the
  modelDescription, not from a run).
"""
from __future__ import annotations

import csv
import ctypes
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..build import REPO
from ..spec import COMPONENTS

HOSTS = ("omsimulator", "omsimulator-python", "ecos", "toolbox")
OMSIMULATOR_DIR = Path(os.environ.get("OMSIMULATOR_DIR", REPO.parent / "shared" / "hosts" / "omsimulator"))
FMUSIM = Path(os.environ.get("FMUSIM", REPO.parent / "shared" / "hosts" / "fmusim"))
SELECTORS = tuple(f"{c.name}.{v.name}" for c in COMPONENTS for v in c.variables if v.choices)


@dataclass
class HostRun:
    host: str
    selections: dict[str, int]
    columns: dict[str, np.ndarray]
    kpis: dict[str, float]
    messages: list[str] = field(default_factory=list)


def available(host: str) -> str | None:
    """None if ``host`` can run here, else the reason it cannot."""
    if host.startswith("omsimulator"):
        if not (OMSIMULATOR_DIR / "OMSimulator" / "libOMSimulator.so").exists():
            return f"OMSimulator not found at {OMSIMULATOR_DIR} (../shared/hosts/README.md)"
        return None
    if host == "ecos":
        if importlib.util.find_spec("ecospy") is None:
            return "ecospy is not installed (pip install ecospy)"
        try:
            ctypes.CDLL("libtbb.so.12")
        except OSError:
            return "ecospy needs libtbb12 (apt-get install -y libtbb12)"
        return None
    if host == "toolbox":
        if shutil.which("fmucontainer", path=str(Path(sys.executable).parent)) is None:
            return "fmu-manipulation-toolbox is not installed (pip install fmu-manipulation-toolbox)"
        if not FMUSIM.is_file():
            return f"fmusim not found at {FMUSIM} (../shared/hosts/README.md)"
        return None
    raise ValueError(f"unknown host {host!r}; hosts: {', '.join(HOSTS)}")


_OMS_CLASSIC = textwrap.dedent("""
    import csv, ctypes, json, os, sys
    from OMSimulator import Capi as oms
    ssp, stop, names, work = sys.argv[1], float(sys.argv[2]), json.loads(sys.argv[3]), sys.argv[4]
    oms.setCommandLineOption("--algLoopSolver=fixedpoint")
    os.chdir(work)
    model = ctypes.c_char_p()
    if oms.obj.oms_importFile(ssp.encode(), ctypes.byref(model)) != 0:
        sys.exit("oms_importFile failed")
    model = model.value.decode()
    oms.setResultFile(model, "res.csv"); oms.setStopTime(model, stop); oms.instantiate(model)
    selections = {n: oms.getInteger(model + "." + model + "." + n)[0] for n in names}
    oms.initialize(model); oms.simulate(model); oms.terminate(model); oms.delete(model)
    print("RESULT " + json.dumps({"selections": selections}))
""")

_OMS_PYTHON = textwrap.dedent("""
    import json, os, sys
    from OMSimulator import SSP, Capi
    ssp, stop, names, work = sys.argv[1], float(sys.argv[2]), json.loads(sys.argv[3]), sys.argv[4]
    Capi.setCommandLineOption("--algLoopSolver=fixedpoint")
    os.chdir(work)
    model = SSP(ssp)
    inst = model.instantiate()
    inst.setResultFile("res.csv"); inst.setStopTime(stop); inst.initialize()
    system = next(k for k in inst.mappedCrefs if "." not in k)
    def get(name):   # the Python API's getValue splits a dotted variable name (fuzzy.rule_pb_pb)
        comp, var = name.split(".", 1)
        return Capi.getInteger(inst.mappedCrefs[system + "." + comp] + "." + var)[0]
    selections = {n: get(n) for n in names}
    inst.simulate(); inst.terminate()
    print("RESULT " + json.dumps({"selections": selections}))
""")

_ECOS = textwrap.dedent("""
    import json, os, sys
    from ecospy import EcosSimulation
    ssp, stop, names, work, step, pset = (sys.argv[1], float(sys.argv[2]), json.loads(sys.argv[3]), sys.argv[4],
                                          float(sys.argv[5]), sys.argv[6])
    os.chdir(work)
    sim = EcosSimulation(step_size=step, ssp_path=ssp)
    sim.add_csv_writer("res.csv")
    sim.init(parameter_set=pset)
    selections = {n: sim.get_integer(n.replace(".", "::", 1)) for n in names}
    sim.step_until(stop); sim.terminate()
    print("RESULT " + json.dumps({"selections": selections}))
""")


def _child(script: str, args: list[str], env_path: str | None = None) -> tuple[dict, list[str]]:
    env = dict(os.environ)
    if env_path:
        env["PYTHONPATH"] = env_path + os.pathsep + env.get("PYTHONPATH", "")
    done = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, env=env,
                          timeout=3600)
    line = next((ln for ln in done.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if done.returncode != 0 or line is None:
        raise RuntimeError(f"host failed (exit {done.returncode}): {(done.stderr or done.stdout)[-1500:]}")
    return json.loads(line[len("RESULT "):]), _messages(done.stdout + "\n" + done.stderr)


def _messages(text: str) -> list[str]:
    return [ln for ln in text.splitlines()
            if ln.startswith(("warning", "error", "[Warning]", "[Error]")) or "] [warning]" in ln or "] [error]" in ln]


def _read_csv(path: Path, name) -> dict[str, np.ndarray]:
    """A host's result CSV -> columns; ``name`` maps a header to ``Component.variable`` (None: dropped)."""
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    head = [h.strip() for h in rows[0]]
    data = np.array([[float(x) if x.strip() else np.nan for x in r[:len(head)]] for r in rows[1:]])
    t = data[:, head.index("time")]
    data = data[np.append(t[1:] != t[:-1], True)]   # OMSimulator writes a row before and after an event
    out = {}
    for j, h in enumerate(head):
        key = "time" if h == "time" else name(h)
        if key:
            out[key] = data[:, j]
    return out


def _defaults(content) -> dict[str, int]:
    from fmpy import read_model_description
    out = {}
    for item in SELECTORS:
        comp, var = item.split(".", 1)
        if comp in content.fmus:
            starts = {v.name: v.start for v in read_model_description(str(content.fmus[comp])).modelVariables}
            out[item] = int(starts[var])
    return out


def run_host(host: str, ssp, stop: float) -> HostRun:
    """Run ``ssp`` in ``host`` to ``stop`` s (module docstring)."""
    from .libcosim import _kpis
    from .ssp_export import read_ssp, remove
    why = available(host)
    if why:
        raise RuntimeError(f"{host}: {why}")
    ssp = Path(ssp).resolve()
    content = read_ssp(ssp)
    work = Path(tempfile.mkdtemp(prefix=f"mrcosim-{host}-"))
    try:
        names = [n for n in SELECTORS if n.split(".", 1)[0] in content.fmus]
        if host.startswith("omsimulator"):
            script = _OMS_CLASSIC if host == "omsimulator" else _OMS_PYTHON
            out, messages = _child(script, [str(ssp), repr(stop), json.dumps(names), str(work)], str(OMSIMULATOR_DIR))
            columns = _read_csv(work / "res.csv", lambda h: ".".join(h.split(".")[-2:]))
            selections = out["selections"]
        elif host == "ecos":
            out, messages = _child(_ECOS, [str(ssp), repr(stop), json.dumps(names), str(work),
                                           repr(content.experiment["step"]), content.experiment["parameterSet"]])
            columns = _read_csv(work / "res.csv", lambda h: h.split("[")[0].replace("::", ".") if "::" in h else None)
            selections = out["selections"]
        else:
            step = content.experiment["step"]
            shutil.copy(ssp, work / "system.ssp")
            made = subprocess.run([str(Path(sys.executable).parent / "fmucontainer"), "-container",
                                   f"system.ssp:{step!r}", "-fmu-directory", "."], cwd=work, capture_output=True,
                                  text=True, timeout=600)
            if made.returncode != 0 or not (work / "system.fmu").is_file():
                raise RuntimeError(f"fmucontainer failed: {(made.stderr or made.stdout)[-1500:]}")
            ran = subprocess.run([str(FMUSIM), "--interface-type", "cs", "--start-time", "0", "--stop-time",
                                  repr(stop), "--output-interval", repr(step), "--output-file", "out.csv",
                                  "system.fmu"], cwd=work, capture_output=True, text=True, timeout=3600)
            if ran.returncode != 0:
                raise RuntimeError(f"fmusim failed: {(ran.stderr or ran.stdout)[-1500:]}")
            messages = _messages(made.stdout + made.stderr) + _messages(ran.stdout + ran.stderr)
            columns = _read_csv(work / "out.csv", lambda h: h.replace("_", ".", 1))
            selections = _defaults(content)   # applied: none of the bindings (module docstring)
        return HostRun(host, selections, columns, _kpis(columns, content), messages)
    finally:
        remove(content)
        shutil.rmtree(work, ignore_errors=True)
