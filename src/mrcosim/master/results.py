"""Writing a Result: per run results.csv and results.mat, summary.json, plots, a table.

Plots are drawn on request (``write_results(..., plots=True)``, ``mrcosim run --plots``) or afterwards
from the written files (``plot_folder``, ``mrcosim plot OUT``): matplotlib's import and rendering cost
about 1.9 s, six times the simulation of a 10 s run (issue 17), so a run that does not ask for them does
not pay for them. Both ways give the same figures from the same values.

CSV follows the FMI cross-check conventions: first column "time", quoted
variable names in the header, one row per output point, SI values.

The output folder is never seen half written (``write_results``):

1. ``check_output(out)`` before anything runs: ``out`` is not a file, its
   parent can be written (probed by creating and removing a folder there:
   read-only mounts and permissions answer the same way), and ``out`` holds
   only what an earlier mrcosim run wrote (the files its manifest
   ``.mrcosim-manifest.json`` lists; a folder of an older mrcosim without a
   manifest is recognised by its file names). A folder with any other file
   is refused, never cleaned: mrcosim deletes only what it wrote.
2. ``output_lock(out)``: a lock file ``.<name>.mrcosim.lock`` beside ``out``
   (filelock), held from before the first step to the end of writing; a
   second run into the same folder is refused at once, naming the folder
   and the process that holds it (``.<name>.mrcosim.owner`` beside it).
3. Everything is written into a new folder beside ``out``
   (``.<name>.mrcosim-tmp-*``), the manifest next to last, ``summary.json``
   last; then that folder takes the place of ``out`` in one step (Linux:
   ``renameat2(RENAME_EXCHANGE)``, so a reader or a ``kill -9`` sees either
   the old complete folder or the new complete one; elsewhere two renames,
   the old folder being moved aside for the instant between them) and the
   old folder is removed. Files of the earlier run that this one does not
   write go with it.

Disk and permission errors (no space, read-only, permission denied) become
an ``OutputError``: one line naming the folder and the reason; the earlier
contents of ``out`` are then untouched and the temporary folder is removed.

Studies that add to their folder as they go and resume from it (``mrcosim
sweep``, ``mrcosim tune``) get the same protections through
``study_output(out, kind)``: ``check_output(out, kind)`` first, the same lock
for the whole study, a manifest that marks the folder as that study's (its
``kind``), every file written through ``write_atomic``. Such a folder is
never replaced whole: the files it may hold are the kind's own names
(``_STUDY_FILES``: ``points/KEY.json``, the tables, plots, series) and the
temporary files ``write_atomic`` leaves when killed (removed under the lock).
A folder without a manifest is a study's only when its ``sweep.json`` or
``tune.json`` says so (output of a mrcosim before the manifest); any other
file, or a folder of another kind (a run's, a tune's) is refused.

Every file is written with the permissions a plain ``open()`` gives (0666
less the umask), temporary files included.
"""
from __future__ import annotations

import contextlib
import ctypes
import errno
import glob
import io
import json
import math
import os
import re
import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

KPI_UNITS = {
    "rms_body_acceleration": "m/s2", "rms_body_acceleration_wk": "m/s2", "peak_body_acceleration": "m/s2",
    "rms_suspension_deflection": "m", "peak_suspension_deflection": "m",
    "rms_tyre_deflection": "m", "peak_tyre_deflection": "m",
    "rms_dynamic_tyre_load": "N", "peak_dynamic_tyre_load": "N", "rms_dynamic_tyre_load_relative": "1",
}
TABLE_KPIS = ("rms_body_acceleration", "rms_body_acceleration_wk", "rms_suspension_deflection",
              "rms_tyre_deflection", "rms_dynamic_tyre_load")


