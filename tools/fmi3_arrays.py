"""Do the hosts here read FMI 3.0 arrays? The measurement behind leaving the quadratic coefficients scalar.

Issue 15 asks for FMI 3.0 arrays where the spec has vectors (the Damper's c0_0..2 etc.), "if the hosts
here read them". This runs the Reference-FMUs' StateSpace (FMI 3.0, array parameters A, B, C, D, x0,
array input u and output y) in each host, once as built (dimensions from structural parameters) and
once with every <Dimension> made a fixed size (start="3", as our coefficients would be), with D at its
default and with D = 2 I (which doubles y when the array parameter is really set): a host reads arrays
when both runs succeed and y moves as D says.

    .venv/bin/python tools/fmi3_arrays.py      # needs ../shared/hosts (fmusim, omsimulator, reference-fmus)
"""
from __future__ import annotations

import re
import subprocess
import sys
import tempfile
import textwrap
import zipfile
from pathlib import Path

HOSTS = Path(__file__).resolve().parents[1].parent / "shared" / "hosts"
STATESPACE = HOSTS / "reference-fmus" / "3.0" / "StateSpace.fmu"
D2 = [2.0, 0, 0, 0, 2.0, 0, 0, 0, 2.0]
STOP = 0.1

_OMS = textwrap.dedent("""
    import sys
    from OMSimulator import Capi as oms
    fmu, d = sys.argv[1], sys.argv[2] == "D2"
    oms.newModel("m"); oms.addSystem("m.root", 1); oms.addSubModel("m.root.ss", fmu)
    oms.setStopTime("m", %r); oms.instantiate("m")
    if d and oms.setReal("m.root.ss.D", 2.0).value != 0:
        sys.exit("setReal of the array parameter D refused")
    if oms.initialize("m").value != 0:
        sys.exit("initialize failed")
    oms.simulate("m")
    value, status = oms.getReal("m.root.ss.y")
    if status.value != 0:
        sys.exit("getReal of the array output y refused")
    print("Y", value)
""" % STOP)


def fixed_size(src: Path, out: Path) -> Path:
    """StateSpace with every dimension a fixed size of 3 (its structural parameters' start values)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = re.sub(rb'<Dimension valueReference="\d+"/>', b'<Dimension start="3"/>', data)
            zout.writestr(item, data)
    return out


def fmpy_run(fmu: Path, d2: bool) -> str:
    from fmpy import simulate_fmu
    try:
        result = simulate_fmu(str(fmu), fmi_type="CoSimulation", stop_time=STOP, output=["y"],
                              start_values={"D": D2} if d2 else {})
    except Exception as exc:
        return f"error: {exc}"
    return " ".join(f"{v:.6g}" for v in result["y"][-1])


def fmusim_run(fmu: Path, d2: bool, work: Path) -> str:
    out = work / "fmusim.csv"
    cmd = [str(HOSTS / "fmusim"), "--interface-type", "cs", "--stop-time", str(STOP), "--output-interval",
           str(STOP / 2), "--output-file", str(out)]
    if d2:
        cmd += ["--start-value", "D", " ".join(f"{v:g}" for v in D2)]
    done = subprocess.run([*cmd, str(fmu)], capture_output=True, text=True, timeout=120)
    if done.returncode != 0 or not out.is_file():
        return f"error: exit {done.returncode} {done.stderr.strip()[-200:]}"
    return " ".join(f"{float(v):.6g}" for v in out.read_text().strip().splitlines()[-1].split(",", 1)[1].split())


def omsimulator_run(fmu: Path, d2: bool, work: Path) -> str:
    done = subprocess.run([sys.executable, "-c", _OMS, str(fmu), "D2" if d2 else "-"], capture_output=True,
                          text=True, timeout=120, cwd=work, env={"PYTHONPATH": str(HOSTS / "omsimulator")})
    line = [x for x in done.stdout.splitlines() if x.startswith("Y ")]
    if done.returncode != 0 or not line:
        said = [x for x in (done.stderr + done.stdout).splitlines() if "error" in x.lower()]
        return f"error: {(done.stderr.strip().splitlines() or ['?'])[-1]}; first FMU/host error: " \
               f"{said[0].strip() if said else 'none'}"
    return line[0][2:]


def main() -> int:
    if not STATESPACE.is_file():
        print(f"{STATESPACE} not found (../shared/hosts/README.md)")
        return 2
    with tempfile.TemporaryDirectory(prefix="mrcosim-fmi3-arrays-") as tmp:
        work = Path(tmp)
        variants = {"structural dimensions": STATESPACE, "fixed dimensions": fixed_size(STATESPACE, work / "ss.fmu")}
        print("| host | dimensions | y(0.1 s), D default | y(0.1 s), D = 2 I |")
        print("|---|---|---|---|")
        for host, run in (("fmpy", lambda f, d: fmpy_run(f, d)), ("fmusim", lambda f, d: fmusim_run(f, d, work)),
                          ("OMSimulator", lambda f, d: omsimulator_run(f, d, work))):
            for label, fmu in variants.items():
                print(f"| {host} | {label} | {run(fmu, False)} | {run(fmu, True)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
