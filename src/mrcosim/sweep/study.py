"""Running a sweep: tasks, the persisted points, the tidy table, the plots.

Output folder::

    sweep.json         the sweep, resolved (scenario, cases, seeds, axes and every sampled value)
    points/KEY.json    one per finished point, written atomically as it finishes
    points.parquet     the tidy table, one row per point (pyarrow)
    points.csv         the same table as CSV
    series/*.csv       time series per point (only with series=True)
    plots/*.png        each KPI against each axis (mean and spread over seeds);
                       comfort vs road holding with the Pareto front
    pareto.csv         the non-dominated designs (case and axis values)

The folder gets every protection of ``mrcosim run``'s (``results.study_output``):
checked before anything runs, a user's own files refused (never overwritten),
a manifest marking it a sweep's, the lock against a second sweep or run into
it for the whole sweep, every file written atomically; a full disk is one line
(``OutputError``), the points finished before it stay, and no temporary file
is left.

A point's KEY hashes everything its results depend on (``point.point_key``):
running the same sweep again skips every point whose file exists, so an
interrupted sweep resumes where it stopped. A failed simulation is a result
(status ``failed`` with its error) and is not re-run; a point the engine lost
(status ``lost``) is not persisted and runs again next time.
"""
from __future__ import annotations

import csv
import io
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..master.results import KPI_UNITS, atomic_file, check_output, study_output, write_atomic, writing
from .definition import Sweep, SweepPoint, point_scenario
from .engine import Engine
from .point import STATUS_FAILED, STATUS_LOST, STATUS_OK, Bundle, PointTask, point_key

COMFORT = "rms_body_acceleration_wk"      # ISO 2631-1 Wk-weighted RMS body acceleration, m/s2
ROAD_HOLDING = "rms_dynamic_tyre_load"    # RMS dynamic tyre load kt * tyre deflection, N


def bundle_for(scenario, fmu_dir=None) -> tuple[Bundle, str]:
    """The FMUs and the SSD a scenario's points need, as bytes."""
    from ..master.run import fmu_paths
    from ..master.ssp import read_ssd
    system = read_ssd(scenario.system_path)
    paths = sorted(set(fmu_paths(system, fmu_dir).values()))
    return Bundle.from_paths(paths + [scenario.system_path]), scenario.system_path.name


class Store:
    """Finished points, one JSON file each under ``points/``."""

    def __init__(self, out: Path, kind: str = "sweep"):
        self.out, self.kind = Path(out), kind
        self.folder = self.out / "points"

    def load(self, key: str) -> dict | None:
        path = self.folder / f"{key}.json"
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except (FileNotFoundError, json.JSONDecodeError):
            return None

    def save(self, record: dict) -> None:
        text = json.dumps(record, indent=1, allow_nan=True) + "\n"
        with writing(self.out, self.kind):
            write_atomic(self.folder / f"{record['key']}.json", text.encode("utf-8"))


@dataclass
class SweepOutcome:
    rows: list[dict]
    ran: int = 0
    skipped: int = 0
    interrupted: bool = False
    written: list[Path] = field(default_factory=list)
    wall_time: float = 0.0

    def count(self, status: str) -> int:
        return sum(r["status"] == status for r in self.rows)


def make_tasks(sweep: Sweep, bundle: Bundle, system_file: str, series: bool) -> list[tuple[SweepPoint, PointTask]]:
    out = []
    for point in sweep.points():
        scenario = point_scenario(sweep, point)
        out.append((point, PointTask(point_key(scenario, bundle, system_file), scenario, system_file, series)))
    return out


def record_of(point: SweepPoint, task: PointTask, result: dict) -> dict:
    return {"key": task.key, "index": point.index, "case": point.case, "seed": point.seed, "axes": point.axes,
            "kpis": result.get("kpis", {}), "wall_time": result.get("wall_time", 0.0),
            "status": result["status"], "error": result.get("error", "")}


def run_sweep(sweep: Sweep, out: Path, *, workers: int | None = None, scheduler: str | None = None,
              client=None, series: bool = False, progress: bool = True, fmu_dir=None, plots: bool = True,
              log=None, engine_options: dict | None = None) -> SweepOutcome:
    """Run the sweep's missing points, then write the table and plots (also after Ctrl-C); a folder that
    cannot take them is a results.OutputError, before anything runs. ``engine_options``: more keywords
    of ``Engine`` (security, dashboard)."""
    start = time.perf_counter()
    out = Path(out)
    check_output(out, "sweep")
    with study_output(out, "sweep", sweep.scenario.name):
        return _run_sweep(sweep, out, start, workers=workers, scheduler=scheduler, client=client, series=series,
                          progress=progress, fmu_dir=fmu_dir, plots=plots, log=log, engine_options=engine_options)


