"""Run the win64 DLLs of the native FMUs under wine and compare them with the linux64 binaries, bit for bit.

For every native FMU and variant, the same FMI call sequence (parameters, inputs, 200 steps of
1 ms, FMU state get/set, serialize/deserialize, terminate, free) runs twice through
``native/fmu_script_host.c``: cross-compiled for x86_64-windows-gnu (zig) and loading the DLL with
LoadLibrary under wine, and compiled for this Linux host loading the linux64 .so with dlopen.
Both runs must accept every call; the printed values (%.17g) are compared bit for bit and every
difference is reported (count, ulp, relative). Exits 1 when a run fails or a value differs by more
than --max-rel (1e-12). The FMU code is the same; the C runtime's libm is not: wine's (like
Microsoft's UCRT, and macOS's libm) rounds sin, cos, exp, tanh, atan2 differently from glibc in
the last bit for a few % of arguments, so the models that call them differ by an ulp or so.

Not part of ``make test``: wine is not on every machine (``make wine-test`` runs this). Without
wine it prints why it skipped and exits 0.

    .venv/bin/python tools/wine_test.py [--wine PATH] [--keep DIR]
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from fmpy import read_model_description

from mrcosim.archive import extract
from mrcosim.build import all_specs, build_all
from mrcosim.native import toolchain
from mrcosim.spec import NOMINAL_INPUTS

SCRIPT_HOST = Path(toolchain.__file__).parent / "fmu_script_host.c"
CSV = "distance,height\n0,0\n0.5,0.002\n1.0,-0.001\n2.5,0.004\n"
VARIANTS = {
    "Road": [("iso8608", {"roughness_class": "D", "seed": 3}), ("iso8608_sines", {"profile": "iso8608_sines"}),
             ("bump", {"profile": "bump", "bump.position": 0.5, "speed": 10.0}), ("sine", {"profile": "sine"}),
             ("csv", {"profile": "csv", "csv.file": "{csv}", "speed": 10.0})],
    "Vehicle": [("default", {})],
    "Damper": [("tanh", {}), ("tanh-lag", {"lag.time_constant": 0.004}), ("bouc_wen", {"variant": "bouc_wen"}),
               ("bingham", {"variant": "bingham"}), ("linear", {"variant": "linear"})],
    "Controller": [(law, {"variant": law}) for law in all_specs()["Controller"].variants],
    "Actuator": [("default", {})],
}


def find_wine(explicit: str | None) -> str | None:
    candidates = [explicit] if explicit else [shutil.which("wine64"), shutil.which("wine"), "/usr/lib/wine/wine64"]
    return next((c for c in candidates if c and Path(c).is_file() and os.access(c, os.X_OK)), None)


def windows_path(path: Path) -> str:
    """Wine's Z: drive is the Unix root."""
    return "Z:" + str(path.resolve()).replace("/", "\\")


