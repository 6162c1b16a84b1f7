"""The order `make test` hands modules to its workers (tests/conftest.py) and tools/test_costs.py's figures."""
from __future__ import annotations

import subprocess
import sys
from collections import OrderedDict
from pathlib import Path

import pytest

import conftest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import test_costs  # noqa: E402

# test_a: one costly test; test_b and test_c: more tests, cheaper (xdist's own order puts test_a last)
JUNIT = """<?xml version="1.0" encoding="utf-8"?>
<testsuites><testsuite name="pytest">
<testcase classname="tests.test_a" name="test_one[x]" time="40.0"/>
<testcase classname="tests.test_b" name="test_two" time="19.5"/>
<testcase classname="tests.test_b" name="test_three" time="0.5"/>
<testcase classname="tests.test_b" name="test_four" time="0.0"/>
<testcase classname="tests.test_c" name="test_five" time="20.0"/>
<testcase classname="tests.test_c" name="test_six" time="0.0"/>
</testsuite></testsuites>
"""


@pytest.mark.parametrize("module", sorted(conftest.MODULE_SECONDS))
def test_every_module_with_a_figure_exists(module):
    # a renamed or removed module would leave a figure that orders nothing
    assert (ROOT / module).is_file(), f"tests/conftest.py MODULE_SECONDS names {module}, which is not there"


def test_a_module_without_a_figure_counts_its_tests():
    tests = dict.fromkeys(["tests/test_not_listed.py::a", "tests/test_not_listed.py::b"], False)
    assert conftest.scope_seconds("tests/test_not_listed.py", tests) == 2 * conftest.DEFAULT_TEST_SECONDS


def test_the_costliest_module_is_handed_out_first(monkeypatch):
    """The scheduler's queue in cost order, whatever its number of tests (xdist's own order)."""
    pytest.importorskip("xdist")
    monkeypatch.setattr(conftest, "MODULE_SECONDS", {"tests/test_few.py": 100.0, "tests/test_many.py": 5.0})
    queue = OrderedDict([("tests/test_many.py", {f"tests/test_many.py::t{i}": False for i in range(50)}),
                         ("tests/test_unknown.py", {f"tests/test_unknown.py::t{i}": False for i in range(70)}),
                         ("tests/test_few.py", {"tests/test_few.py::t": False})])

    class Config:   # what the scheduler reads of `pytest -n 2 --dist loadscope`
        def getvalue(self, name):
            return {"dist": "loadscope", "tx": ["2*popen"]}[name]

    scheduler = conftest.pytest_xdist_make_scheduler(Config(), None)
    handed = []
    monkeypatch.setattr(type(scheduler).__mro__[1], "_assign_work_unit",
                        lambda self, node: handed.append(self.workqueue.popitem(last=False)[0]))
    scheduler.workqueue = queue
    for _ in range(3):
        scheduler._assign_work_unit(node=None)
    assert handed == ["tests/test_few.py", "tests/test_unknown.py", "tests/test_many.py"]


def test_costs_are_summed_per_module(tmp_path):
    xml = tmp_path / "run.xml"
    xml.write_text(JUNIT, encoding="utf-8")
    assert test_costs.module_seconds(xml) == {"tests/test_a.py": (40.0, 1), "tests/test_b.py": (20.0, 3),
                                             "tests/test_c.py": (20.0, 2)}


def test_the_replay_gives_each_module_to_the_first_free_worker():
    assert test_costs.makespan([40.0, 20.0, 20.0], 2) == 40.0
    assert test_costs.makespan([20.0, 20.0, 40.0], 2) == 60.0   # the costly one last runs alone
    assert test_costs.makespan([20.0, 20.0, 40.0], 1) == 80.0


def test_the_tool_prints_both_orders_and_refuses_a_bad_file(tmp_path):
    xml = tmp_path / "run.xml"
    xml.write_text(JUNIT, encoding="utf-8")
    done = subprocess.run([sys.executable, str(ROOT / "tools" / "test_costs.py"), str(xml), "--workers", "2"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "most tests first (xdist's order): 60.0 s" in done.stdout
    assert "costliest first by these figures: 40.0 s" in done.stdout
    (tmp_path / "bad.xml").write_text("<testsuites", encoding="utf-8")
    bad = subprocess.run([sys.executable, str(ROOT / "tools" / "test_costs.py"), str(tmp_path / "bad.xml")],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "Traceback" not in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and "bad.xml" in bad.stderr
