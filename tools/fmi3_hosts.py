"""What the hosts here take of FMI 3.0: arrays (fmpy, fmusim, OMSimulator) and Model Exchange (OMSimulator).

Arrays: the measurement behind leaving the quadratic coefficients scalar.

Issue 15 asks for FMI 3.0 arrays where the spec has vectors (the Damper's c0_0..2 etc.), "if the hosts
here read them". This runs the Reference-FMUs' StateSpace (FMI 3.0, array parameters A, B, C, D, x0,
array input u and output y) in each host, once as built (dimensions from structural parameters) and
once with every <Dimension> made a fixed size (start="3", as our coefficients would be), with D at its
default and with D = 2 I (which doubles y when the array parameter is really set): a host reads arrays
when both runs succeed and y moves as D says.

Model Exchange: OMSimulator integrates Model Exchange FMUs in a strongly coupled ("sc") system; this
adds FMI 2.0 and FMI 3.0 ME FMUs (the Reference-FMUs' VanDerPol, and our Vehicle from FMU_DIR if
given) to one and runs it for 1 s.

    .venv/bin/python tools/fmi3_hosts.py [FMU_DIR2 FMU_DIR3]   # needs ../shared/hosts (fmusim, omsimulator,
                                                               # reference-fmus); FMU_DIRn: our FMI n archives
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


_OMS_ME = textwrap.dedent("""
    import sys
    from OMSimulator import Capi as oms
    oms.newModel("m"); oms.addSystem("m.root", 2)   # 2: oms_system_sc, Model Exchange under OMSimulator's solver
    if oms.addSubModel("m.root.x", sys.argv[1]).value != 0:
        sys.exit("addSubModel refused the FMU")
    oms.setStopTime("m", 1.0); oms.instantiate("m")
    if oms.initialize("m").value != 0 or oms.simulate("m").value != 0:
        sys.exit("initialize or simulate failed")
    print("OK")
""")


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
        said = [x.strip() for x in (done.stderr + done.stdout).splitlines() if x.lstrip().startswith("error:")]
        return f"fails ({done.stderr.strip().splitlines()[-1] if done.stderr.strip() else 'no output'}); first " \
               f"error: {said[0] if said else 'none'}"
    return line[0][2:]


def omsimulator_me(fmu: Path, work: Path) -> str:
    done = subprocess.run([sys.executable, "-c", _OMS_ME, str(fmu)], capture_output=True, text=True, timeout=120,
                          cwd=work, env={"PYTHONPATH": str(HOSTS / "omsimulator")})
    if done.returncode == 0 and "OK" in done.stdout:
        return "runs"
    said = [x.strip() for x in (done.stderr + done.stdout).splitlines() if x.lstrip().startswith("error:")]
    return f"refused: {said[0] if said else done.stderr.strip()[-200:]}"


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
        print()
        print("| FMU | OMSimulator sc system (Model Exchange) |")
        print("|---|---|")
        fmus = [HOSTS / "reference-fmus" / v / "VanDerPol.fmu" for v in ("2.0", "3.0")]
        fmus += [Path(d) / "Vehicle.fmu" for d in sys.argv[1:3]]
        for fmu in fmus:
            print(f"| {fmu} | {omsimulator_me(fmu, work)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
