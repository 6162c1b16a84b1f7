"""Every case of scenarios/paper-table4.toml and scenarios/controllers.toml exported (native FMUs) and run in
the third-party hosts (mrcosim.exchange.hosts) and in our master; one JSON line per host and case.

    .venv/bin/python tools/host_runs.py [--stop-time 2] [--hosts omsimulator,ecos,...] [--cases fuzzy,...]

Per line: the selections the host read back and those the archive binds, our KPIs (``jacobi``, the
scenarios' coupling) next to the host's, the relative KPI differences, the largest sample difference
per signal against our ``jacobi`` and ``jacobi-transfer`` runs, and the warning/error lines counted.
``same_as``: the coupling the host's master is (docs/exchange.md, "Which of our couplings each host is")
and, against it, the largest sample difference relative to the signal's range and the number of samples
above 1e-9 of it, over the signals that coupling defines for that host (``compared``: all, or the
outputs without direct feedthrough for ecos; OMSimulator's first row is left out, see the doc).
``same_as_on_its_clock``: the same against that coupling on the host's clock (``HOST_CLOCK``,
master/clock.py), with the number of samples that are not the same bits and the largest time difference
(0.0: the same time points); OMSimulator's first row is compared for the outputs without feedthrough.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from mrcosim.build import REPO, build_all, kind_dir
from mrcosim.exchange.hosts import HOSTS, SELECTORS, available, feedthrough_outputs, run_host
from mrcosim.exchange.libcosim import run_ours
from mrcosim.exchange.ssp_export import export_ssp, read_ssp, remove
from mrcosim.master.scenario import load_scenario

KPI_KEYS = ("rms_body_acceleration", "rms_suspension_deflection", "rms_tyre_deflection")
SAME_AS = {"omsimulator": "jacobi", "omsimulator-python-step": "jacobi", "ecos": "jacobi-transfer",
           "toolbox-assembly": "jacobi-transfer"}
HOST_CLOCK = {"omsimulator": "sum", "omsimulator-python-step": "sum", "ecos": "sum-h"}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--stop-time", type=float, default=2.0)
    p.add_argument("--hosts", default=",".join(HOSTS))
    p.add_argument("--cases", help="comma-separated case names (default: every case)")
    p.add_argument("--seed", type=int, default=2)
    args = p.parse_args(argv)
    fmus = kind_dir("native")
    if not all((fmus / f"{n}.fmu").is_file() for n in ("Road", "Vehicle", "Damper", "Controller")):
        build_all(fmus, kind="native")
    out = Path(tempfile.mkdtemp(prefix="host-runs-"))
    try:
        return _runs(args, fmus, out)
    finally:   # the archives written for the hosts are scratch
        shutil.rmtree(out, ignore_errors=True)


def _runs(args, fmus: Path, out: Path) -> int:
    for scenario in ("paper-table4", "controllers"):
        path = REPO / "scenarios" / f"{scenario}.toml"
        for case in load_scenario(path).cases:
            if args.cases and case.name not in args.cases.split(","):
                continue
            ssp = export_ssp(path, case.name, out=out / f"{scenario}-{case.name}.ssp", seed=args.seed, fmu_dir=fmus,
                             stop_time=args.stop_time)
            # the toolbox's container takes its outputs from the System's connectors, which libcosim and
            # ecos refuse: it gets the archive written with them
            shown = export_ssp(path, case.name, out=out / f"{scenario}-{case.name}-outputs.ssp", seed=args.seed,
                               fmu_dir=fmus, stop_time=args.stop_time, system_outputs=True)
            content = read_ssp(ssp)
            bound = {k: content.parameters[k.split(".")[0]][k.split(".", 1)[1]] for k in SELECTORS
                     if k.split(".", 1)[1] in content.parameters.get(k.split(".")[0], {})}
            remove(content)
            ours = {c: run_ours(ssp, coupling=c) for c in ("jacobi", "jacobi-transfer")}
            on_clock = {(c, k): run_ours(ssp, coupling=c, clock=k) for c, k in
                        {(SAME_AS[h], HOST_CLOCK[h]) for h in HOST_CLOCK if h in args.hosts.split(",")}}
            direct = feedthrough_outputs(fmus)
            for host in args.hosts.split(","):
                why = available(host)
                row = {"scenario": scenario, "case": case.name, "host": host, "stop_time": args.stop_time}
                if why:
                    print(json.dumps({**row, "skipped": why}), flush=True)
                    continue
                try:
                    run = run_host(host, shown if host == "toolbox" else ssp, args.stop_time)
                except RuntimeError as exc:
                    print(json.dumps({**row, "failed": str(exc)[-400:]}), flush=True)
                    continue
                row["message_lines"] = run.messages[:5]
                row["selections"] = {k: run.selections.get(k) for k in bound}
                row["bound"] = bound
                row["kpis"] = {k: run.kpis.get(k) for k in KPI_KEYS}
                row["ours"] = {k: ours["jacobi"].kpis[k] for k in KPI_KEYS}
                row["relative"] = {k: run.kpis[k] / ours["jacobi"].kpis[k] - 1.0 for k in KPI_KEYS if k in run.kpis}
                row["relative_vs_jacobi_transfer"] = {k: run.kpis[k] / ours["jacobi-transfer"].kpis[k] - 1.0
                                                      for k in KPI_KEYS if k in run.kpis}
                for c, mine in ours.items():
                    n = min(len(mine.columns["time"]), len(run.columns["time"]))
                    diffs = {s: float(np.max(np.abs(run.columns[s][:n] - mine.columns[s][:n])))
                             for s in mine.columns if s != "time" and s in run.columns}
                    worst = max(diffs, key=diffs.get)
                    row[f"max_sample_diff_vs_{c}"] = [worst, diffs[worst]]
                same = SAME_AS.get(host)
                if same:
                    mine = ours[same].columns
                    first = 1 if host.startswith("omsimulator") else 0
                    signals = [x for x in mine if x != "time" and x in run.columns
                               and not (host == "ecos" and x in direct)]
                    n = min(len(mine["time"]), len(run.columns["time"]))
                    rel = {x: np.abs(run.columns[x][first:n] - mine[x][first:n]) / (np.ptp(mine[x][:n]) or 1.0)
                           for x in signals}
                    worst = max(rel, key=lambda x: rel[x].max())
                    row["same_as"] = {"coupling": same, "compared": "outputs without feedthrough" if host == "ecos"
                                      else "all outputs", "worst": [worst, float(rel[worst].max())],
                                      "samples_over_1e-9": int(sum(np.sum(v > 1e-9) for v in rel.values())),
                                      "samples": n - first, "time_diff": float(np.max(np.abs(
                                          run.columns["time"][:n] - mine["time"][:n])))}
                if host in HOST_CLOCK:
                    row["same_as_on_its_clock"] = _on_clock(run.columns, on_clock[(same, HOST_CLOCK[host])].columns,
                                                            host, direct, HOST_CLOCK[host])
                row["messages"] = len(run.messages)
                print(json.dumps(row), flush=True)
    return 0


def _on_clock(host: dict, mine: dict, name: str, direct: set, clock: str) -> dict:
    """Host vs our run on the host's clock: largest relative difference, samples not the same bits."""
    n = min(len(mine["time"]), len(host["time"]))
    signals = [x for x in mine if x != "time" and x in host and not (name == "ecos" and x in direct)]
    off, worst, samples = 0, ["", 0.0], 0
    for x in signals:
        a, b = host[x][:n], mine[x][:n]
        differ = a != b
        if name.startswith("omsimulator") and x in direct:   # its first row: written before the inputs are set
            differ[0] = False
        rel = np.abs(a - b) / (np.ptp(b) or 1.0)
        rel[~differ] = 0.0
        off += int(differ.sum())
        samples += n
        if rel.max() > worst[1]:
            worst = [x, float(rel.max())]
    return {"clock": clock, "rows": [len(host["time"]), len(mine["time"])], "worst": worst,
            "samples_not_same_bits": off, "values_compared": samples,
            "time_diff": float(np.max(np.abs(host["time"][:n] - mine["time"][:n])))}


if __name__ == "__main__":
    sys.exit(main())