def write_csv(path: Path, columns: dict[str, np.ndarray]) -> None:
    """The cross-check CSV: a quoted header, then every value as the shortest text that reads back to the
    same double (Arrow's compiled writer: about a fifth of the cost of formatting with ``repr`` here,
    tools/bench_write.py)."""
    import pyarrow as pa
    import pyarrow.csv as pa_csv
    names = list(columns)
    # Arrow arrays over the numpy buffers (no copy); pa.table(numpy) would import numpy.ma (20-130 ms) only to
    # ask whether each array is masked
    arrays = [np.ascontiguousarray(columns[n], dtype=float) for n in names]
    table = pa.Table.from_arrays([pa.Array.from_buffers(pa.float64(), len(a), [None, pa.py_buffer(a)])
                                  for a in arrays], names=[f"c{i}" for i in range(len(names))])
    with open(path, "wb") as f:
        f.write((",".join(f'"{n}"' for n in names) + "\n").encode("utf-8"))
        pa_csv.write_csv(table, f, write_options=pa_csv.WriteOptions(include_header=False))


def write_mat(path: Path, columns: dict[str, np.ndarray], meta: dict) -> None:
    """MATLAB file: ``time`` plus one struct per component (``Vehicle.body_acceleration`` ...), the bytes
    scipy's ``savemat(..., oned_as="column")`` gives (master/matfile.py, without scipy's import cost)."""
    from .matfile import mat_bytes
    structs: dict[str, dict] = {}
    for name, values in columns.items():
        if name == "time":
            continue
        comp, var = name.split(".", 1)
        structs.setdefault(comp, {})[var.replace(".", "_")] = np.asarray(values, dtype=float)
    # A fixed header text, not scipy's creation time: the same run gives the same bytes (determinism across
    # runs and worker counts, mrcosim run --jobs).
    path.write_bytes(mat_bytes({"time": np.asarray(columns["time"], dtype=float), **structs, "info": meta},
                               _MAT_HEADER.decode("ascii")))


_MAT_HEADER = "MATLAB 5.0 MAT-file, Platform: any, written by mrcosim".ljust(116).encode("ascii")


def _finite(value):
    return value if isinstance(value, float) and math.isfinite(value) else None


def reductions(result, name: str) -> dict[str, float]:
    """1 - case/baseline of each mean KPI (positive: the case is better than the baseline)."""
    comp = result.scenario.comparison
    if comp is None or comp.baseline is None:
        return {}
    base, own = result.kpi_stats(comp.baseline), result.kpi_stats(name)
    return {k: 1.0 - own[k][0] / base[k][0] for k in own if k in base and base[k][0] != 0.0}


def reference_reductions(result, name: str) -> dict[str, float]:
    comp = result.scenario.comparison
    if comp is None or comp.baseline is None:
        return {}
    base, own = comp.reference.get(comp.baseline, {}), comp.reference.get(name, {})
    return {k: 1.0 - own[k] / base[k] for k in own if k in base and base[k] != 0.0}


NOT_RUN = "not run: the run was interrupted before this case"


def summary(result) -> dict:
    cases = []
    comp = result.scenario.comparison
    for name in result.case_names():
        runs = result.runs_of(name)
        stats = result.kpi_stats(name)
        entry = {"name": name,
                 "kpis": {k: _finite(m) for k, (m, s, n) in stats.items()},
                 "complete": bool(runs) and all(r.complete for r in runs)}
        if comp is not None:
            if comp.baseline is not None:
                entry["reduction_vs_baseline"] = {k: _finite(v) for k, v in reductions(result, name).items()}
            if name in comp.reference:
                entry["reference"] = comp.reference[name]
                if comp.baseline is not None:
                    entry["reference_reduction_vs_baseline"] = reference_reductions(result, name)
        if result.scenario.experiment.seeds:
            entry["kpis_std"] = {k: _finite(s) for k, (m, s, n) in stats.items()}
            entry["seeds"] = [{"seed": r.seed, "complete": r.complete, "error": r.error,
                               "kpis": {k: _finite(v) for k, v in r.kpis.items()}} for r in runs]
        else:
            entry["error"] = runs[0].error if runs else NOT_RUN
        cases.append(entry)
    exp = result.scenario.experiment
    return {"scenario": result.scenario.name, "description": result.scenario.description,
            "experiment": {"stop_time": exp.stop_time, "step": exp.step, "output_interval": exp.output_interval,
                           "warmup": exp.warmup, "coupling": exp.coupling, "clock": exp.clock, "engine": exp.engine,
                           "seeds": list(exp.seeds or [])},
            "kpi_units": KPI_UNITS, "order": result.order, "loop_breaks": result.loop_breaks,
            "warnings": result.warnings,
            "comparison": None if comp is None else {"baseline": comp.baseline, "source": comp.source},
            "complete": result.complete and all(c["complete"] for c in cases),
            "interrupted": bool(getattr(result, "interrupted", False)),
            "cases": cases}


