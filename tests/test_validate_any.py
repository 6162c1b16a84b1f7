"""``mrcosim validate`` on anyone's FMU (issue 15, item 4): the Reference-FMUs corpus and a broken set.

Over the corpus (``../shared/hosts/reference-fmus``, FMI 2.0 and 3.0, each with CS and ME) every check
passes or is skipped for a reason that holds; nothing is written into our cross-check tree. The broken
set is made here from good corpus FMUs (their modelDescription edited, or their own sources patched and
compiled): each defect is caught by the check named for it. Skipped where the corpus is absent.

The default run validates one FMU per FMI version and each broken FMU through the named check alone;
the whole corpus and the whole suite over the broken set are ``slow``.
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest

from mrcosim.exchange import compliance
from mrcosim.exchange.compliance import CHECKS, ROBUSTNESS

from corpus import CORPUS

CORPUS_FMUS = sorted(CORPUS.glob("[23].0/*.fmu"))
pytestmark = pytest.mark.skipif(not CORPUS_FMUS, reason=f"Reference-FMUs corpus not found at {CORPUS} "
                                                        f"(hosts/README.md)")

# Why a check may be skipped on a corpus FMU: the reason must be this one (it holds for that FMU).
SKIP_REASONS = {
    "c-host": r"runs FMI 2\.0 co-simulation; this is FMI 3\.0",
    "cross-check-tree": r"not an mrcosim FMU .*holds the project's FMUs only",
    "reference-cs": r"no reference: .* holds no scalar numeric output|no co-simulation interface",
    "reference-me": r"no reference: .* holds no scalar numeric output|no model exchange interface",
    "dependencies": r"no Real inputs or no Real outputs to perturb",
    "state-restore": r"canGetAndSetFMUstate is false|no Real outputs to compare",
    "finite-outputs": r"no Real outputs",
}
SCHEDULED_ONLY = {"3.0/Clocks.fmu"}   # Scheduled Execution only: nothing after the schema applies
# Defects of the corpus as built here, each failing the check named for it (the evidence it gives).
CORPUS_DEFECTS = {("3.0/Roberts.fmu", "archive-entries"): "appears twice"}


def _key(fmu: Path) -> str:
    return f"{fmu.parent.name}/{fmu.name}"


def _assert_pass_or_reasoned_skip(fmu: Path, report) -> None:
    key = _key(fmu)
    assert [c.name for c in report.checks] == list(CHECKS)
    defects = {c: why for (f, c), why in CORPUS_DEFECTS.items() if f == key}
    if defects:   # an unsafe archive: the suite extracts nothing and runs nothing else
        for check, evidence in defects.items():
            assert not report.check(check).ok and evidence in report.check(check).detail
        return
    for c in report.checks:
        if key in SCHEDULED_ONLY and CHECKS.index(c.name) > CHECKS.index("schema"):
            assert c.skipped and "Scheduled Execution" in c.detail, (c.name, c.detail)
        elif c.skipped:
            assert c.name in SKIP_REASONS or "no co-simulation interface" in c.detail, (c.name, c.detail)
            if c.name in SKIP_REASONS:
                assert re.search(SKIP_REASONS[c.name], c.detail), (c.name, c.detail)
        else:
            assert c.ok, f"{key} {c.name}: {c.detail}"


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    return tmp_path_factory.mktemp("tree")


@pytest.mark.parametrize("fmu", [CORPUS / "2.0" / "Feedthrough.fmu", CORPUS / "3.0" / "Feedthrough.fmu"],
                         ids=["2.0-Feedthrough", "3.0-Feedthrough"])
def test_a_foreign_fmu_passes_or_skips_for_a_reason_and_stays_out_of_our_tree(fmu, tree, tmp_path):
    report = compliance.run_suite([fmu], tree=tree)
    _assert_pass_or_reasoned_skip(fmu, report.fmus[0])
    assert not any(tree.iterdir()), "a foreign FMU was written into the cross-check tree"
    assert report.fmus[0].check("reference-cs").detail.startswith("fmpy (CS) reproduces the FMU's extra/")
    assert report.fmus[0].check("reference-me").detail.startswith("fmpy (ME) reproduces the FMU's extra/")


def test_without_a_reference_a_check_says_skipped_no_reference(tmp_path, tree):
    fmu = tmp_path / "Feedthrough.fmu"
    _rewrite(CORPUS / "3.0" / "Feedthrough.fmu", fmu, drop=lambda name: name.startswith(compliance.LS_REF))
    report = compliance.run_suite([fmu], tree=tree).fmus[0]
    for check in ("reference-cs", "reference-me"):
        assert report.check(check).skipped and report.check(check).detail == "skipped: no reference"
    assert report.ok


@pytest.mark.slow
@pytest.mark.parametrize("fmu", CORPUS_FMUS, ids=_key)
def test_the_whole_corpus_passes_or_skips_for_a_reason(fmu, tree):
    _assert_pass_or_reasoned_skip(fmu, compliance.run_suite([fmu], tree=tree).fmus[0])
    assert not any(tree.iterdir())


# ------------------------------------------------------------------ the broken set

def _rewrite(src: Path, out: Path, *, drop=lambda name: False, edit=None, replace=None) -> Path:
    """Copy an FMU archive; ``drop`` entries, ``edit`` modelDescription.xml (text -> text), ``replace``
    entries (name -> bytes)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            if drop(item.filename):
                continue
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml" and edit is not None:
                data = edit(data.decode("utf-8")).encode("utf-8")
            data = (replace or {}).get(item.filename, data)
            zout.writestr(item, data)
    return out


def _edit(old: str, new: str):
    def edit(text):
        assert old in text, old
        return text.replace(old, new, 1)
    return edit


