"""Our FMUs as Model Exchange in third-party hosts: OMSimulator runs the loop, fmusim one FMU at a time.

- ``omsimulator_me(ssp, stop, method, value)``: the exported ``.ssp`` in OMSimulator's new SSP API
  with every component in ONE solver unit, which makes the root a strongly coupled (sc) system: its
  FMUs are instantiated as Model Exchange and integrated by that system's solver (``cvode`` with a
  relative tolerance, or ``euler`` with a fixed step). OMSimulator's ``--mode=me`` flag is set too, but
  it only picks the interface of a single FMU run on its own; in a system the system type decides.
  OMSimulator 3.0.0-114 refuses FMI 3.0 FMUs in an sc system ("Unsupported FMI version: 3"), so the
  loop runs with the FMI 2.0 archives.
- ``fmusim_me(fmu, ...)``: fmusim (Reference-FMUs) simulates ONE FMU from an input file; it cannot
  run a loop (it has no connections). ``replay_inputs`` writes the inputs a co-simulation run recorded
  so that fmusim applies them as the co-simulation did: held over each communication step (two rows per
  communication point, fmusim's "discrete change of a continuous variable"), except the named
  ``ramped`` inputs (the road height, whose rate the co-simulation Vehicle integrates as a first-order
  hold), which it interpolates linearly between the points.

Both run in a child process (OMSimulator keeps process-wide state; fmusim is a program) and return
``time`` + ``Component.variable`` columns (a row written before and after an event keeps the after).
"""
from __future__ import annotations

import json
import subprocess
import tempfile
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .hosts import FMUSIM, OMSIMULATOR_DIR, _child, _read_csv, available

_OMS_ME = textwrap.dedent("""
    import json, os, sys, zipfile
    import xml.etree.ElementTree as ET
    from OMSimulator import SSP, Capi, CRef
    ssp, stop, work, method, value, interval = sys.argv[1:7]
    stop, value, interval = float(stop), float(value), float(interval)
    os.chdir(work)
    Capi.setCommandLineOption("--mode=me")
    SSD = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"
    root = ET.fromstring(zipfile.ZipFile(ssp).read("SystemStructure.ssd"))
    system = root.find(SSD + "System").get("name")
    names = [c.get("name") for c in root.iter(SSD + "Component")]
    model = SSP(ssp)
    # our SSD's org.openmodelica FixedStepMaster annotation lands in the same list of solvers, as XML
    # attributes without a "name", on which instantiate() fails (KeyError 'name'): the ME run replaces it
    model.activeVariant.system.solvers = []
    options = {"name": "me", "method": method}
    options["tolerance" if method == "cvode" else "stepSize"] = value
    model.newSolver(options)
    for name in names:
        model.setSolver(CRef(system, name), "me")
    inst = model.instantiate()
    inst.setLogFile("oms.log")
    inst.setResultFile("res.csv")
    inst.setStopTime(stop)
    if method == "cvode":   # the result grid; samples of the Controller are time events of its own
        inst.setVariableStepSize(interval / 10, 1e-12, interval)
    inst.setLoggingInterval(interval)
    inst.initialize(); inst.simulate(); inst.terminate(); inst.delete()
    log = open("oms.log", encoding="utf-8", errors="replace").read()
    print("RESULT " + json.dumps({"system": system, "log": log.splitlines()[-60:]}))
""")


@dataclass
class MeHostRun:
    host: str
    columns: dict[str, np.ndarray]
    messages: list[str] = field(default_factory=list)
    log: list[str] = field(default_factory=list)


def omsimulator_me(ssp, stop: float, method: str = "cvode", value: float = 1e-6, interval: float = 1e-3) -> MeHostRun:
    """The .ssp in OMSimulator with every FMU as Model Exchange (module docstring)."""
    why = available("omsimulator")
    if why:
        raise RuntimeError(f"omsimulator: {why}")
    if method not in ("cvode", "euler"):
        raise ValueError(f"OMSimulator's sc solvers are cvode and euler, got {method!r}")
    work = Path(tempfile.mkdtemp(prefix="mrcosim-oms-me-"))
    try:
        out, messages = _child(_OMS_ME, [str(Path(ssp).resolve()), repr(stop), str(work), method, repr(value),
                                         repr(interval)], str(OMSIMULATOR_DIR))
        prefix = out["system"] + "."
        columns = on_grid(_read_csv(work / "res.csv", lambda h: h[len(prefix):] if h.startswith(prefix) else None),
                          interval)
        problems = [ln for ln in out["log"] if "| warning:" in ln or "| error:" in ln]
        return MeHostRun("omsimulator-me", columns, messages + problems, out["log"])
    finally:
        import shutil
        shutil.rmtree(work, ignore_errors=True)


