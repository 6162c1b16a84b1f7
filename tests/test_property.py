"""Property-based tests (issue 11): whatever the input, a valid run or a one-line error, never a crash.

- Random scenario files: a valid scenario mutated at random (keys added, removed or given values of
  any type: huge integers, NaN, infinities, strings, lists, tables), or plain random text, run through
  ``mrcosim run``. Every outcome is exit 0 (a run), 1 (a run stopped with its one-line error) or 2
  (a one-line UserError); stderr holds only ``error:``/``warning:``/``note:`` lines, never a
  traceback. The step bound is lowered to 100 macro steps here so that no example runs long.
- Random FMU call sequences through fmpy on the built FMUs, in a subprocess so that a crash is a
  failure and not the end of the suite: instantiate, setupExperiment, set/get of any value reference
  with any value (NaN, infinities, 32-bit extremes, any text), doStep at any time and size, reset,
  terminate, free, in any order. Every call returns a status other than fmi2Fatal (an fmi2Error is an
  answer, a fatal an exception that escaped the slave); the process finishes and exits 0, with no
  Python traceback on stderr. (This found: a Road stepped to t = 1e300 computed its outputs outside
  the step's error handling, fmi2Fatal; fixed in fmi_slave.do_step.)

Examples are derandomized (the same every run) and bounded (max_examples; about 30 s in total).
"""
from __future__ import annotations

import contextlib
import io
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path
from unittest import mock

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mrcosim.master.results as results_module
import mrcosim.master.scenario as scenario_module
from mrcosim.build import all_specs
from mrcosim.cli import main

SPECS = all_specs()
COMMON = settings(deadline=None, derandomize=True, database=None,
                  suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                         HealthCheck.data_too_large])

# ------------------------------------------------------------------ values

FLOATS = [0.0, -0.0, 1.0, -1.0, 0.3, 1e-3, 0.02, 1e300, -1e300, math.nan, math.inf, -math.inf, 5e-324,
          2.0 ** 31, 1e6]
INTS = [0, 1, -1, 7, 2 ** 31 - 1, -2 ** 31, 2 ** 31, 2 ** 32 + 1, -2 ** 63, 2 ** 64, 2 ** 70]
WORDS = ["fuzzy", "passive", "iso8608", "iso8608_sines", "csv", "bump", "sine", "tanh", "bouc_wen", "jacobi",
         "gauss-seidel", "jacobi-transfer", "sequential-transfer", "quarter-car", "/dev/zero", "../x", "", "C", "Z",
         "damper-tanh-reading-a", "road-bump-50mm", "m", "kg", "s", "A"]
scalars = st.one_of(st.sampled_from(FLOATS), st.sampled_from(INTS), st.integers(-2 ** 70, 2 ** 70),
                    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(WORDS),
                    st.text(max_size=8), st.booleans())
values = st.one_of(scalars, st.lists(scalars, max_size=3),
                   st.dictionaries(st.sampled_from(["value", "unit", "x"]), scalars, max_size=2))

# ------------------------------------------------------------------ scenario files

_VARIABLES = sorted({v.name for spec in SPECS.values() for v in spec.variables})
KEYS = sorted(scenario_module.SCENARIO_KEYS | scenario_module.HEAD_KEYS | scenario_module.EXPERIMENT_KEYS
              | scenario_module.COMPONENT_KEYS | scenario_module.CASE_KEYS | set(SPECS) | set(_VARIABLES))


def base_scenario() -> dict:
    return {
        "scenario": {"name": "prop", "description": "property test", "system": "quarter-car"},
        "experiment": {"stop_time": 0.02, "step": 0.001, "warmup": 0.0},
        "components": {"Road": {"parameter_set": "road-bump-50mm"},
                       "Damper": {"parameter_set": "damper-tanh-reading-a", "parameters": {"variant": "tanh"}},
                       "Vehicle": {"parameters": {"ms": 391.0}}},
        "cases": [{"name": "a", "components": {"Controller": {"parameters": {"variant": "passive"}}}}],
    }


def _paths(node, prefix=()):
    """Every (path, container) in a nested dict/list."""
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, prefix + (i,))


