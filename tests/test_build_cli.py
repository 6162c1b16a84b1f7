"""``mrcosim build``: either flavour under the same file name, native when none is named."""
from __future__ import annotations

import zipfile

import pytest
from fmpy import read_model_description

from mrcosim.cli import main


@pytest.mark.parametrize("kind", [None, "native", "python"], ids=["default", "native", "python"])
def test_build_writes_the_same_file_name_for_either_flavour_and_native_by_default(tmp_path, capsys, kind):
    out = tmp_path / "fmus"
    assert main(["build", "Actuator", "--out", str(out)] + ([] if kind is None else ["--kind", kind])) == 0
    assert capsys.readouterr().out.strip() == f"{out / 'Actuator.fmu'}: fmpy validate ok"
    assert sorted(p.name for p in out.iterdir()) == ["Actuator.fmu"]
    md = read_model_description(str(out / "Actuator.fmu"))
    with zipfile.ZipFile(out / "Actuator.fmu") as zf:
        binaries = sorted(n for n in zf.namelist() if n.startswith("binaries/") and not n.endswith("/"))
    if kind == "python":
        assert md.coSimulation.needsExecutionTool
    else:   # the default is the native flavour: no Python needed, one binary per FMI 2.0 platform
        assert not md.coSimulation.needsExecutionTool
        assert [b.split("/")[1] for b in binaries] == ["darwin64", "linux64", "win64"]
