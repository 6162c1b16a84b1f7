"""Model Exchange of each native FMU run by fmusim (Reference-FMUs' host) against its co-simulation.

    .venv/bin/python tools/me_fmusim.py [--fmus build/fmus/native] [--fmusim ../shared/hosts/fmusim]

Per FMU, one line: the largest difference of the compared variables (the states, or the outputs of
the functions of time) between ``fmusim --interface-type me`` (explicit Euler at h = 4e-5, 2e-5,
1e-5 s, whose step is fmusim's output interval; CVODE at relative tolerance 1e-4, 1e-6, 1e-8) and
``fmusim --interface-type cs`` at 1 ms, relative to the variable's range in CS, on the 1 ms grid.
Inputs are exact functions of time written to a CSV at 1 ms (fmusim interpolates them linearly: the
ramps are exact). The CS reference of the Damper takes RK4 sub-steps of 1 us.
"""
from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from mrcosim.exchange.me_hosts import fmusim_args, rows_at

REPO = Path(__file__).resolve().parents[1]
STOP = 0.3
CASES = {   # FMU: (start values, inputs name -> f(t), compared variables)
    "Road": ({}, {}, ("road_height", "road_velocity")),
    "Actuator": ({"cycles_per_level": "1"}, {}, ("suspension_deflection", "current")),
    "Vehicle": ({}, {"road_height": lambda t: 0.01, "damper_force": lambda t: 50.0},
                ("body_displacement", "wheel_displacement")),
    "Damper": ({"variant": "2", "max_internal_step": "1e-6"},   # bouc_wen
               {"suspension_deflection": lambda t: 0.05 * t, "suspension_velocity": lambda t: 0.05,
                "current": lambda t: 0.2}, ("bouc_wen.z", "bouc_wen.y", "bouc_wen.u")),
    "Controller": ({"variant": "5"},   # skyhook_continuous
                   {"body_acceleration": lambda t: math.sin(20 * t), "body_velocity": lambda t: 0.3 * math.cos(15 * t),
                    "wheel_velocity": lambda t: 0.1 * math.sin(40 * t),
                    "suspension_deflection": lambda t: 0.01 * math.sin(7 * t),
                    "suspension_velocity": lambda t: 0.2 * math.cos(9 * t)}, ("current",)),
}
RUNS = [("euler h=4e-5", ["--solver", "euler"], "4e-5"), ("euler h=2e-5", ["--solver", "euler"], "2e-5"),
        ("euler h=1e-5", ["--solver", "euler"], "1e-5"),
        ("cvode rtol=1e-4", ["--solver", "cvode", "--tolerance", "1e-4"], "0.001"),
        ("cvode rtol=1e-6", ["--solver", "cvode", "--tolerance", "1e-6"], "0.001"),
        ("cvode rtol=1e-8", ["--solver", "cvode", "--tolerance", "1e-8"], "0.001")]


def _input_file(folder: Path, name: str, inputs: dict) -> Path | None:
    if not inputs:
        return None
    path = folder / f"{name}_in.csv"
    lines = ["time," + ",".join(inputs)]
    for k in range(int(round(STOP / 1e-3)) + 1):
        t = k * 1e-3
        lines.append(",".join([repr(t)] + [repr(float(f(t))) for f in inputs.values()]))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _run(fmusim: Path, fmu: Path, interface: str, extra, start: dict, inputs: Path | None, out: Path, interval: str,
         names) -> np.ndarray:
    done = subprocess.run(fmusim_args(fmu, interface, STOP, interval, out, start_values=start, inputs=inputs,
                                      outputs=names, extra=extra, fmusim=fmusim),
                          capture_output=True, text=True, timeout=600)
    if done.returncode != 0:
        raise SystemExit(f"{fmu.name}: fmusim --interface-type {interface} failed: {(done.stdout + done.stderr)[-400:]}")
    return np.genfromtxt(out, delimiter=",", names=True, deletechars="")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmus", type=Path, default=REPO / "build" / "fmus" / "native")
    parser.add_argument("--fmusim", type=Path, default=REPO.parent / "shared" / "hosts" / "fmusim")
    args = parser.parse_args(argv)
    if not args.fmusim.is_file():
        print(f"{args.fmusim}: no fmusim here", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="me-fmusim-") as tmp:
        folder = Path(tmp)
        for name, (start, inputs, names) in CASES.items():
            fmu = args.fmus / f"{name}.fmu"
            signal = _input_file(folder, name, inputs)
            cs = _run(args.fmusim, fmu, "cs", [], start, signal, folder / f"{name}-cs.csv", "0.001", names)
            cells = [name]
            for label, extra, interval in RUNS:
                me = rows_at(_run(args.fmusim, fmu, "me", extra, start, signal, folder / f"{name}-me.csv", interval,
                                  names), cs["time"])
                ref = rows_at(cs, me["time"])
                worst = max(float(np.max(np.abs(me[n] - ref[n]))) / (float(np.ptp(cs[n])) or 1.0) for n in names)
                cells.append(f"{label}: {worst:.3g} ({len(me)}/{len(cs)} points)")
            print(" | ".join(cells), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
