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
  ``<repo>/../shared/hosts/omsimulator``), with their default settings (the Controller's current has
  no direct feedthrough, so there is no loop for a solver). Results are read from OMSimulator's MAT
  file (doubles): its CSV writer prints 12 significant digits (``%.12g``), too few to compare samples.
  The Python API ignores the archive's step: its SSD reader does not read the DefaultExperiment's
  annotations (``utils.parseDefaultExperiment``: "TODO parse ssd:annotation") and a system of
  co-simulation FMUs gets no solver unit, so it steps at OMSimulator's default ``--stepSize`` of
  1 ms whatever the archive says (docs/exchange.md measures what that does to the 0.25 ms cases);
- ``omsimulator-python-step``: the Python API with the one call a user needs,
  ``instance.setFixedStepSize(<the archive's step>)`` before ``initialize()``;
- ``ecos``: the ``ecospy`` package (needs libtbb12), the archive's one ParameterSet applied by name.
  Its CSV writer prints ``std::to_string`` of each value (6 decimals: 1e-6 m on a deflection), so
  the recorded signals are read here with ``get_real`` after every step instead, at full precision,
  exactly what its CSV writer would see (both read the last values ecos fetched in the step);
- ``toolbox``: fmu-manipulation-toolbox's ``fmucontainer`` builds one FMU from the archive (exported
  with ``system_outputs=True``: its outputs are the System's connectors, which libcosim and ecos
  refuse: "No such node (<xmlattr>.endElement)", "No element named: Road"), run by ``fmusim`` from
  ``FMUSIM`` (default ``<repo>/../shared/hosts/fmusim``). Its SSP reader applies no ParameterBinding
  and its container exposes no parameter, so it runs the FMUs' defaults;
- ``toolbox-assembly``: the same container built from ``mrcosim.exchange.toolbox``'s assembly JSON
  of the archive, which carries every bound value as a container start value (the workaround).
  For both, the selections are those the FMUs log at initialization (fmusim ``--logging-on``), i.e.
  what they really run.
"""
from __future__ import annotations

import csv
import ctypes
import importlib.util
import json
import os
import re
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

HOSTS = ("omsimulator", "omsimulator-python", "omsimulator-python-step", "ecos", "toolbox", "toolbox-assembly")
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
    if host in ("toolbox", "toolbox-assembly"):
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
    os.chdir(work)
    model = ctypes.c_char_p()
    if oms.obj.oms_importFile(ssp.encode(), ctypes.byref(model)) != 0:
        sys.exit("oms_importFile failed")
    model = model.value.decode()
    oms.setResultFile(model, "res.mat"); oms.setStopTime(model, stop); oms.instantiate(model)
    selections = {n: oms.getInteger(model + "." + model + "." + n)[0] for n in names}
    oms.initialize(model); oms.simulate(model); oms.terminate(model); oms.delete(model)
    print("RESULT " + json.dumps({"selections": selections}))
""")