EXPERIMENT_VALUES = st.one_of(st.sampled_from([0.001, 0.002, 0.0005, 0.01, 0.02, 0.04, 0.0, 1e-9, 1e9, 7]),
                              st.sampled_from(["jacobi", "gauss-seidel", "jacobi-transfer", "sequential-transfer"]),
                              st.lists(st.sampled_from(INTS), max_size=3), st.booleans(),
                              st.dictionaries(st.sampled_from(sorted(SPECS)), st.sampled_from([1, 2, 3, 0, 2 ** 40]),
                                              max_size=2), values)
EXPERIMENT_TYPED = {
    "stop_time": st.sampled_from([0.02, 0.04, 0.4, 0.0, -1.0, 1e9, 0.0205]),
    "step": st.sampled_from([0.001, 0.002, 0.0005, 0.01, 0.003, 0.0, 5e-324]),
    "output_interval": st.sampled_from([0.001, 0.002, 0.004, 0.0015, 0.0]),
    "warmup": st.sampled_from([0.0, 0.01, 0.02, -0.1]),
    "coupling": st.sampled_from(["jacobi", "gauss-seidel", "jacobi-transfer", "sequential-transfer", "euler"]),
    "clock": st.sampled_from(["product", "sum", "sum-h", "nanoseconds", "k*h"]),
    "seeds": st.lists(st.sampled_from([1, 2, 3, 2 ** 31 - 1, 2 ** 31, 2 ** 32 + 1, -1]), max_size=3),
    "step_multiples": st.dictionaries(st.sampled_from(["Controller", "Damper", "Vehicle", "Road", "Nope"]),
                                      st.sampled_from([1, 2, 3, 4, 0, 2 ** 40]), max_size=2),
    "check_plausibility": st.sampled_from([True, False, "no"]),
    "engine": st.sampled_from(["compiled", "master", "container", "turbo"]),
    "interface": st.sampled_from(["cs", "me", "ME"]),
    "interfaces": st.dictionaries(st.sampled_from(["Controller", "Damper", "Vehicle", "Road", "Nope"]),
                                  st.sampled_from(["cs", "me", "both"]), max_size=2),
    "me_solver": st.sampled_from(["rk4", "euler", "cvode", "rk45"]),
    "me_substeps": st.sampled_from([1, 2, 0, 10 ** 6]),
    "me_tolerance": st.sampled_from([1e-8, 1e-4, 0.0, 2.0]),
}
COMPONENT_NAMES = ["Road", "Vehicle", "Damper", "Controller"]   # the quarter-car system


def _settable(name: str) -> list[str]:
    return [v.name for v in SPECS[name].variables if v.causality in ("parameter", "input")]


def _typed_values(comp: str, var: str):
    """Values of the variable's own type near its default, some out of range: mostly runs, some refusals."""
    v = next(x for x in SPECS[comp].variables if x.name == var)
    if v.type == "Real":
        d = float(v.start or 0.0)
        return st.sampled_from([d, 0.5 * d, 2.0 * d, -d, d + 1e-3, 0.0, 1e300, math.nan])
    if v.type == "Integer":
        d = int(v.start or 0)
        return st.sampled_from([d, d + 1, 0, -1, 2 ** 31 - 1, 2 ** 31])
    return st.sampled_from(sorted(SPECS[comp].variants) + ["", "Z", "unknown"]) if var == SPECS[comp].variant_key \
        else st.sampled_from(["", "C", "A", "H", "Z", "/dev/zero", "missing.csv"])


def _mutate(data: dict, draw) -> dict:
    """Mostly parameter and experiment values (deep checks, FMU refusals, runs), sometimes structure."""
    for _ in range(draw(st.integers(1, 3))):
        kind = ("parameter", "parameter", "parameter", "experiment", "structure")[draw(st.integers(0, 4))]
        if kind == "parameter":
            comp = draw(st.sampled_from(COMPONENT_NAMES))
            var = draw(st.sampled_from(_settable(comp)))
            where = draw(st.sampled_from(["components", "case"]))
            table = data.get("components") if where == "components" else \
                (data.get("cases") or [{}])[0].get("components") if isinstance(data.get("cases"), list) \
                and data["cases"] and isinstance(data["cases"][0], dict) else None
            if isinstance(table, dict):
                body = table.setdefault(comp, {})
                if isinstance(body, dict):
                    params = body.setdefault("parameters", {})
                    if isinstance(params, dict):
                        params[var] = draw(values) if draw(st.integers(0, 5)) == 0 else draw(_typed_values(comp, var))
            continue
        if kind == "experiment" and isinstance(data.get("experiment"), dict):
            key = draw(st.sampled_from(sorted(scenario_module.EXPERIMENT_KEYS)))
            data["experiment"][key] = draw(values) if draw(st.integers(0, 3)) == 0 else draw(EXPERIMENT_TYPED[key])
            continue
        paths = [p for p in _paths(data) if p]
        path = draw(st.sampled_from(paths))
        parent = data
        for k in path[:-1]:
            parent = parent[k]
        action = draw(st.sampled_from(["set", "delete", "add"]))
        if action == "delete":
            del parent[path[-1]]
        elif action == "set":
            parent[path[-1]] = draw(values)
        else:
            target = parent[path[-1]]
            if isinstance(target, dict):
                target[draw(st.one_of(st.sampled_from(KEYS), st.text(min_size=1, max_size=6)))] = draw(values)
            elif isinstance(target, list):
                target.append(draw(values))
    return data