def _recompiled(src: Path, out: Path, patches: dict[str, tuple[str, str]], tmp: Path) -> Path:
    """The FMU with its binary rebuilt from its own sources after ``patches`` (file -> (old, new))."""
    import fmpy
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler to rebuild the FMU from its sources")
    work = tmp / "src"
    with zipfile.ZipFile(src) as zf:
        zf.extractall(work)
    for name, (old, new) in patches.items():
        path = work / "sources" / name
        text = path.read_text(encoding="utf-8")
        assert old in text, (name, old)
        path.write_text(text.replace(old, new), encoding="utf-8")
    ident = src.stem
    lib = tmp / f"{ident}.so"
    subprocess.run([cc, "-shared", "-fPIC", "-O1", f"-I{work / 'sources'}",
                    f"-I{Path(fmpy.__file__).parent / 'c-code'}", "-o", str(lib), str(work / "sources" / "all.c")],
                   check=True, capture_output=True)
    return _rewrite(src, out, replace={f"binaries/linux64/{ident}.so": lib.read_bytes()})


FEEDTHROUGH, DAHLQUIST = CORPUS / "2.0" / "Feedthrough.fmu", CORPUS / "2.0" / "Dahlquist.fmu"
BROKEN = {   # defect -> (the check named for it, how to make it from a good FMU)
    "wrong-guid": ("wrong-guid", lambda out, tmp: _rewrite(FEEDTHROUGH, out, edit=_edit(
        'guid="{37B954F1', 'guid="{47B954F1'))),
    "missing-binary": ("binaries", lambda out, tmp: _rewrite(FEEDTHROUGH, out, drop=lambda n: n.endswith(".so"))),
    "schema-error": ("schema", lambda out, tmp: _rewrite(FEEDTHROUGH, out, edit=_edit(
        'causality="output"', 'causality="outlet"'))),
    "illegal-calls-accepted": ("dostep-before-init", lambda out, tmp: _recompiled(DAHLQUIST, out, {
        "fmi2Functions.c": ("if (!allowedState(S, MASK_fmi2##F, #F)) CALL(Error);", "")}, tmp)),
    "non-finite-outputs": ("finite-outputs", lambda out, tmp: _recompiled(DAHLQUIST, out, {
        "model.c": ("values[(*index)++] = M(x);", "values[(*index)++] = M(x) / (M(x) - M(x));")}, tmp)),
    "lying-dependencies": ("dependencies", lambda out, tmp: _rewrite(FEEDTHROUGH, out, edit=_edit(
        'dependencies="6" dependenciesKind="constant"', 'dependencies=""'))),
    "state-not-restored": ("state-restore", lambda out, tmp: _recompiled(DAHLQUIST, out, {
        "fmi2Functions.c": ("setFMUState(S, FMUstate);", "(void)FMUstate;")}, tmp)),
}


def _only(fmu: Path, check: str, tmp: Path) -> compliance.Check:
    """The one named check on ``fmu``, run by the code the suite runs for it."""
    from fmpy import read_model_description
    if check == "schema":
        errors = compliance.schema_errors(fmu)
        return compliance.Check(check, not errors, "; ".join(errors))
    if check == "binaries":
        problems = compliance.binary_problems(fmu, read_model_description(str(fmu)))
        return compliance.Check(check, not problems, "; ".join(problems))
    assert check in ROBUSTNESS
    reported, _, why = compliance._child(fmu, [check], timeout=120)
    return reported.get(check) or compliance.Check(check, False, f"not reported: {why}")


@pytest.fixture(params=sorted(BROKEN))
def broken(request, tmp_path):
    check, make = BROKEN[request.param]
    return request.param, check, make(tmp_path / f"{request.param}.fmu", tmp_path)


def test_each_broken_fmu_is_caught_by_the_check_named_for_it(broken, tmp_path):
    defect, check, fmu = broken
    result = _only(fmu, check, tmp_path)
    assert not result.ok and not result.skipped, f"{defect}: {check} passed: {result.detail}"


@pytest.mark.parametrize("check", sorted({c for c, _ in BROKEN.values()}))
def test_the_good_fmus_pass_the_checks_the_broken_ones_fail(check, tmp_path):
    for good in (FEEDTHROUGH, DAHLQUIST):
        result = _only(good, check, tmp_path)
        assert result.ok, f"{good.name} {check}: {result.detail}"


@pytest.mark.slow
def test_the_suite_over_the_broken_set(broken, tmp_path, tree):
    defect, check, fmu = broken
    report = compliance.run_suite([fmu], tree=tree).fmus[0]
    assert not report.check(check).ok, f"{defect}: {check}: {report.check(check).detail}"
    assert not report.ok
    (tmp_path / "report.json").write_text(json.dumps(compliance.Report([report], str(tree)).as_dict()))


def test_the_json_report_keeps_fmus_that_share_a_name_apart():
    """Dahlquist 2.0 and 3.0 are both 'Dahlquist': keyed by path where names collide, so neither is lost."""
    fmus = [compliance.FmuReport("Dahlquist", "2.0/Dahlquist.fmu", [compliance.Check("schema", True)]),
            compliance.FmuReport("Dahlquist", "3.0/Dahlquist.fmu", [compliance.Check("schema", False)]),
            compliance.FmuReport("Stair", "3.0/Stair.fmu", [compliance._skip("schema", "why")])]
    data = compliance.Report(fmus, "tree").as_dict()
    assert list(data["fmus"]) == ["Dahlquist (2.0/Dahlquist.fmu)", "Dahlquist (3.0/Dahlquist.fmu)", "Stair"]
    assert data["failed"] == ["Dahlquist (3.0/Dahlquist.fmu):schema"]
    assert data["fmus"]["Stair"]["checks"][0]["skipped"] is True and data["fmus"]["Stair"]["passed"] is True