def table(result) -> str:
    head = ["case"] + [f"{k} [{KPI_UNITS[k]}]" for k in TABLE_KPIS]
    rows = []
    for name in result.case_names():
        stats = result.kpi_stats(name)
        runs = result.runs_of(name)
        if not stats:
            rows.append([name] + ["failed" if not all(r.complete for r in runs) else "-"] * len(TABLE_KPIS))
            continue
        cells = []
        for k in TABLE_KPIS:
            mean, std, n = stats[k]
            cells.append(f"{mean:.4g}" + (f" ± {std:.2g}" if n > 1 else ""))
        rows.append([name] + cells)
    text = _format(head, rows)
    comp = result.scenario.comparison
    if comp is not None and comp.reference:
        text += "\n\n" + comparison_table(result)
    return text


def _format(head, rows) -> str:
    widths = [max(len(r[i]) for r in [head] + rows) for i in range(len(head))]
    fmt = lambda r: "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths)))
    return "\n".join([fmt(head), fmt(["-" * w for w in widths])] + [fmt(r) for r in rows])


def comparison_table(result) -> str:
    """Ours (mean ± spread over seeds) beside the published values, with reductions vs the baseline."""
    comp = result.scenario.comparison
    kpis = sorted({k for ref in comp.reference.values() for k in ref}, key=lambda k: list(KPI_UNITS).index(k)
                  if k in KPI_UNITS else 99)
    head = ["KPI", "case", "mrcosim", "reference", "reduction mrcosim", "reduction reference"]
    rows = []
    for k in kpis:
        for name in result.case_names():
            stats = result.kpi_stats(name).get(k)
            ours = "-" if stats is None else f"{stats[0]:.4g}" + (f" ± {stats[1]:.2g}" if stats[2] > 1 else "")
            ref = comp.reference.get(name, {}).get(k)
            red = reductions(result, name).get(k)
            ref_red = reference_reductions(result, name).get(k)
            rows.append([f"{k} [{KPI_UNITS.get(k, '')}]", name, ours, "-" if ref is None else f"{ref:.4g}",
                         "-" if red is None or name == comp.baseline else f"{100 * red:.1f} %",
                         "-" if ref_red is None or name == comp.baseline else f"{100 * ref_red:.1f} %"])
    title = f"Comparison with {comp.source or 'the reference'} (reductions vs '{comp.baseline}')"
    return title + "\n" + _format(head, rows)


# The time-history figure is 10 in wide at 110 dpi: about 1000 pixel columns for the axes. Drawing more
# points than two per column changes no pixel but cost 86 % of a short run (issue 17), so each series is
# cut into this many buckets and only each bucket's minimum and maximum are drawn.
PLOT_BUCKETS = 2000