_OMS_PYTHON = textwrap.dedent("""
    import json, os, sys
    from OMSimulator import SSP, Capi
    ssp, stop, names, work, step = (sys.argv[1], float(sys.argv[2]), json.loads(sys.argv[3]), sys.argv[4],
                                    float(sys.argv[5]))
    os.chdir(work)
    model = SSP(ssp)
    inst = model.instantiate()
    if step > 0:   # the call a user must add: the Python API does not read the archive's step
        inst.setFixedStepSize(step)
    inst.setResultFile("res.mat"); inst.setStopTime(stop); inst.initialize()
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
    ssp, stop, names, work, step, pset, record = (sys.argv[1], float(sys.argv[2]), json.loads(sys.argv[3]),
                                                  sys.argv[4], float(sys.argv[5]), sys.argv[6],
                                                  json.loads(sys.argv[7]))
    os.chdir(work)
    sim = EcosSimulation(step_size=step, ssp_path=ssp)
    sim.init(parameter_set=pset)
    selections = {n: sim.get_integer(n.replace(".", "::", 1)) for n in names}
    ids = [r.replace(".", "::", 1) for r in record]
    rows = [[sim.get_time()] + [sim.get_real(i) for i in ids]]
    for _ in range(round(stop / step)):   # what its CSV writer reads after each step, at full precision
        sim.step()
        rows.append([sim.get_time()] + [sim.get_real(i) for i in ids])
    sim.terminate()
    with open("res.json", "w") as f:
        json.dump({"head": ["time"] + record, "rows": rows}, f)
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


def _read_mat(path: Path, name) -> dict[str, np.ndarray]:
    """OMSimulator's MAT (version 4, Dymola layout) result -> columns, as ``_read_csv``.

    ``name``: the signal names as the columns of a char matrix; ``dataInfo`` (4 x n): row 0 the matrix
    (2 = data_2, the time series; 1 = data_1, constants), row 1 the 1-based column, negative for a
    negated alias; time is column 1 of data_2."""
    from scipy.io import loadmat
    mat = loadmat(str(path))
    rows = [str(row) for row in mat["name"]]   # scipy: one string per row of the char matrix, right-stripped
    chars = np.array([list(row.ljust(max(map(len, rows)))) for row in rows])
    names = ["".join(chars[:, j]).rstrip("\x00 ") for j in range(chars.shape[1])]
    info, data = np.asarray(mat["dataInfo"]), np.asarray(mat["data_2"], dtype=float)
    t = data[0]
    keep = np.append(t[1:] != t[:-1], True)   # a row before and after an event: keep the last
    # OMSimulator's clock is a running sum t + h; when it ends short of the stop time (1 ms steps: 2 s ends
    # at 1.99999999999989) it takes one more step of the difference (1.1e-13 s) and writes it: that sliver
    # row is dropped, the row of the last whole step kept
    idx = np.flatnonzero(keep)
    h = np.median(np.diff(t[idx])) if idx.size > 2 else 0.0
    if idx.size > 2 and t[idx[-1]] - t[idx[-2]] < 1e-6 * h:
        keep[idx[-1]] = False
    out = {"time": t[keep]}
    for j, h in enumerate(names):
        key = name(h) if h != "time" else None
        if key and int(info[0, j]) == 2:
            col = int(info[1, j])
            out[key] = (np.sign(col) * data[abs(col) - 1])[keep]
    return out


_SELECTION = re.compile(r"^\[\w+\] (\w+)\.fmu: .*?selection: (.*)$")
_CHOICE = re.compile(r"([\w.]+) = (-?\d+) \(")


def _logged_selections(log: str) -> dict[str, int]:
    """The selections each FMU logs at initialization (``selection: variant = 2 (fuzzy), ...``), as fmusim
    prints them with ``--logging-on`` through the container: what the FMUs really run."""
    out = {}
    for line in log.splitlines():
        m = _SELECTION.match(line.strip())
        if m:
            out.update({f"{m.group(1)}.{name}": int(code) for name, code in _CHOICE.findall(m.group(2))})
    return out


def feedthrough_outputs(fmus: Path) -> set[str]:
    """The loop's outputs (``Component.variable``) with a direct feedthrough from an input: those a host
    may observe before or after it sets the step's inputs. Read from the ModelStructure; the continuous
    states an output lists for Model Exchange are not inputs and do not count."""
    from fmpy import read_model_description
    out = set()
    for name in ("Road", "Vehicle", "Damper", "Controller"):
        md = read_model_description(str(Path(fmus) / f"{name}.fmu"))
        out |= {f"{name}.{u.variable.name}" for u in md.outputs
                if any(d.causality == "input" for d in (u.dependencies or ()))}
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
            args = [str(ssp), repr(stop), json.dumps(names), str(work)]
            if host != "omsimulator":
                args.append(repr(float(content.experiment["step"]) if host == "omsimulator-python-step" else 0.0))
            out, messages = _child(script, args, str(OMSIMULATOR_DIR))
            columns = _read_mat(work / "res.mat", lambda h: ".".join(h.split(".")[-2:]))
            selections = out["selections"]
        elif host == "ecos":
            from .libcosim import _settings
            record = list(_settings(content, None, stop, None)[2])
            out, messages = _child(_ECOS, [str(ssp), repr(stop), json.dumps(names), str(work),
                                           repr(content.experiment["step"]), content.experiment["parameterSet"],
                                           json.dumps(record)])
            res = json.loads((work / "res.json").read_text(encoding="utf-8"))
            data = np.array(res["rows"], dtype=float)
            columns = {h: data[:, j] for j, h in enumerate(res["head"])}
            selections = out["selections"]
        else:
            step = content.experiment["step"]
            if host == "toolbox":
                shutil.copy(ssp, work / "system.ssp")
                container, fmu = f"system.ssp:{step!r}", work / "system.fmu"
            else:   # toolbox-assembly: our assembly JSON, the bindings as the container's start values
                from .toolbox import toolbox_assembly
                made_json = toolbox_assembly(ssp, work)
                container, fmu = made_json.name, made_json.with_suffix(".fmu")
            made = subprocess.run([str(Path(sys.executable).parent / "fmucontainer"), "-container", container,
                                   "-fmu-directory", "."], cwd=work, capture_output=True, text=True, timeout=600)
            if made.returncode != 0 or not fmu.is_file():
                raise RuntimeError(f"fmucontainer failed: {(made.stderr or made.stdout)[-1500:]}")
            ran = subprocess.run([str(FMUSIM), "--interface-type", "cs", "--start-time", "0", "--stop-time",
                                  repr(stop), "--output-interval", repr(step), "--output-file", "out.csv",
                                  "--logging-on", fmu.name], cwd=work, capture_output=True, text=True,
                                 timeout=3600)
            if ran.returncode != 0:
                raise RuntimeError(f"fmusim failed: {(ran.stderr or ran.stdout)[-1500:]}")
            messages = _messages(made.stdout + made.stderr) + _messages(ran.stdout + ran.stderr)
            columns = _read_csv(work / "out.csv", lambda h: h.replace("_", ".", 1))
            selections = _logged_selections(ran.stdout + ran.stderr)
        return HostRun(host, selections, columns, _kpis(columns, content), messages)
    finally:
        remove(content)
        shutil.rmtree(work, ignore_errors=True)
