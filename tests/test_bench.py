"""tools/bench.py runs (smoke test): every engine row is produced and the JSON is written.

Nothing is asserted on the timings (speed is measured, never asserted: TEAM.md).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bench_quick_runs_every_engine_and_writes_json(tmp_path, fmu_dirs):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "bench.py"), "--quick", "--stop-time", "0.2",
                           "--python-fmus", str(fmu_dirs["python"]), "--native-fmus", str(fmu_dirs["native"]),
                           "--json", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads(out.read_text())
    engines = {r["engine"] for r in data["rows"]}
    assert {"master, python FMUs", "master, native FMUs", "pure Python loop", "C loop", "compiled engine, native FMUs",
            "run(), compiled engine", "run(), master"} <= engines
    assert "baseline master" in engines or "baseline master" in data["skipped"]
    assert {r["case"] for r in data["rows"]} == {"passive", "fuzzy", "improved_fuzzy"}
    for row in data["rows"]:
        assert row["us_per_step"] > 0
        assert row["engine"] == "C loop" or row["max_kpi_relative_difference"] >= 0
    assert "us/step" in proc.stdout
