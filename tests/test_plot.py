"""Plots are drawn from a decimated series (issue 17, item 2b): each bucket keeps its extremes."""
from __future__ import annotations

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