def _run_sweep(sweep, out, start, *, workers, scheduler, client, series, progress, fmu_dir, plots, log,
               engine_options):
    bundle, system_file = bundle_for(sweep.scenario, fmu_dir)
    pairs = make_tasks(sweep, bundle, system_file, series)
    store = Store(out)
    with writing(out, "sweep"):
        write_atomic(out / "sweep.json", (json.dumps(sweep.resolved(), indent=1) + "\n").encode())
    records: dict[str, dict] = {}
    todo = []
    for point, task in pairs:
        rec = store.load(task.key)
        if rec is not None and rec.get("status") in (STATUS_OK, STATUS_FAILED) and \
                (not series or _series_path(out, point, task).is_file()):
            records[task.key] = {**rec, "index": point.index, "axes": point.axes}
        else:
            todo.append((point, task))
    outcome = SweepOutcome([], skipped=len(pairs) - len(todo))
    point_of = {task.key: point for point, task in todo}

    def on_result(task: PointTask, result: dict) -> None:
        point = point_of[task.key]
        rec = record_of(point, task, result)
        records[task.key] = rec
        outcome.ran += 1
        with writing(out, "sweep"):
            if series and "columns" in result:
                _write_series(_series_path(out, point, task), result["columns"])
            if rec["status"] != STATUS_LOST:
                store.save(rec)

    bar = None
    if progress and todo:
        from tqdm import tqdm
        bar = tqdm(total=len(todo), unit="point", desc=sweep.scenario.name, disable=None, smoothing=0.1)
    try:
        if todo:
            with Engine(workers, scheduler, client=client, **(engine_options or {})) as engine:
                if log:
                    log(f"{len(todo)} point(s) to run ({outcome.skipped} already done) on {engine.describe()}")
                engine.map([t for _, t in todo], bundle, on_result, bar)
    except KeyboardInterrupt:
        outcome.interrupted = True
    finally:
        if bar is not None:
            bar.close()
    outcome.rows = [_row(sweep, records[t.key]) for _, t in pairs if t.key in records]
    with writing(out, "sweep"):
        outcome.written = write_table(sweep, outcome.rows, out)
        if plots and outcome.rows:
            outcome.written += plot_sweep(sweep, outcome.rows, out)
    outcome.wall_time = time.perf_counter() - start
    return outcome


def _write_series(path: Path, columns: dict) -> None:
    import numpy as np
    from ..master.results import write_csv
    with atomic_file(path) as tmp:
        write_csv(tmp, {k: np.asarray(v) for k, v in columns.items()})


def _series_path(out: Path, point: SweepPoint, task: PointTask) -> Path:
    seed = "" if point.seed is None else f"-seed{point.seed}"
    return out / "series" / f"{point.index:05d}-{point.case}{seed}-{task.key[:12]}.csv"


def _row(sweep: Sweep, rec: dict) -> dict:
    row = {"index": rec["index"], "case": rec["case"], "seed": rec["seed"]}
    for key in sweep.axes:
        row[key] = rec["axes"].get(key)
    for key, value in rec["kpis"].items():
        row[key] = value
    row.update(wall_time=rec["wall_time"], status=rec["status"], error=rec.get("error") or "", key=rec["key"])
    return row


def columns_of(sweep: Sweep, rows: list[dict]) -> list[str]:
    kpis = sorted({k for r in rows for k in r} - {"index", "case", "seed", "wall_time", "status", "error", "key"}
                  - set(sweep.axes), key=lambda k: (list(KPI_UNITS).index(k) if k in KPI_UNITS else 99, k))
    return ["index", "case", "seed", *sweep.axes, *kpis, "wall_time", "status", "error", "key"]


def write_table(sweep: Sweep, rows: list[dict], out: Path) -> list[Path]:
    import pyarrow as pa
    import pyarrow.parquet as pq
    names = columns_of(sweep, rows)
    arrays = {}
    for name in names:
        values = [r.get(name) for r in rows]
        present = [v for v in values if v is not None]
        if name in ("case", "status", "error", "key") or any(isinstance(v, str) for v in present):
            typ = pa.string()
            values = [None if v is None else str(v) for v in values]
        elif present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
            typ = pa.int64()
        else:
            typ = pa.float64()
            values = [None if v is None else float(v) for v in values]
        arrays[name] = pa.array(values, type=typ)
    table = pa.table(arrays) if rows else pa.table({n: pa.array([], pa.string()) for n in names})
    buf = pa.BufferOutputStream()
    pq.write_table(table, buf)
    write_atomic(out / "points.parquet", buf.getvalue().to_pybytes())
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(names)
    for r in rows:
        writer.writerow(["" if r.get(n) is None else (repr(r[n]) if isinstance(r[n], float) else r[n])
                         for n in names])
    write_atomic(out / "points.csv", text.getvalue().encode("utf-8"))
    return [out / "points.parquet", out / "points.csv"]