def decimate(t: np.ndarray, y: np.ndarray, buckets: int = PLOT_BUCKETS) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) reduced to each bucket's minimum and maximum, in time order, so that peaks stay visible.

    ``buckets`` consecutive slices of (nearly) equal length; a series no longer than ``2 * buckets`` is
    returned whole. A NaN in a bucket is kept as the bucket's value (a gap in the plot, as undecimated).
    """
    t, y = np.asarray(t), np.asarray(y)
    n = len(y)
    if n <= 2 * buckets:
        return t, y
    edges = np.linspace(0, n, buckets + 1).astype(np.intp)
    starts = edges[:-1]
    # np.minimum propagates NaN, so a bucket holding one has NaN as its minimum and maximum
    lo = np.minimum.reduceat(y, starts)
    hi = np.maximum.reduceat(y, starts)
    # each extreme's index (argmin has no reduceat): the first position in its bucket holding that value
    bucket = np.repeat(np.arange(buckets), np.diff(edges))
    idx = np.arange(n)
    big = n + 1
    at_lo = np.where((y == lo[bucket]) | (np.isnan(y) & np.isnan(lo[bucket])), idx, big)
    at_hi = np.where((y == hi[bucket]) | (np.isnan(y) & np.isnan(hi[bucket])), idx, big)
    i_lo = np.minimum.reduceat(at_lo, starts)
    i_hi = np.minimum.reduceat(at_hi, starts)
    # per bucket the earlier extreme first: buckets are in order, so the kept indices are increasing
    keep = np.stack([np.minimum(i_lo, i_hi), np.maximum(i_lo, i_hi)], axis=1).ravel()
    return t[keep], y[keep]


PLOT_FILES = ("time_histories.png", "kpis.png")


def plot(result, out: Path) -> list[Path]:
    """The two figures of a Result into the folder ``out``: the first run of each case, and each case's
    KPI means with their spread over seeds."""
    series = [(run.label, run.columns) for run in (result.runs_of(n)[0] for n in result.case_names()
                                                    if result.runs_of(n))]   # a case not run (interrupted): none
    stats = {n: {k: v[:2] for k, v in result.kpi_stats(n).items()} for n in result.case_names()}
    return draw(result.scenario.name, series, stats, out)


def draw(title: str, series: list[tuple[str, dict]], stats: dict[str, dict[str, tuple[float, float]]],
         out: Path) -> list[Path]:
    """``time_histories.png`` of ``series`` ((label, columns) per run) and ``kpis.png`` of ``stats`` (case ->
    KPI -> (mean, spread)) into ``out``, each written atomically. The one drawing behind ``plot`` (a Result)
    and ``plot_folder`` (a run folder on disk), so that both give the same figures."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    written = []
    signals = [("Vehicle.body_acceleration", "body acceleration [m/s²]"),
               ("Vehicle.suspension_deflection", "suspension deflection [m]"),
               ("Vehicle.tyre_deflection", "tyre deflection [m]")]
    fig, axes = plt.subplots(len(signals), 1, figsize=(10, 8), sharex=True)
    for label, columns in series:
        for ax, (sig, name) in zip(axes, signals):
            if sig in columns:
                ax.plot(*decimate(columns["time"], columns[sig]), lw=0.8, label=label)
                ax.set_ylabel(name)
    axes[-1].set_xlabel("time [s]")
    axes[0].legend(loc="upper right", fontsize="small")
    axes[0].set_title(f"{title}: time histories")
    fig.tight_layout()
    written.append(_savefig(fig, out / PLOT_FILES[0]))
    plt.close(fig)

    fig, axes = plt.subplots(1, len(TABLE_KPIS), figsize=(3.2 * len(TABLE_KPIS), 4))
    names = list(stats)
    for ax, k in zip(axes, TABLE_KPIS):
        cells = [stats[n].get(k, (float("nan"), 0.0)) for n in names]
        ax.bar(range(len(names)), [c[0] for c in cells], yerr=[c[1] for c in cells], capsize=3)
        ax.set_xticks(range(len(names)), names, rotation=60, ha="right", fontsize="small")
        ax.set_title(f"{k}\n[{KPI_UNITS[k]}]", fontsize="small")
    fig.tight_layout()
    written.append(_savefig(fig, out / PLOT_FILES[1]))
    plt.close(fig)
    return written


