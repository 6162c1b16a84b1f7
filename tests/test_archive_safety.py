"""Archives and paths (issue 11): nothing is extracted before its entry names are checked, no SSD source
reaches outside its archive or folder, names cannot point the output elsewhere, and error messages never
echo the content of a file they read.

Crafted archives carry one unsafe entry each (``..``, absolute, drive letter, backslash, a symbolic link
declared in the zip external attributes, a device, a name twice); every consumer is tried: the checker
itself, the master loading FMUs (``mrcosim run``, SSP and container export), ``mrcosim libcosim`` (whose
own extractor honours ``..``: the zip slip of the issue), ``mrcosim validate``.
"""
from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
import uuid
import zipfile
from pathlib import Path

import pytest

from mrcosim.archive import ArchiveError, check_archive, entry_problems, extract, temp_dir_env
from mrcosim.build import REPO
from mrcosim.master.cosim import ConfigurationError
from mrcosim.master.scenario import ScenarioError, load_scenario
from mrcosim.master.ssp import SystemStructureError, read_ssd
from mrcosim.physics.road import make_road

SCENARIOS = REPO / "scenarios"
SRC = REPO / "src"


def _info(name: str, mode: int | None = None) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo("placeholder")
    info.filename = name          # as a hostile tool writes it (ZipInfo() would normalise some names)
    info.orig_filename = name
    info.create_system = 3
    info.external_attr = (mode if mode is not None else stat.S_IFREG | 0o644) << 16
    return info


# entry name, declared Unix mode (None: a regular file), a fragment of the expected reason
UNSAFE = {
    "dot-dot": ("../evil.txt", None, "'..'"),
    "dot-dot-deep": ("resources/../../evil.txt", None, "'..'"),
    "absolute": ("/tmp/evil.txt", None, "absolute"),
    "drive-letter": ("C:/evil.txt", None, "drive"),
    "drive-relative": ("C:evil.txt", None, "drive"),
    "backslash-dot-dot": ("..\\evil.txt", None, "backslash"),
    "backslash-unc": ("\\\\server\\share\\evil.txt", None, "backslash"),
    "colon-stream": ("resources/a.txt:stream", None, "':'"),
    "symlink": ("resources/link", stat.S_IFLNK | 0o777, "symbolic link"),
    "fifo": ("resources/pipe", stat.S_IFIFO | 0o644, "FIFO"),
    "control-character": ("resources/a\x01b.txt", None, "control character"),
}


def crafted(base: Path | None, out: Path, name: str, mode=None, payload: bytes = b"evil") -> Path:
    """A copy of the archive ``base`` (or an empty one) with one more entry ``name``."""
    if base is not None:
        shutil.copyfile(base, out)
    with zipfile.ZipFile(out, "a" if base is not None else "w") as zf:
        zf.writestr(_info(name, mode), payload if not (mode and stat.S_ISLNK(mode)) else b"/etc/passwd")
    return out


@pytest.mark.parametrize("case", UNSAFE, ids=list(UNSAFE))
def test_check_archive_refuses_each_unsafe_entry_naming_archive_and_entry(tmp_path, case):
    name, mode, why = UNSAFE[case]
    path = crafted(None, tmp_path / "x.zip", name, mode)
    with pytest.raises(ArchiveError) as info:
        check_archive(path)
    message = str(info.value)
    assert str(path) in message and repr(name) in message and why in message
    assert "\n" not in message


@pytest.mark.filterwarnings("ignore:Duplicate name")
def test_a_name_twice_is_refused(tmp_path):
    path = tmp_path / "twice.zip"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr(_info("modelDescription.xml"), b"a")
        zf.writestr(_info("modelDescription.xml"), b"b")
    assert entry_problems(path) == ["entry 'modelDescription.xml' appears twice"]


def test_not_a_zip_is_a_one_line_error(tmp_path):
    path = tmp_path / "junk.fmu"
    path.write_bytes(b"root:x:0:0:root:/root:/bin/bash\n")
    with pytest.raises(ArchiveError) as info:
        check_archive(path)
    assert str(path) in str(info.value) and "root:x" not in str(info.value).replace(str(path), "")


