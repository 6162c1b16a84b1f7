"""Plots are drawn from a decimated series (issue 17, item 2b): each bucket keeps its extremes."""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from mrcosim.master.results import PLOT_BUCKETS, TABLE_KPIS, decimate, plot

PNG = b"\x89PNG\r\n\x1a\n"


def _buckets(n: int, buckets: int) -> list[slice]:
    edges = np.linspace(0, n, buckets + 1).astype(np.intp)
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]


@pytest.mark.parametrize("n, buckets", [(10_001, 2000), (4001, 2000), (1000, 7), (99, 3)])
def test_each_bucket_keeps_its_minimum_and_maximum_in_time_order(n, buckets):
    rng = np.random.default_rng(n)
    t = np.arange(n) * 1e-3
    y = rng.standard_normal(n)
    y[n // 3] = 50.0      # a single-sample spike must survive
    y[n // 2] = -50.0
    td, yd = decimate(t, y, buckets)
    assert len(yd) == 2 * buckets
    assert np.all(np.diff(td) >= 0)
    for i, s in enumerate(_buckets(n, buckets)):
        pair = yd[2 * i:2 * i + 2]
        assert sorted(pair) == [y[s].min(), y[s].max()], f"bucket {i}"
        # the kept points are real samples: each value at its own time
        for tk, yk in zip(td[2 * i:2 * i + 2], pair):
            assert y[np.searchsorted(t, tk)] == yk
    assert yd.max() == 50.0 and yd.min() == -50.0


def test_a_short_series_is_drawn_whole():
    t = np.linspace(0.0, 1.0, 2 * PLOT_BUCKETS)
    td, yd = decimate(t, np.sin(t))
    assert td is t or np.array_equal(td, t)
    np.testing.assert_array_equal(yd, np.sin(t))


def test_a_nan_in_a_bucket_stays_visible_as_a_gap():
    y = np.zeros(1000)
    y[505] = np.nan
    _, yd = decimate(np.arange(1000.0), y, 10)
    assert np.isnan(yd[10:12]).all() and not np.isnan(np.delete(yd, [10, 11])).any()


def _fake_result(n: int):
    t = np.arange(n) * 1e-3
    columns = {"time": t, "Vehicle.body_acceleration": np.sin(t), "Vehicle.suspension_deflection": np.cos(t),
               "Vehicle.tyre_deflection": 1e-3 * np.sin(3 * t)}
    run = SimpleNamespace(columns=columns, label="case")
    return SimpleNamespace(case_names=lambda: ["case"], runs_of=lambda name: [run],
                           scenario=SimpleNamespace(name="scenario"),
                           kpi_stats=lambda name: {k: (1.0, 0.1, 1) for k in TABLE_KPIS})


def test_the_pngs_still_come_out_from_a_long_series(tmp_path):
    paths = plot(_fake_result(100_001), tmp_path)
    assert [p.name for p in paths] == ["time_histories.png", "kpis.png"]
    for path in paths:
        assert path.read_bytes()[:8] == PNG


# ----------------------------------------------------------------- plots on request (issue 17, item 2)

from pathlib import Path   # noqa: E402

from mrcosim import cli   # noqa: E402
from mrcosim.master.results import MANIFEST, OutputError, plot_folder, read_csv, write_csv   # noqa: E402

SEEDED = Path(__file__).resolve().parents[1] / "scenarios" / "paper-table4.toml"
SHORT = ["--stop-time", "0.4", "--set", "experiment.warmup=0.1", "--set", "experiment.seeds=[2, 3]"]


@pytest.fixture(scope="module")
def both_ways(native_fmu_dir, tmp_path_factory):
    """The same short seeded run written with --plots, and without (then `mrcosim plot` on its folder)."""
    base = tmp_path_factory.mktemp("plots")
    codes = [cli.main(["run", str(SEEDED), *SHORT, "--fmu-dir", str(native_fmu_dir), "--out", str(base / "with"),
                       "--plots"]),
             cli.main(["run", str(SEEDED), *SHORT, "--fmu-dir", str(native_fmu_dir), "--out", str(base / "later")])]
    return codes, base / "with", base / "later"


def test_a_run_without_plots_writes_no_png_and_its_manifest_lists_none(both_ways):
    codes, _, later = both_ways
    assert codes[0] == 0
    assert not list(later.glob("*.png"))
    assert not any(f.endswith(".png") for f in json.loads((later / MANIFEST).read_text())["files"])


def test_mrcosim_plot_draws_the_same_pngs_as_run_with_plots(both_ways, capsys):
    codes, with_plots, later = both_ways
    assert codes == [0, 0]
    capsys.readouterr()
    assert cli.main(["plot", str(later)]) == 0
    assert "time_histories.png" in capsys.readouterr().out
    for name in ("time_histories.png", "kpis.png"):
        drawn = (later / name).read_bytes()
        assert drawn[:8] == PNG
        assert drawn == (with_plots / name).read_bytes(), name   # the same values, the same figure
    listed = json.loads((later / MANIFEST).read_text())["files"]
    assert listed.count("time_histories.png") == 1 and listed.count("kpis.png") == 1
    assert not list(later.glob(".*mrcosim-part-*"))


def test_a_run_folder_with_plots_drawn_later_can_be_replaced_by_the_next_run(both_ways, native_fmu_dir):
    _, _, later = both_ways
    assert cli.main(["plot", str(later)]) == 0   # drawn again: still listed once
    assert cli.main(["run", str(SEEDED), *SHORT, "--fmu-dir", str(native_fmu_dir), "--out", str(later)]) == 0
    assert not list(later.glob("*.png"))   # the plots were the earlier run's files: replaced with the folder


def test_mrcosim_plot_of_a_folder_that_is_no_run_is_one_line(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine")
    assert cli.main(["plot", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no summary.json" in err and "Traceback" not in err


def test_mrcosim_plot_refuses_a_folder_with_foreign_files(both_ways, capsys):
    _, _, later = both_ways
    (later / "mine.txt").write_text("x")
    try:
        assert cli.main(["plot", str(later)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "mine.txt" in err
    finally:
        (later / "mine.txt").unlink()


def test_read_csv_gives_back_every_double_bit_for_bit(tmp_path):
    rng = np.random.default_rng(7)
    columns = {"time": np.arange(50) * 1e-3, "Vehicle.body_acceleration": rng.standard_normal(50) * 1e-300,
               "a.b": np.array([5e-324, -0.0, 1.7976931348623157e308] * 16 + [1 / 3, np.nan])}
    write_csv(tmp_path / "r.csv", columns)
    back = read_csv(tmp_path / "r.csv")
    assert list(back) == list(columns)
    for name, values in columns.items():
        assert back[name].tobytes() == values.tobytes(), name


def test_read_csv_of_a_file_that_is_not_ours_is_one_output_error(tmp_path):
    (tmp_path / "r.csv").write_text("time,x\n0,1\n")
    with pytest.raises(OutputError, match="r.csv: cannot read"):
        read_csv(tmp_path / "r.csv")


def test_plot_folder_draws_only_the_runs_its_manifest_lists(both_ways, tmp_path):
    import shutil
    _, _, later = both_ways
    copy = tmp_path / "copy"
    shutil.copytree(later, copy)
    for png in copy.glob("*.png"):   # the manifest may list them: drawn again below
        png.unlink()
    doc = json.loads((copy / MANIFEST).read_text())
    doc["files"] = [f for f in doc["files"] if not f.endswith(".png")]
    (copy / MANIFEST).write_text(json.dumps(doc))
    (copy / "passive-seed2" / "results.csv").unlink()
    doc["files"].remove("passive-seed2/results.csv")
    (copy / MANIFEST).write_text(json.dumps(doc))
    # the manifest no longer lists it: the case is drawn from none of its runs (as a case not run), not refused
    assert [p.name for p in plot_folder(copy)] == ["time_histories.png", "kpis.png"]