def replay_inputs(path: Path, time: np.ndarray, inputs: dict[str, np.ndarray], ramped: tuple[str, ...] = (),
                  substeps: int = 1) -> None:
    """fmusim's input CSV: ``inputs`` (FMU input name -> value at each communication point ``time``) held
    over each step (a second row at each point: fmusim's event for "a discrete change of a continuous
    variable"); the ``ramped`` ones interpolated linearly at ``substeps`` points per step. fmusim applies
    its inputs at its output points and holds them while it integrates to the next, so a ramp is a
    staircase of ``substeps`` treads per step (its output interval must be the step / substeps)."""
    names = list(inputs)
    lines = ["time," + ",".join(names)]

    def row(t, values):
        lines.append(",".join([repr(float(t))] + [repr(float(v)) for v in values]))
    for k, t in enumerate(time):
        if k > 0:   # the values that held up to t_k, then the new ones
            row(t, [inputs[n][k] if n in ramped else inputs[n][k - 1] for n in names])
        row(t, [inputs[n][k] for n in names])
        if k + 1 < len(time):
            for j in range(1, substeps):
                f = j / substeps
                row(t + f * (time[k + 1] - t), [inputs[n][k] + f * (inputs[n][k + 1] - inputs[n][k]) if n in ramped
                                                else inputs[n][k] for n in names])
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def fmusim_args(fmu, interface: str, stop: float, interval, out, *, start_values: dict | None = None,
                inputs=None, outputs=(), extra=(), fmusim=None) -> list[str]:
    """The command line of fmusim (``fmusim``, default ``FMUSIM``) for one run of ``fmu`` (``interface``
    "cs" or "me"), from t = 0 unless ``extra`` says otherwise; start values as fmusim reads them
    (Booleans lower-case)."""
    args = [str(fmusim or FMUSIM), "--interface-type", interface, "--stop-time", str(stop), "--output-interval", str(interval),
            "--output-file", str(out), *extra]
    for var, value in (start_values or {}).items():
        args += ["--start-value", var, str(value).lower() if isinstance(value, bool) else str(value)]
    if inputs:
        args += ["--input-file", str(inputs)]
    for name in outputs:
        args += ["--output-variable", name]
    return args + [str(fmu)]


def rows_at(data: np.ndarray, times) -> np.ndarray:
    """The rows of an fmusim result (a structured array with ``time``) at ``times``, to 1e-9 s; of a
    time written twice (before and after an event) the last row."""
    keys = np.round(data["time"], 9)
    _, last = np.unique(keys[::-1], return_index=True)
    rows = data[::-1][last]
    return rows[np.isin(np.round(rows["time"], 9), np.round(times, 9))]


def fmusim_me(fmu, stop: float, interval: float, start_values: dict[str, object], inputs: dict[str, np.ndarray],
              time: np.ndarray, outputs: list[str], *, ramped: tuple[str, ...] = (), solver: str = "cvode",
              tolerance: float = 1e-8, name: str | None = None, substeps: int = 1) -> MeHostRun:
    """One FMU in fmusim as Model Exchange on recorded inputs (module docstring); columns are
    ``name.output`` (``name``: the component, default the FMU's stem)."""
    if not FMUSIM.is_file():
        raise RuntimeError(f"fmusim not found at {FMUSIM} (../shared/hosts/README.md)")
    name = name or Path(fmu).stem
    work = Path(tempfile.mkdtemp(prefix="mrcosim-fmusim-me-"))
    try:
        extra = ["--solver", solver, "--start-time", repr(float(time[0]))]
        if solver == "cvode":
            extra += ["--tolerance", repr(tolerance)]
        if inputs:
            replay_inputs(work / "in.csv", time, inputs, ramped, substeps)
        args = fmusim_args(Path(fmu).resolve(), "me", repr(stop), repr(interval / substeps), "out.csv",
                           start_values=start_values, inputs="in.csv" if inputs else None, outputs=outputs,
                           extra=extra)
        done = subprocess.run(args, cwd=work, capture_output=True, text=True, timeout=3600)
        if done.returncode != 0 or not (work / "out.csv").is_file():
            raise RuntimeError(f"fmusim {name} failed (exit {done.returncode}): {(done.stderr or done.stdout)[-1500:]}")
        columns = on_grid(_read_csv(work / "out.csv", lambda h: f"{name}.{h.strip(chr(34))}"), interval)
        messages = [ln for ln in (done.stdout + done.stderr).splitlines() if ln.strip()]
        return MeHostRun("fmusim-me", columns, messages)
    finally:
        import shutil
        shutil.rmtree(work, ignore_errors=True)


def on_grid(columns: dict[str, np.ndarray], interval: float) -> dict[str, np.ndarray]:
    """The columns at the output grid k * interval. A host also writes rows at its events (OMSimulator
    at every Controller sample) and, with a fixed-step solver, at the first step at or after each
    interval (OMSimulator's euler at 1e-4 s logs 0.0101, 0.0202, ... for an interval of 0.01 s): a grid
    time the host wrote is taken as written (the row after the event: ``_read_csv`` keeps the last
    row of a repeated time), any other is interpolated linearly between its neighbours."""
    t = columns["time"]
    grid = np.arange(int(round(t[-1] / interval)) + 1) * interval
    return {"time": grid, **{n: np.interp(grid, t, v) for n, v in columns.items() if n != "time"}}


def describe(run: MeHostRun) -> str:
    return json.dumps({"host": run.host, "columns": sorted(run.columns), "messages": run.messages[:10]})