@pytest.mark.parametrize("case", ["dot-dot", "absolute", "symlink"])
def test_extract_checks_before_writing_anything(tmp_path, case):
    name, mode, _ = UNSAFE[case]
    path = crafted(None, tmp_path / "x.zip", name, mode)
    with zipfile.ZipFile(path, "a") as zf:     # a harmless entry too: it must not be written either
        zf.writestr(_info("aaa_first.txt"), b"x")
    dest = tmp_path / "dest"
    with pytest.raises(ArchiveError):
        extract(path, dest)
    assert not dest.exists() or not any(dest.iterdir())
    assert not (tmp_path / "evil.txt").exists()


def test_our_fmus_are_safe_archives_and_extract(fmu_dir, tmp_path):
    for fmu in sorted(Path(fmu_dir).glob("*.fmu")):
        assert entry_problems(fmu) == [], fmu.name
    dest = extract(Path(fmu_dir) / "Road.fmu", tmp_path / "Road")
    assert (dest / "modelDescription.xml").is_file()


# ----------------------------------------------------------------- FMUs loaded by the master

@pytest.fixture
def hostile_fmu_dir(fmu_dir, tmp_path):
    """The project's FMUs, the Damper with a '../' entry added."""
    folder = tmp_path / "fmus"
    folder.mkdir()
    for fmu in Path(fmu_dir).glob("*.fmu"):
        if fmu.name != "Damper.fmu":
            (folder / fmu.name).symlink_to(fmu)
    crafted(Path(fmu_dir) / "Damper.fmu", folder / "Damper.fmu", f"../../{uuid.uuid4().hex}.txt")
    return folder


def _run(fmu_dir):
    from mrcosim.master.run import run
    return run(SCENARIOS / "passive-linear.toml", overrides=["experiment.stop_time=0.01", "experiment.warmup=0.0"],
               fmu_dir=fmu_dir)


def _export_ssp(fmu_dir, tmp_path):
    from mrcosim.exchange.ssp_export import export_ssp
    return export_ssp(SCENARIOS / "paper-table4.toml", "passive", out=tmp_path / "x.ssp", seed=2,
                      fmu_dir=fmu_dir, stop_time=0.01, overrides=["experiment.warmup=0.0"])


def _export_container(fmu_dir, tmp_path):
    from mrcosim.exchange.container import export_container
    return export_container(SCENARIOS / "paper-table4.toml", "passive", out=tmp_path / "x.fmu", seed=2,
                            fmu_dir=fmu_dir)


@pytest.mark.parametrize("consumer", [lambda d, t: _run(d), _export_ssp, _export_container],
                         ids=["run", "export-ssp", "export-container"])
def test_the_master_refuses_an_fmu_with_an_unsafe_entry_before_extracting(hostile_fmu_dir, tmp_path, consumer):
    with pytest.raises(ConfigurationError) as info:
        consumer(hostile_fmu_dir, tmp_path)
    assert "Damper" in str(info.value) and "'..'" in str(info.value)


# ----------------------------------------------------------------- SSP archives and SSD sources

def _cli(*args, cwd) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "mrcosim.cli", *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def exported_ssp(fmu_dir, tmp_path_factory):
    from mrcosim.exchange.ssp_export import export_ssp
    return export_ssp(SCENARIOS / "paper-table4.toml", "passive", out=tmp_path_factory.mktemp("ssp") / "ok.ssp",
                      seed=2, fmu_dir=fmu_dir, stop_time=0.01, overrides=["experiment.warmup=0.0"])


