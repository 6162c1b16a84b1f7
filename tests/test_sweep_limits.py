"""Sweep sizes are bounded at load (issue 16, item 11): too many points, too long a grid axis, too big a
sample are one line naming the sweep file, the key and the bound, before any point is set up."""
from __future__ import annotations

from pathlib import Path

import pytest

from mrcosim import cli
from mrcosim.sweep import definition

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper-table4.toml"
MS = '"components.Vehicle.parameters.ms"'
KS = '"components.Vehicle.parameters.ks"'


def values(n: int) -> str:
    return "[" + ", ".join(f"{300.0 + i * 1e-3!r}" for i in range(n)) + "]"


MAX_POINTS, MAX_GRID_VALUES = 200_000, 10_000   # definition.MAX_POINTS and MAX_GRID_VALUES (checked below)
BIG = [
    # 10^7 grid points: refused by the product, named by its largest factor
    ("grid", f"cases = [\"passive\"]\nseeds = [{', '.join(map(str, range(1000)))}]\n[sweep.grid]\n"
             f"{MS} = {values(10_000)}\n",
     "sweep.grid.components.Vehicle.parameters.ms", "10,000,000 points", f"{MAX_POINTS:,}"),
    ("axis", f"[sweep.grid]\n{MS} = {values(MAX_GRID_VALUES + 1)}\n",
     "sweep.grid.components.Vehicle.parameters.ms", f"{MAX_GRID_VALUES + 1} values",
     f"{MAX_GRID_VALUES:,}"),
    # n = 2^40: an 8 TiB array on 0538643
    ("sobol", f"[sweep.sample]\nmethod = \"sobol\"\nn = {2 ** 40}\nseed = 1\nranges = {{ {KS} = [1.0, 2.0] }}\n",
     "sweep.sample.n", "1,099,511,627,776", f"{MAX_POINTS:,}"),
    ("samples-times-seeds", f"seeds = [{', '.join(map(str, range(100)))}]\n[sweep.sample]\nmethod = \"lhs\"\n"
                            f"n = 100000\nseed = 1\nranges = {{ {KS} = [1.0, 2.0] }}\n",
     "sweep.sample.n", "points", f"{MAX_POINTS:,}"),
]


@pytest.mark.parametrize("body, key, size, bound", [b[1:] for b in BIG], ids=[b[0] for b in BIG])
def test_a_sweep_too_big_is_refused_at_load_naming_key_and_bound(tmp_path, fmu_dir, capsys, body, key, size, bound):
    path = tmp_path / "big.toml"
    path.write_text(f'[sweep]\nscenario = "{SCENARIO}"\n{body}', encoding="utf-8")
    code = cli.main(["sweep", str(path), "--out", str(tmp_path / "o"), "--fmu-dir", str(fmu_dir)])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1, lines
    assert lines[0].startswith(f"mrcosim: error: {path}: key '{key}'")
    assert size in lines[0] and bound in lines[0]
    assert not (tmp_path / "o").exists()


def test_the_largest_allowed_sample_is_accepted_by_the_bounds():
    assert (definition.MAX_POINTS, definition.MAX_GRID_VALUES) == (MAX_POINTS, MAX_GRID_VALUES)   # the docs' figures
    n = 2 ** (MAX_POINTS.bit_length() - 1)   # the largest Sobol sample the bound allows
    assert definition._sample("s", {"method": "sobol", "n": n, "seed": 1,
                                    "ranges": {"components.Vehicle.parameters.ks": [1.0, 2.0]}}, set())["n"] == n