def _savefig(fig, path: Path) -> Path:
    with atomic_file(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    return path


def plot_folder(out) -> list[Path]:
    """Draw the plots of the run folder ``out`` (written by ``mrcosim run`` without ``--plots``) from its
    summary.json and results.csv files, add them to the folder and its manifest (under the folder's lock,
    each file atomically). The same figures as ``--plots`` gives. OutputError (one line) if ``out`` is
    not a folder of a finished mrcosim run or a file in it cannot be read."""
    out = Path(out)
    if not (out / "summary.json").is_file():
        raise OutputError(f"{out}: no summary.json: not the folder of a finished mrcosim run")
    with output_lock(out):
        check_output(out)   # a run's folder, holding only what mrcosim wrote
        try:
            doc = json.loads((out / "summary.json").read_text(encoding="utf-8"))
            manifest = json.loads((out / MANIFEST).read_text(encoding="utf-8"))
            cases = doc["cases"]
            title = str(doc["scenario"])
            files = list(manifest["files"])
        except FileNotFoundError as exc:
            raise OutputError(f"{out}: {Path(exc.filename).name} is missing") from None
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise OutputError(f"{out}: summary.json or {MANIFEST} is unreadable ({type(exc).__name__})") from None
        series, stats = [], {}
        for case in cases:
            try:
                name = str(case["name"])
                labels = [name] if "seeds" not in case else [f"{name}-seed{int(s['seed'])}" for s in case["seeds"]]
                mean = case["kpis"]
                spread = case.get("kpis_std") or {}
                stats[name] = {k: (_number(mean[k]), _number(spread.get(k, 0.0))) for k in mean}
            except (KeyError, TypeError, ValueError, AttributeError) as exc:
                raise OutputError(f"{out}/summary.json: case entry unreadable ({type(exc).__name__}: {exc})") from None
            path = next((out / label / "results.csv" for label in labels[:1]
                         if f"{label}/results.csv" in files), None)
            if path is not None:   # the first run of the case, as plot(); a case not run has no file
                series.append((labels[0], read_csv(path)))
        try:
            written = draw(title, series, stats, out)
            listed = files + [p.name for p in written if p.name not in files]
            if listed != files:
                manifest["files"] = listed
                write_atomic(out / MANIFEST, json.dumps(manifest, indent=2) + "\n")
        except OSError as exc:
            raise OutputError(f"cannot write plots to {out}/: {reason(exc)}") from None
    return written


def _number(value) -> float:
    """A KPI of summary.json: a number, or null where it was not finite."""
    return float("nan") if value is None else float(value)


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """A results.csv written by ``write_csv`` -> column name -> float64 values (bit for bit: the writer's
    digits read back to the same doubles); OutputError naming the file if it is not such a CSV."""
    import pyarrow as pa
    import pyarrow.csv as pa_csv
    try:
        with open(path, "rb") as f:
            header = f.readline().decode("utf-8").rstrip("\n")
            names = [cell[1:-1] for cell in header.split(",")]
            if not names or any(len(c) < 2 or c[0] != '"' or c[-1] != '"' for c in header.split(",")):
                raise ValueError("its header is not the quoted names of the cross-check CSV")
            columns = [f"c{i}" for i in range(len(names))]
            table = pa_csv.read_csv(f, read_options=pa_csv.ReadOptions(column_names=columns),
                                    convert_options=pa_csv.ConvertOptions(
                                        column_types={c: pa.float64() for c in columns}))
    except (OSError, ValueError, UnicodeDecodeError, pa.ArrowInvalid) as exc:
        raise OutputError(f"{path}: cannot read: {' '.join(str(exc).split())[:200]}") from None
    return {n: table.column(c).to_numpy() for n, c in zip(names, columns)}


# ------------------------------------------------------------------ the output folder (module docstring)

MANIFEST = ".mrcosim-manifest.json"
# What mrcosim wrote before it kept a manifest: recognised by name, so that such folders can be replaced.
_LEGACY = re.compile(r"(summary\.json|time_histories\.png|kpis\.png|[A-Za-z0-9][A-Za-z0-9_.-]*/results\.(csv|mat))")
_PART = ".mrcosim-part-"   # in the name of write_atomic's temporary files
_PART_NAME = re.compile(r"(?:.*/)?\.[^/]+" + re.escape(_PART) + r"[^/]*")
_POINT = r"points/[0-9a-f]{16,64}\.json"
# The files a study of each kind may hold (study_output); _HEAD: the file (and a key in it) that marks a
# study's folder written before the manifest existed.
_STUDY_FILES = {
    "sweep": re.compile(rf"(sweep\.json|points\.parquet|points\.csv|pareto\.csv|{_POINT}|series/[^/]+\.csv|"
                        r"plots/[^/]+\.png)"),
    "tune": re.compile(rf"(tune\.json|{_POINT})"),
}
_HEAD = {"sweep": ("sweep.json", "axes"), "tune": ("tune.json", "tune_file")}
_REASONS = {errno.ENOSPC: "no space left on device", errno.EDQUOT: "disk quota exceeded",
            errno.EACCES: "permission denied", errno.EPERM: "operation not permitted",
            errno.EROFS: "read-only file system", errno.ENOTDIR: "a part of the path is a file, not a folder",
            errno.EEXIST: "it exists already", errno.ENAMETOOLONG: "name too long"}


class OutputError(Exception):
    """Results cannot be written where asked; the message names the folder and the reason (one line)."""


def reason(exc: OSError) -> str:
    return _REASONS.get(exc.errno) or exc.strerror or type(exc).__name__


def _files(folder: Path) -> list[str]:
    """Every file below ``folder``, as relative '/' paths (folders themselves are not listed)."""
    out = []
    for root, dirs, names in os.walk(folder):
        rel = Path(root).relative_to(folder)
        out += [(rel / n).as_posix() for n in names]
        out += [(rel / d).as_posix() for d in dirs if (Path(root) / d).is_symlink()]
    return sorted(out)


def _legacy_study(out: Path, kind: str) -> bool:
    """``out`` was written by a study of ``kind`` of a mrcosim that kept no manifest (its head file says so)."""
    name, key = _HEAD[kind]
    try:
        return key in json.loads((out / name).read_text(encoding="utf-8"))
    except (OSError, ValueError, TypeError):
        return False


def earlier_files(out: Path, kind: str = "run") -> list[str]:
    """The files of an earlier mrcosim ``kind`` (run, sweep, tune) in ``out`` ([] if there is none);
    OutputError if ``out`` holds anything else or another kind's output (mrcosim never deletes or
    overwrites a file it did not write)."""
    if not out.is_dir():
        return []
    present = _files(out)
    manifest = out / MANIFEST
    try:
        doc = json.loads(manifest.read_text(encoding="utf-8"))
        listed = set(doc["files"]) | {MANIFEST}
        found = doc.get("kind", "run")
        marked = True
    except FileNotFoundError:
        found = kind
        listed = {p for p in present if _LEGACY.fullmatch(p)} if kind == "run" else set()
        marked = kind != "run" and _legacy_study(out, kind)
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        raise OutputError(f"--out {out}: its {MANIFEST} is unreadable, so mrcosim cannot tell its own files "
                          f"from others; remove the folder or choose another --out") from None
    if found != kind:
        raise OutputError(f"--out {out}: the folder holds the output of a mrcosim {str(found)[:16]!r}, not of a "
                          f"{kind}; choose another --out")
    if kind != "run" and marked:   # a user's own points.csv in a folder no study marked is not ours
        own = _STUDY_FILES[kind]
        listed |= {p for p in present if own.fullmatch(p) or _PART_NAME.fullmatch(p)}
    unknown = [p for p in present if p not in listed]
    if unknown:
        more = f" and {len(unknown) - 1} more" if len(unknown) > 1 else ""
        raise OutputError(f"--out {out}: the folder holds files mrcosim did not write ({unknown[0]!r}{more}); "
                          f"mrcosim replaces only its own results: choose another --out or move them away")
    return present


def check_output(out, kind: str = "run") -> None:
    """``out`` can take this run's (or study's) results (module docstring, 1); OutputError otherwise. No
    side effect but a probe folder created and removed in the nearest existing ancestor."""
    out = Path(out)
    if out.is_symlink() and not out.is_dir():
        raise OutputError(f"--out {out}: is a broken symbolic link")
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: is a file, not a folder")
    earlier_files(out, kind)
    ancestor = out.absolute().parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(f"--out {out}: cannot be created: {ancestor} is a file, not a folder")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".mrcosim-probe-", dir=ancestor))
    except OSError as exc:
        raise OutputError(f"--out {out}: cannot write in {ancestor}: {reason(exc)}") from None


