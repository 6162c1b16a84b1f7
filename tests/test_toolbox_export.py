"""``mrcosim export-toolbox``: an exported case as fmu-manipulation-toolbox's assembly JSON whose container
keeps the case's parameter values (the toolbox applies no SSP ParameterBinding; mrcosim.exchange.toolbox).
The run in the real toolbox and fmusim is tests/test_hosts.py::test_toolbox_container_from_our_assembly_runs_the_case."""
from __future__ import annotations

import json

import pytest

from mrcosim.build import REPO
from mrcosim.exchange.ssp_export import ExportError, export_ssp, read_ssp, remove
from mrcosim.exchange.toolbox import _start_text, toolbox_assembly

SCENARIO = REPO / "scenarios" / "paper-table4.toml"


@pytest.fixture(scope="module")
def fuzzy_ssp(fmu_dir, tmp_path_factory):
    return export_ssp(SCENARIO, "fuzzy", out=tmp_path_factory.mktemp("tb") / "fuzzy.ssp", seed=2, fmu_dir=fmu_dir,
                      stop_time=2.0)


def test_assembly_carries_every_bound_value_as_a_start_value(fuzzy_ssp, tmp_path):
    path = toolbox_assembly(fuzzy_ssp, tmp_path / "out")
    data = json.loads(path.read_text(encoding="utf-8"))
    content = read_ssp(fuzzy_ssp)
    try:
        bound = {(f"{comp}.fmu", name): value for comp, values in content.parameters.items()
                 for name, value in values.items()}
        connections = content.system.connections
        record = content.experiment["record"]
    finally:
        remove(content)
    starts = {(fmu, name): text for fmu, name, text in data["start"]}
    assert set(starts) == set(bound) and len(starts) >= 10
    for key, value in bound.items():   # the text reads back as the bound value, exactly
        assert type(value)(starts[key]) == value if not isinstance(value, bool) else starts[key] in ("true", "false")
    assert starts[("Controller.fmu", "variant")] == "2"   # fuzzy's code, not the default
    assert len(data["link"]) == len(connections) == 12
    assert [f"{f[:-4]}.{p}" for f, p, _ in data["output"]] == [r for r in record if not r.startswith("time")]
    assert data["step_size"] == 0.001 and not data["auto_link"] and not data["auto_parameter"]
    assert sorted(p.name for p in path.parent.iterdir()) == sorted(
        ["Road.fmu", "Vehicle.fmu", "Damper.fmu", "Controller.fmu", "quarter_car.json"])


def test_a_folder_that_holds_its_files_is_refused_and_left_as_it_is(fuzzy_ssp, tmp_path):
    first = toolbox_assembly(fuzzy_ssp, tmp_path)
    before = first.read_bytes()
    with pytest.raises(ExportError, match="already holds .*quarter_car.json"):
        toolbox_assembly(fuzzy_ssp, tmp_path)
    assert first.read_bytes() == before


def test_the_cli_refuses_a_used_folder_in_one_line(fmu_dir, tmp_path, capsys):
    from mrcosim.cli import main
    args = ["export-toolbox", str(SCENARIO), "--case", "fuzzy", "--seed", "2", "--stop-time", "2",
            "--out", str(tmp_path), "--fmu-dir", str(fmu_dir)]
    assert main(args) == 0
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "already holds" in err[0]


@pytest.mark.parametrize("value", ["", "two words", "tab\there"])
def test_a_string_start_value_the_toolbox_would_split_is_refused(value):
    with pytest.raises(ExportError, match=r"Road\.csv\.file"):
        _start_text("Road", "csv.file", value)