def designs(sweep: Sweep, rows: list[dict], kpi: str) -> list[tuple[tuple, list[float]]]:
    """(case, axis values) -> the KPI over the seeds, for the complete points."""
    groups: dict[tuple, list[float]] = {}
    for r in rows:
        if r["status"] == STATUS_OK and isinstance(r.get(kpi), float):
            groups.setdefault((r["case"], *[r[k] for k in sweep.axes]), []).append(r[kpi])
    return list(groups.items())


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points no other point beats in both coordinates (both minimised)."""
    front = []
    for i, (x, y) in enumerate(points):
        if not any((x2 <= x and y2 <= y) and (x2 < x or y2 < y) for j, (x2, y2) in enumerate(points) if j != i):
            front.append(i)
    return front


def _mean_std(values: list[float]) -> tuple[float, float]:
    n = len(values)
    mean = sum(values) / n
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1)) if n > 1 else 0.0
    return mean, std


def plot_sweep(sweep: Sweep, rows: list[dict], out: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    folder = out / "plots"
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    kpis = [k for k in KPI_UNITS if any(k in r and r["status"] == STATUS_OK for r in rows)]
    numeric_axes = [a for a in sweep.axes
                    if all(isinstance(r.get(a), (int, float)) for r in rows)] if kpis else []
    for axis in numeric_axes:
        pos = 1 + sweep.axes.index(axis)   # a design is (case, *axis values)
        cols = 5
        nrows = math.ceil(len(kpis) / cols)
        fig, axes = plt.subplots(nrows, cols, figsize=(3.4 * cols, 3.0 * nrows), squeeze=False)
        for ax, kpi in zip(axes.flat, kpis):
            for case in sweep.cases:
                pts = sorted((d[pos], *_mean_std(v)) for d, v in designs(sweep, rows, kpi) if d[0] == case)
                if pts:
                    x, m, s = zip(*pts)
                    ax.errorbar(x, m, yerr=s, fmt="o", ms=3, capsize=2, label=case)
            ax.set_title(f"{kpi} [{KPI_UNITS[kpi]}]", fontsize="small")
            ax.set_xlabel(axis.rsplit(".", 1)[-1], fontsize="small")
        for ax in list(axes.flat)[len(kpis):]:
            ax.axis("off")
        axes.flat[0].legend(fontsize="x-small")
        fig.suptitle(f"{sweep.scenario.name}: KPIs vs {axis} (mean ± std over seeds)", fontsize="small")
        fig.tight_layout()
        path = folder / f"kpis_vs_{axis.replace('/', '_')}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    comfort = dict(designs(sweep, rows, COMFORT))
    holding = dict(designs(sweep, rows, ROAD_HOLDING))
    common = [d for d in comfort if d in holding]
    if common:
        pts = [(_mean_std(holding[d])[0], _mean_std(comfort[d])[0]) for d in common]
        front = pareto_front(pts)
        fig, ax = plt.subplots(figsize=(6.5, 5))
        for case in sweep.cases:
            xy = [p for d, p in zip(common, pts) if d[0] == case]
            if xy:
                ax.scatter(*zip(*xy), s=14, label=case)
        fx = sorted(pts[i] for i in front)
        ax.plot(*zip(*fx), "k-", lw=1.2, marker="s", mfc="none", ms=8, label="Pareto front")
        ax.set_xlabel(f"road holding: {ROAD_HOLDING} [N]")
        ax.set_ylabel(f"comfort: {COMFORT} [m/s²]")
        ax.set_title(f"{sweep.scenario.name}: comfort vs road holding (means over seeds)", fontsize="small")
        ax.legend(fontsize="small")
        fig.tight_layout()
        path = folder / "pareto.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
        text = io.StringIO()
        w = csv.writer(text, lineterminator="\n")
        w.writerow(["case", *sweep.axes, f"{ROAD_HOLDING}_mean", f"{COMFORT}_mean", "seeds"])
        for i in sorted(front, key=lambda i: pts[i]):
            w.writerow([*common[i], repr(pts[i][0]), repr(pts[i][1]), len(comfort[common[i]])])
        write_atomic(out / "pareto.csv", text.getvalue().encode())
        written.append(out / "pareto.csv")
    return written