def test_libcosim_command_refuses_a_zip_slip_ssp_and_writes_nothing_outside(exported_ssp, tmp_path):
    marker = f"mrcosim-zip-slip-{uuid.uuid4().hex}.txt"
    hostile = crafted(exported_ssp, tmp_path / "slip.ssp", f"../../../../../../../../tmp/{marker}")
    proc = _cli("libcosim", hostile, "--out", tmp_path / "out", cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr and str(hostile) in proc.stderr and "'..'" in proc.stderr
    assert not Path("/tmp", marker).exists()


def _with_source(ssp: Path, out: Path, component: str, source: str) -> Path:
    with zipfile.ZipFile(ssp) as zin, zipfile.ZipFile(out, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == "SystemStructure.ssd":
                data = data.replace(f'source="resources/{component}.fmu"'.encode(), f'source="{source}"'.encode())
            zout.writestr(info, data)
    return out


ESCAPING_SOURCES = ["../../elsewhere/Controller.fmu", "/tmp/Controller.fmu", "file:///tmp/Controller.fmu",
                    "resources/../../Controller.fmu", "..\\Controller.fmu"]


@pytest.mark.parametrize("source", ESCAPING_SOURCES)
def test_an_ssd_source_outside_the_ssd_folder_is_refused(tmp_path, source):
    text = (REPO / "models" / "quarter-car.ssd").read_text(encoding="utf-8")
    path = tmp_path / "escaping.ssd"
    path.write_text(text.replace('source="resources/Controller.fmu"', f'source="{source}"'), encoding="utf-8")
    with pytest.raises(SystemStructureError) as info:
        read_ssd(path)
    assert str(path) in str(info.value) and "Controller" in str(info.value) and repr(source) in str(info.value)


@pytest.mark.parametrize("source", ESCAPING_SOURCES)
def test_resolve_source_refuses_what_read_ssd_refuses(tmp_path, source):
    from mrcosim.master.ssp import resolve_source
    assert resolve_source("resources/./Damper.fmu", tmp_path) == tmp_path / "resources" / "Damper.fmu"
    with pytest.raises(SystemStructureError, match="component source"):
        resolve_source(source, tmp_path)


@pytest.mark.parametrize("runner", ["libcosim", "ours"])
def test_an_ssp_whose_source_climbs_out_is_refused_by_libcosim_and_our_master(exported_ssp, tmp_path, runner):
    from mrcosim.exchange.libcosim import run_libcosim, run_ours
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    with zipfile.ZipFile(exported_ssp) as zf:     # an FMU really is there, outside the archive
        (outside / "Controller.fmu").write_bytes(zf.read("resources/Controller.fmu"))
    hostile = _with_source(exported_ssp, tmp_path / "climb.ssp", "Controller", "../../elsewhere/Controller.fmu")
    with pytest.raises(ValueError) as info:
        (run_libcosim if runner == "libcosim" else run_ours)(hostile)
    assert "Controller" in str(info.value) and "'..'" in str(info.value)


# ----------------------------------------------------------------- mrcosim validate

@pytest.mark.parametrize("case", ["dot-dot", "absolute", "symlink"])
def test_validate_reports_unsafe_entries_as_a_failed_check_and_extracts_nothing(fmu_dir, tmp_path, case):
    from mrcosim.exchange import compliance
    name, mode, why = UNSAFE[case]
    hostile = crafted(Path(fmu_dir) / "Road.fmu", tmp_path / "Road.fmu", name, mode)
    report = compliance.check_fmu(hostile, fmus_dir=REPO / "fmus", tree=tmp_path / "tree", host=None,
                                  workdir=tmp_path / "work")
    assert [c.name for c in report.checks] == list(compliance.CHECKS)
    first = report.check("archive-entries")
    assert not first.ok and repr(name) in first.detail and why in first.detail
    assert all(not c.ok and "not run" in c.detail for c in report.checks[1:])
    assert not (tmp_path / "tree").exists() and not (tmp_path / "work").exists()


def test_validate_command_fails_on_an_unsafe_fmu(fmu_dir, tmp_path):
    hostile = crafted(Path(fmu_dir) / "Road.fmu", tmp_path / "Road.fmu", "../evil.txt")
    proc = _cli("validate", hostile, "--cross-check-dir", tmp_path / "tree", cwd=tmp_path)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    line = next(ln for ln in proc.stdout.splitlines() if "archive-entries" in ln)
    assert "FAIL" in line and "'../evil.txt'" in line


# ----------------------------------------------------------------- scenario and case names

UNSAFE_NAMES = ["/abs/path", "../../x", "a/b", ".hidden", "-leading-dash", "x" * 101, "with space", "C:x",
                "a\\b", "caf\u00e9"]


def _scenario(name: str, case: str = "only") -> dict:
    return {"scenario": {"name": name, "description": "d", "system": "quarter-car"},
            "experiment": {"stop_time": 0.01, "step": 0.001},
            "cases": [{"name": case}]}


@pytest.mark.parametrize("name", UNSAFE_NAMES)
def test_an_unsafe_scenario_name_is_refused_naming_file_and_key(tmp_path, name):
    path = tmp_path / "s.toml"
    path.write_text(f'[scenario]\nname = "{name.replace(chr(92), chr(92) * 2)}"\ndescription = "d"\n'
                    f'system = "quarter-car"\n[experiment]\nstop_time = 0.01\nstep = 0.001\n', encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(path) in str(info.value) and "scenario.name" in str(info.value)


@pytest.mark.parametrize("name", UNSAFE_NAMES)
def test_an_unsafe_case_name_is_refused_naming_the_key(name):
    with pytest.raises(ScenarioError) as info:
        load_scenario(_scenario("fine", name), origin="s.toml")
    assert "s.toml" in str(info.value) and "cases[0].name" in str(info.value)


@pytest.mark.parametrize("name", ["paper-table4", "improved_fuzzy", "passive-0.3A", "a" * 100])
def test_safe_names_are_accepted(name):
    assert load_scenario(_scenario(name, name)).name == name


# ----------------------------------------------------------------- messages never echo file content

SECRET = "root:x:0:0:root:/root:/bin/bash"


@pytest.mark.parametrize("text", [
    f"{SECRET}\ndaemon:x:1:1:daemon:/usr/sbin:/usr/sbin/nologin\n",        # /etc/passwd as the road
    f"distance,height\n0,0\n{SECRET},0\n",                                   # a data cell
    f"distance,height\n0,0\n1,{SECRET}\n",
    "distance,height\n0,0\n1,nan\n",
], ids=["header", "distance-cell", "height-cell", "nan-cell"])
def test_road_csv_errors_name_file_and_row_but_never_echo_content(tmp_path, text):
    path = tmp_path / "road.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError) as info:
        make_road("csv", {"csv.file": str(path)})
    message = str(info.value)
    assert str(path) in message and "row" in message and "expected" in message
    rest = message.replace(str(path), "")     # the path itself may hold any word (pytest-of-root ...)
    assert "root" not in rest and "daemon" not in rest and "nan" not in rest


def test_road_csv_binary_file_message_has_no_bytes_of_it(tmp_path):
    path = tmp_path / "road.csv"
    path.write_bytes(b"\xff\xfe\x89secret-bytes\x00")
    with pytest.raises(ValueError) as info:
        make_road("csv", {"csv.file": str(path)})
    rest = str(info.value).replace(str(path), "")
    assert str(path) in str(info.value) and "secret" not in rest and "0xff" not in rest


@pytest.mark.parametrize("before", [None, "/somewhere/else"], ids=["unset", "set"])
def test_temp_dir_env_sets_tmpdir_inside_and_restores_it_also_after_an_error(monkeypatch, tmp_path, before):
    if before is None:
        monkeypatch.delenv("TMPDIR", raising=False)
    else:
        monkeypatch.setenv("TMPDIR", before)
    with pytest.raises(RuntimeError), temp_dir_env(tmp_path):
        assert os.environ["TMPDIR"] == str(tmp_path)
        raise RuntimeError("inside")
    assert os.environ.get("TMPDIR") == before


def test_an_engine_an_ssp_run_cannot_have_is_refused_naming_the_scenario_not_none(exported_ssp):
    """An .ssp archive has no scenario file: the one-line error names its scenario (it said 'None:')."""
    from mrcosim.master.bindings import open_ssp
    from mrcosim.master.run import run
    from mrcosim.master.scenario import load_scenario
    from mrcosim.master.cosim import ConfigurationError
    data, fmus, extracted = open_ssp(exported_ssp)
    try:
        scenario = load_scenario(data, ['experiment.engine="container"', 'experiment.coupling="jacobi-transfer"'],
                                 origin=str(exported_ssp))
        with pytest.raises(ConfigurationError) as info:
            run(scenario, fmu_dir=fmus)
    finally:
        shutil.rmtree(extracted, ignore_errors=True)
    message = str(info.value)
    assert not message.startswith("None") and "experiment.engine" in message and scenario.name in message, message