# one lock per output folder and process: write_results inside run() takes the lock run() holds
_HELD: dict[str, list] = {}


def _lock_paths(out: Path) -> tuple[Path, Path]:
    real = Path(os.path.realpath(out))
    parent, name = real.parent, real.name
    return parent / f".{name}.mrcosim.lock", parent / f".{name}.mrcosim.owner"


@contextlib.contextmanager
def output_lock(out):
    """Hold the lock of the output folder ``out`` (module docstring, 2); OutputError if another process has it."""
    from filelock import FileLock, Timeout
    out = Path(out)
    key = os.path.realpath(out)
    if key in _HELD:
        _HELD[key][1] += 1
        try:
            yield
        finally:
            _HELD[key][1] -= 1
        return
    lock_path, owner_path = _lock_paths(out)
    try:
        lock_path.parent.mkdir(parents=True, exist_ok=True)
        lock = FileLock(str(lock_path), timeout=0)
        lock.acquire()
    except Timeout:
        try:
            owner = json.loads(owner_path.read_text(encoding="utf-8"))
            who = f"process {int(owner['pid'])} on {str(owner['host'])[:64]}, started {str(owner['started'])[:32]}"
        except (OSError, ValueError, KeyError, TypeError):
            who = "another process"
        raise OutputError(f"--out {out}: another mrcosim run is writing into this folder ({who}); wait for it "
                          f"to finish or choose another --out") from None
    except OSError as exc:
        raise OutputError(f"--out {out}: cannot create the lock {lock_path}: {reason(exc)}") from None
    _HELD[key] = [lock, 1]
    try:
        try:
            write_atomic(owner_path, json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                                                 "started": time.strftime("%Y-%m-%d %H:%M:%S"), "out": key}))
        except OSError:
            pass   # the owner note only improves the other process's message
        yield
    finally:
        del _HELD[key]
        with contextlib.suppress(OSError):
            owner_path.unlink()
        lock.release()


