"""The CLI costs its command, not every library (issue 17, item 2a): heavy imports stay in the functions
that need them. Each check runs in a fresh interpreter, since this test process has imported them all."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("scipy", "matplotlib", "dask", "distributed")

CASES = {
    "import": "import mrcosim.cli",
    "help": "import mrcosim.cli; mrcosim.cli.make_parser()",
    "catalogue": ("import contextlib, io, mrcosim.cli\n"
                  "with contextlib.redirect_stdout(io.StringIO()):\n"
                  "    assert mrcosim.cli.main(['catalogue']) == 0"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_cli_does_not_import_heavy_libraries(case):
    code = CASES[case] + f"\nimport json, sys\nprint(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}} & set({list(HEAVY)!r}))))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.splitlines()[-1]) == [], f"'{case}' imported {done.stdout.strip()}"


def test_the_master_package_still_gives_its_names():
    # the package imports lazily; `mrcosim.master.run` stays the function even after its submodule loads
    done = subprocess.run([sys.executable, "-c", "import mrcosim.master.run as m; import mrcosim.master as p\n"
                           "from mrcosim.master import run, Result, load_scenario, write_ssd\n"
                           "assert callable(run) and run is p.run and not isinstance(run, type(p))\n"
                           "print(run.__module__)"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "mrcosim.master.run"