def _key(k) -> str:
    return json.dumps(str(k), ensure_ascii=False)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"


def toml_text(data: dict) -> str:
    lines = []
    for key, value in data.items():
        if key == "cases" and isinstance(value, list) and value and all(isinstance(c, dict) for c in value):
            continue
        if isinstance(value, dict):
            lines.append(f"[{_key(key)}]")
            lines += [f"{_key(k)} = {_toml_value(v)}" for k, v in value.items()]
        else:
            lines.insert(0, f"{_key(key)} = {_toml_value(value)}")
    cases = data.get("cases")
    if isinstance(cases, list) and cases and all(isinstance(c, dict) for c in cases):
        for case in cases:
            lines.append("[[cases]]")
            lines += [f"{_key(k)} = {_toml_value(v)}" for k, v in case.items()]
    return "\n".join(lines) + "\n"


@st.composite
def scenario_texts(draw):
    if draw(st.integers(0, 9)) == 0:
        return draw(st.text(max_size=200))     # not even TOML, mostly
    return toml_text(_mutate(base_scenario(), draw))


ALLOWED_STDERR = ("mrcosim: error: ", "error: ", "warning: ", "note: ")


@settings(COMMON, max_examples=150)
@given(text=scenario_texts())
def test_a_random_scenario_file_runs_or_fails_with_one_line_errors(fmu_dir, text):
    # plots cost 3 s a run and are not what is tested here (csv, mat and summary.json are still written)
    with tempfile.TemporaryDirectory() as tmp, mock.patch.object(scenario_module, "MAX_STEPS_PER_RUN", 100), \
            mock.patch.object(results_module, "plot", lambda result, out: []):
        path = Path(tmp) / "random.toml"
        path.write_text(text, encoding="utf-8")
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(["run", str(path), "--fmu-dir", str(fmu_dir), "--out", str(Path(tmp) / "out")])
        lines = [line for line in err.getvalue().splitlines() if line.strip()]
        assert code in (0, 1, 2), code
        assert all(line.startswith(ALLOWED_STDERR) for line in lines), err.getvalue()
        assert "Traceback" not in err.getvalue()
        if code == 2:
            assert len(lines) == 1 and lines[0].startswith("mrcosim: error: "), err.getvalue()
        if code == 1:
            assert any(line.startswith("error: run '") for line in lines), err.getvalue()


# ------------------------------------------------------------------ FMU call sequences

HARNESS = r'''
import json, math, sys
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

def decode(x):
    return {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}.get(x, x) if isinstance(x, str) and x in ("nan", "inf", "-inf") else x

statuses = []
for job in json.loads(sys.stdin.read()):
    path = job["fmu"]
    md = read_model_description(path)
    folder = extract(path)
    live = []
    for op in job["ops"]:
        name, args = op[0], [decode(a) for a in op[1:]]
        if name == "instantiate" or not live:
            fmu = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                            instanceName=f"p{len(live)}")
            try:
                fmu.instantiate(loggingOn=False)
            except Exception as exc:
                statuses.append(f"instantiate:{type(exc).__name__}")
                continue
            live.append(fmu)
            if name == "instantiate":
                continue
        fmu = live[-1]
        try:
            if name == "setup":
                fmu.setupExperiment(startTime=args[0], stopTime=args[1])
            elif name == "enter":
                fmu.enterInitializationMode()
            elif name == "exit":
                fmu.exitInitializationMode()
            elif name == "setReal":
                fmu.setReal([args[0]], [float(args[1])])
            elif name == "setInteger":
                fmu.setInteger([args[0]], [args[1]])
            elif name == "setString":
                fmu.setString([args[0]], [args[1]])
            elif name == "getReal":
                fmu.getReal([args[0]])
            elif name == "getInteger":
                fmu.getInteger([args[0]])
            elif name == "doStep":
                fmu.doStep(currentCommunicationPoint=args[0], communicationStepSize=args[1])
            elif name == "reset":
                fmu.reset()
            elif name == "terminate":
                fmu.terminate()
            elif name == "free":
                fmu.freeInstance()
                live.pop()
            statuses.append(f"{name}:ok")
        except FMICallException as exc:
            statuses.append(f"{name}:status{exc.status}")
        except (OverflowError, TypeError, ValueError, UnicodeEncodeError) as exc:   # refused by ctypes/fmpy
            statuses.append(f"{name}:host-{type(exc).__name__}")
    for fmu in live:
        fmu.freeInstance()
print(json.dumps(statuses))
print("done")
'''