@contextlib.contextmanager
def atomic_file(path):
    """A new temporary file beside ``path`` to write to (yielded); it becomes ``path`` in one step when the
    block ends and is removed when the block fails (a full disk leaves nothing behind). Its permissions are
    those of a plain ``open()``: 0666 less the umask."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}{_PART}")
    tmp = Path(name)
    try:
        os.fchmod(fd, 0o666 & ~_umask())   # mkstemp makes it private
        os.close(fd)
        fd = None
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        if fd is not None:
            os.close(fd)
        tmp.unlink(missing_ok=True)
        raise


def write_atomic(path, data: bytes | str) -> None:
    """Write a file so that a reader (or a crash, or a full disk) never sees it half written."""
    with atomic_file(path) as tmp:
        if isinstance(data, str):
            tmp.write_text(data, encoding="utf-8")
        else:
            tmp.write_bytes(data)


@contextlib.contextmanager
def study_output(out, kind: str, name: str):
    """The folder ``out`` of a study (``kind`` sweep or tune, ``name`` its scenario) while it runs (module
    docstring): checked and locked, leftovers of a killed study removed, the manifest written first; a disk
    or permission error inside becomes one OutputError line (what was written before stays)."""
    out = Path(out)
    with output_lock(out):
        check_output(out, kind)   # again, under the lock
        with writing(out, kind):
            for rel in _files(out) if out.is_dir() else []:
                if _PART_NAME.fullmatch(rel):
                    (out / rel).unlink(missing_ok=True)
            write_atomic(out / MANIFEST, json.dumps({"written_by": "mrcosim", "kind": kind, "scenario": name,
                                                     "files": []}, indent=2) + "\n")
        yield out


@contextlib.contextmanager
def writing(out, kind: str):
    """Around a study's writes into ``out``: a disk or permission error is one OutputError line (and only
    there: an OSError of the engine, a refused connection, say, is not a write error)."""
    try:
        yield
    except OSError as exc:
        raise OutputError(f"cannot write {kind} results to {out}/: {reason(exc)}; what was written before "
                          f"is kept: the same command resumes") from None


def _exchange(a: Path, b: Path) -> bool:
    """Swap two folders in one step (Linux renameat2 RENAME_EXCHANGE); False where that is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
        return False   # this file system cannot exchange: fall back to two renames
    raise OSError(code, os.strerror(code), str(b))


