"""``mrcosim build``: either flavour under the same file name, native when none is named."""
from __future__ import annotations

import shutil
import zipfile

import pytest
from fmpy import read_model_description

from mrcosim.cli import main


@pytest.mark.parametrize("kind", [None, "native", "python"], ids=["default", "native", "python"])
def test_build_writes_the_same_file_name_for_either_flavour_and_native_by_default(tmp_path, capsys, native_fmu_dir,
                                                                                 compiles, kind):
    out = tmp_path / "fmus"
    # The session's native Actuator in place first: its binaries' build keys match, so the build reuses them
    # instead of cross-compiling three platforms again (the compiling itself: the fixture and the tests below).
    # The build must still write its own archive (a new file by its rename) of the kind asked for.
    out.mkdir()
    shutil.copyfile(native_fmu_dir / "Actuator.fmu", out / "Actuator.fmu")
    seeded = (out / "Actuator.fmu").stat().st_ino
    assert main(["build", "Actuator", "--out", str(out)] + ([] if kind is None else ["--kind", kind])) == 0
    assert (out / "Actuator.fmu").stat().st_ino != seeded, "the build left the archive that was there"
    assert compiles == (["guard"] if kind == "python" else [])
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


def _binaries(fmu):
    with zipfile.ZipFile(fmu) as zf:
        return {n: zf.read(n) for n in zf.namelist() if n.startswith("binaries/") and not n.endswith("/")}


@pytest.fixture
def compiles(monkeypatch):
    """Every compilation the builder starts, by platform ('guard': the Python flavour's FMI 2.0 guard)."""
    from mrcosim import build
    seen = []
    native, guard = build._compile_native, build._guard_binary
    monkeypatch.setattr(build, "_compile_native", lambda s, platform, n: seen.append(platform) or native(s, platform, n))
    monkeypatch.setattr(build, "_guard_binary", lambda spec, guid: seen.append("guard") or guard(spec, guid))
    return seen


@pytest.mark.parametrize("kind", ["native", "python"])
def test_a_rebuild_with_unchanged_inputs_compiles_nothing_and_writes_the_same_bytes(tmp_path, compiles, kind):
    out = tmp_path / "fmus"
    assert main(["build", "Actuator", "--out", str(out), "--kind", kind, "--platform", "this"]) == 0
    first = (out / "Actuator.fmu").read_bytes()
    assert compiles == (["linux64"] if kind == "native" else ["guard"])
    compiles.clear()
    assert main(["build", "Actuator", "--out", str(out), "--kind", kind, "--platform", "this"]) == 0
    assert compiles == []
    assert (out / "Actuator.fmu").read_bytes() == first


def test_a_binary_is_compiled_again_when_its_sources_or_the_toolchain_change(tmp_path, compiles, monkeypatch):
    from mrcosim import build
    from mrcosim.native import toolchain
    out = tmp_path / "fmus"
    build.build_all(out, ["Actuator"], "native", ("linux64",))
    compiles.clear()
    monkeypatch.setattr(toolchain, "fingerprint", lambda: "another zig or other flags")
    build.build_all(out, ["Actuator"], "native", ("linux64",))
    assert compiles == ["linux64"]
    compiles.clear()
    real_sources = build.native_sources
    monkeypatch.setattr(build, "native_sources", lambda spec, guid: {**real_sources(spec, guid),
                                                                     "extra.h": b"/* changed */\n"})
    build.build_all(out, ["Actuator"], "native", ("linux64",))
    assert compiles == ["linux64"]


def test_a_binary_is_never_taken_from_an_archive_whose_recorded_key_does_not_match(tmp_path, compiles):
    """A planted binary under a stale or forged comment is compiled over, not shipped."""
    from mrcosim import build
    out = tmp_path / "fmus"
    build.build_all(out, ["Actuator"], "native", ("linux64",))
    fmu = out / "Actuator.fmu"
    good = _binaries(fmu)["binaries/linux64/Actuator.so"]
    with zipfile.ZipFile(fmu) as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}
        comment = zf.comment
    entries["binaries/linux64/Actuator.so"] = b"planted"
    forged = comment.replace(comment[-20:-2], b"0" * 18)
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.comment = forged
        for name, data in entries.items():
            zf.writestr(name, data)
    compiles.clear()
    build.build_all(out, ["Actuator"], "native", ("linux64",))
    assert compiles == ["linux64"]
    assert _binaries(fmu)["binaries/linux64/Actuator.so"] == good


def test_build_for_this_platform_only_leaves_the_others_out(tmp_path):
    out = tmp_path / "fmus"
    assert main(["build", "Actuator", "--out", str(out), "--platform", "this"]) == 0
    assert sorted(_binaries(out / "Actuator.fmu")) == ["binaries/linux64/Actuator.so"]