TIMES = [0.0, 1e-3, 0.5, -1.0, 1e6, 1e300, "nan", "inf", "-inf"]
STEPS = [1e-3, 0.01, 0.5, 0.0, -1e-3, 1e6, 1e300, "nan", "inf"]
REALS = [0.0, 1.0, -1.0, 0.3, 1e-3, 0.02, 1e-9, 1e300, -1e300, "nan", "inf", "-inf", 5e-324, 2.0 ** 31, 1e6]
INT32 = [0, 1, -1, 2 ** 31 - 1, -2 ** 31, 2 ** 31, 2 ** 40]


def _ops(n_vars: int):
    vr = st.integers(0, n_vars + 1)
    return st.lists(st.one_of(
        st.just(["instantiate"]), st.just(["enter"]), st.just(["exit"]), st.just(["reset"]),
        st.just(["terminate"]), st.just(["free"]),
        st.tuples(st.just("setup"), st.sampled_from(TIMES), st.sampled_from([None, 1.0, 1e6, "nan"])).map(list),
        st.tuples(st.just("setReal"), vr, st.sampled_from(REALS)).map(list),
        st.tuples(st.just("setInteger"), vr, st.sampled_from(INT32)).map(list),
        st.tuples(st.just("setString"), vr, st.one_of(st.sampled_from(WORDS), st.text(max_size=6))).map(list),
        st.tuples(st.just("getReal"), vr).map(list), st.tuples(st.just("getInteger"), vr).map(list),
        st.tuples(st.just("doStep"), st.sampled_from(TIMES), st.sampled_from(STEPS)).map(list),
    ), min_size=1, max_size=14)


@st.composite
def jobs(draw):
    out = []
    for _ in range(draw(st.integers(3, 6))):
        name = draw(st.sampled_from(sorted(SPECS)))
        out.append({"name": name, "ops": draw(_ops(len(SPECS[name].variables)))})
    return out


def _start_sequences(name: str) -> list:
    """A well-formed life cycle to prefix some sequences with, so that random calls also reach stepComplete."""
    return [["setup", 0.0, 1.0], ["enter"], ["exit"]]


@pytest.mark.parametrize("kind", ["python", "native"])
@settings(COMMON, max_examples=12)
@given(batch=jobs(), prefixed=st.lists(st.booleans(), min_size=6, max_size=6))
def test_random_fmu_call_sequences_never_crash_the_host(fmu_dirs, tmp_path, kind, batch, prefixed):
    payload = []
    for job, prefix in zip(batch, prefixed):
        ops = (_start_sequences(job["name"]) + job["ops"]) if prefix else job["ops"]
        payload.append({"fmu": str(fmu_dirs[kind] / f"{job['name']}.fmu"), "ops": ops})
    import os
    env = dict(os.environ, TMPDIR=str(tmp_path))
    proc = subprocess.run([sys.executable, "-c", HARNESS], input=json.dumps(payload), capture_output=True,
                          text=True, timeout=300, env=env)
    assert proc.returncode == 0, f"exit {proc.returncode} on {json.dumps(payload)[:3000]}\n{proc.stderr[-3000:]}"
    assert proc.stdout.rstrip().endswith("done"), proc.stdout[-2000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    statuses = json.loads(proc.stdout.splitlines()[-2])
    # fmi2Fatal (4) would be an exception the slave did not turn into an answer: a defect, not a refusal
    assert not [s for s in statuses if s.endswith(":status4")], f"fmi2Fatal on {json.dumps(payload)[:3000]}"