def _move_into_place(new: Path, out: Path) -> Path | None:
    """``new`` becomes ``out``; returns the folder that now holds the old results (to remove), if any."""
    if not out.exists():
        os.rename(new, out)
        return None
    if _exchange(new, out):
        return new
    aside = Path(tempfile.mkdtemp(prefix=f".{out.name}.mrcosim-old-", dir=out.parent))
    os.rmdir(aside)
    os.rename(out, aside)
    os.rename(new, out)
    return aside


def write_results(result, out: Path, plots: bool = False) -> list[Path]:
    """Write every file of ``result`` into the folder ``out``, atomically (module docstring); the PNG plots
    too if ``plots`` (else ``plot_folder`` draws them later from the files)."""
    out = Path(out)
    real = Path(os.path.realpath(out))   # a symbolic link to a folder: its target is replaced, the link stays
    with output_lock(out):
        check_output(out)   # again: the folder may have changed while the runs ran
        _remove_leftovers(real)
        old = None
        try:
            real.parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=f".{real.name}.mrcosim-tmp-", dir=real.parent))
        except OSError as exc:
            raise OutputError(f"cannot write results to {out}/: {reason(exc)}") from None
        try:
            os.chmod(tmp, 0o777 & ~_umask())   # mkdtemp makes it private; the results folder is not
            written = _write_all(result, tmp, plots)
            old = _move_into_place(tmp, real)
        except OSError as exc:
            raise OutputError(f"cannot write results to {out}/: {reason(exc)}; the earlier contents of {out}/ "
                              f"are unchanged") from None
        finally:
            if tmp.exists() and tmp != old:
                shutil.rmtree(tmp, ignore_errors=True)
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
    return [out / p for p in written]


def _remove_leftovers(real: Path) -> None:
    """Temporary folders of runs into ``real`` that were killed while writing (the lock is ours, so no
    live run owns them)."""
    if real.parent.is_dir():
        for kind in ("tmp", "old"):
            for folder in real.parent.glob(f".{glob.escape(real.name)}.mrcosim-{kind}-*"):
                shutil.rmtree(folder, ignore_errors=True)


def _umask() -> int:
    try:   # Linux tells it without setting it: no instant where another thread's files get a wrong mask
        with open("/proc/self/status", encoding="ascii") as f:
            return next(int(line.split()[1], 8) for line in f if line.startswith("Umask:"))
    except (OSError, StopIteration, ValueError, IndexError):
        mask = os.umask(0o022)
        os.umask(mask)
        return mask


def _write_all(result, folder: Path, plots: bool) -> list[str]:
    """Every file into ``folder`` (a fresh one); summary.json last. Returns the relative paths."""
    written = []
    for run in result.runs:
        (folder / run.label).mkdir(exist_ok=True)
        write_csv(folder / run.label / "results.csv", run.columns)
        meta = {"scenario": result.scenario.name, "case": run.name,
                "seed": -1 if run.seed is None else run.seed, "complete": int(run.complete),
                "error": run.error or ""}
        write_mat(folder / run.label / "results.mat", run.columns, meta)
        written += [f"{run.label}/results.csv", f"{run.label}/results.mat"]
    if plots:
        written += [p.relative_to(folder).as_posix() for p in plot(result, folder)]
    text = json.dumps(summary(result), indent=2) + "\n"
    (folder / MANIFEST).write_text(json.dumps({"written_by": "mrcosim", "kind": "run",
                                               "scenario": result.scenario.name,
                                               "files": written + ["summary.json"]}, indent=2) + "\n",
                                   encoding="utf-8")
    (folder / "summary.json").write_text(text, encoding="utf-8")
    return written + ["summary.json"]