def commands(md, values: dict, inputs: dict) -> list[str]:
    var = {v.name: v for v in md.modelVariables}

    def setting(name, value):
        v = var[name]
        kind = {"Real": "r", "Integer": "i", "Boolean": "b", "String": "s"}[v.type]
        text = repr(float(value)) if v.type == "Real" else value if v.type == "String" else str(int(value))
        return f"{kind}:{v.valueReference}={text}"

    outs = [f"o:{v.valueReference}" for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    from mrcosim.exchange.compliance import with_codes
    return (["inst", "setup=0", *(setting(k, v) for k, v in with_codes(md, values).items()), "enter",
             *(setting(k, v) for k, v in inputs.items()), "exit", *outs, "row", "steps=200,0.001", "sget",
             "steps=50,0.001", "sset", "steps=50,0.001", "ser", "deser", "sset", "steps=50,0.001", "sfree",
             "term", "free"])


def _differences(rows_a: list[str], rows_b: list[str]) -> tuple[int, int, int, float]:
    """(values compared, values that differ, largest distance in ulp, largest relative difference)."""
    import struct

    def ordinal(x: float) -> int:
        i = struct.unpack("<q", struct.pack("<d", x))[0]
        return i if i >= 0 else -(i & 0x7FFFFFFFFFFFFFFF)
    n = count = worst_ulp = 0
    worst_rel = 0.0
    for a_row, b_row in zip(rows_a, rows_b):
        for a, b in zip(a_row.split(","), b_row.split(",")):
            x, y = float(a), float(b)
            n += 1
            if x != y:
                count += 1
                worst_ulp = max(worst_ulp, abs(ordinal(x) - ordinal(y)))
                worst_rel = max(worst_rel, abs(x - y) / max(abs(x), abs(y)))
    return n, count, worst_ulp, worst_rel


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--wine", help="wine loader (default: wine64, wine or /usr/lib/wine/wine64)")
    parser.add_argument("--keep", help="build into this folder and keep it")
    parser.add_argument("--max-rel", type=float, default=1e-12,
                        help="largest relative difference accepted between win64 and linux64 (default 1e-12, the "
                             "parity bar of the native flavour)")
    args = parser.parse_args(argv)
    wine = find_wine(args.wine)
    if wine is None:
        print("wine-test: skipped: no wine here (wine64, wine or /usr/lib/wine/wine64); on Debian/Ubuntu "
              "`apt-get install wine64` provides it")
        return 0
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="mrcosim-wine-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        import fmpy
        headers = Path(fmpy.__file__).parent / "c-code"
        fmus = work / "fmus"
        build_all(fmus, kind="native", platforms=("linux64", "win64"))
        win_host = toolchain.compile_executable([SCRIPT_HOST], work / "fmu_script_host.exe", "win64",
                                                include_dirs=[headers])
        linux_host = toolchain.compile_executable([SCRIPT_HOST], work / "fmu_script_host", "host",
                                                  include_dirs=[headers])
        (work / "road.csv").write_text(CSV, encoding="utf-8")
        env = {**os.environ, "WINEDEBUG": "-all"}
        env.setdefault("WINEPREFIX", str(work / "wineprefix"))
        version = subprocess.run([wine, "--version"], capture_output=True, text=True).stdout.strip()
        print(f"wine-test: {version or wine}; the same calls on win64 (wine) and linux64, outputs compared bit for bit")
        failures = differing = 0
        for name in sorted(VARIANTS):
            folder = work / "unpacked" / name
            extract(fmus / f"{name}.fmu", folder)
            md = read_model_description(str(folder / "modelDescription.xml"))
            ident = md.coSimulation.modelIdentifier
            for vid, values in VARIANTS[name]:
                def run(host_cmd, csv_path):
                    vals = {k: (v.replace("{csv}", csv_path) if isinstance(v, str) else v) for k, v in values.items()}
                    start = time.perf_counter()
                    done = subprocess.run([*host_cmd, md.guid, "file:///nonexistent",
                                           *commands(md, vals, NOMINAL_INPUTS.get(name, {}))],
                                          capture_output=True, text=True, env=env, timeout=600)
                    return done, time.perf_counter() - start
                win, win_s = run([wine, str(win_host), "--library", windows_path(folder / "binaries" / "win64" /
                                                                                  f"{ident}.dll")],
                                 windows_path(work / "road.csv"))
                lin, _ = run([str(linux_host), "--library", str(folder / "binaries" / "linux64" / f"{ident}.so")],
                             str(work / "road.csv"))
                win_rows, lin_rows = win.stdout.split(), lin.stdout.split()
                ran = win.returncode == 0 and lin.returncode == 0 and len(win_rows) == len(lin_rows) == 351
                if not ran:
                    failures += 1
                    last = (win.stderr if win.returncode else lin.stderr).strip().splitlines()[-1:]
                    detail = (f"FAILED: wine exit {win.returncode}, linux exit {lin.returncode}, "
                              f"rows {len(win_rows)}/{len(lin_rows)}: {last}")
                else:
                    n, count, worst_ulp, worst_rel = _differences(win_rows, lin_rows)
                    if count == 0:
                        detail = "identical"
                    else:
                        detail = f"{count} of {n} values differ, at most {worst_ulp} ulp ({worst_rel:.2g} relative)"
                        if worst_rel > args.max_rel:
                            failures += 1
                            detail += f": FAILED (> {args.max_rel:g})"
                        else:
                            differing += 1
                print(f"  {name:<11}{vid:<20}{len(win_rows):>5} rows  {detail}  (wine {win_s:.1f} s)")
        print(f"wine-test: {failures} failed; {differing} case(s) differ in the last bits (within {args.max_rel:g} "
              "relative); the rest identical. The differences come from the C runtime's libm (sin, cos, exp, tanh, "
              "atan2, ... differ from glibc's by 1-2 ulp on a few % of arguments), not from the FMU code.")
        return 1 if failures else 0
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
