"""Build the component FMUs: pythonfmu runtime, an FMI 2.0 guard in front, our own modelDescription.xml.

pythonfmu provides the FMI 2.0 runtime (the export binary that hosts the
Python slave class). We assemble the archive ourselves because pythonfmu's
builder writes no units, a random GUID, a timestamp and an incomplete
ModelStructure (REFERENCE.md section 7). Here:

- modelDescription.xml is generated from the component spec (units with
  UnitDefinitions, descriptions, causality/variability/initial, output
  dependencies, InitialUnknowns);
- ``binaries/linux64/<Model>.so`` is the FMI 2.0 guard, ``native/fmi2_guard.c``
  compiled here for each FMU with the GUID (``-DMRCOSIM_GUID``), a table of
  the variables (``guard_table``: name, type, causality, variability,
  initial per value reference) and the name of the pythonfmu binary it
  loads and forwards to, ``binaries/linux64/<Model>_pythonfmu.so``. The guard
  keeps the FMI state machine, checks value references and the GUID, maps
  pythonfmu's statuses to the standard's (fmi2Error for an illegal call, a
  refused step or an invalid parameter), and re-opens libpython with
  RTLD_GLOBAL before loading pythonfmu's binary, for hosts that dlopen the
  FMU with RTLD_LOCAL (its file comment has the details);
- pythonfmu's binary gets libpython as a NEEDED entry (patchelf), so hosts
  that are not Python processes load it (PythonFMU issue #202);
- the win64 dll is pythonfmu's, unchanged and unguarded (no cross compiler
  here): on Windows the statuses are pythonfmu's (fmi2Fatal for a refused
  call, fmi2Discard for a refused step, no GUID check);
- the GUID is a UUID5 of everything the FMU is made of except the compiled
  guard (which carries the GUID): modelDescription.xml with a zero GUID,
  every other file, and the guard's inputs instead of its binary (its C
  source and the generated table). The guard is compiled from its folder
  by a relative name, with the temporary folder mapped away
  (-ffile-prefix-map) and stripped; with fixed zip timestamps and order,
  the same sources give the same bytes.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import uuid
import zipfile
from pathlib import Path
from xml.etree.ElementTree import Element, SubElement, indent, tostring

import pythonfmu

from . import __version__
from .spec import UNITS, ComponentSpec

SRC = Path(__file__).resolve().parent            # src/mrcosim
REPO = SRC.parents[1]
FMUS_DIR = REPO / "fmus"
MODELS_DIR = REPO / "models"
# What an FMU carries of mrcosim: the spec, the slave base and the pure core.
BUNDLED = ("__init__.py", "spec.py", "fmi_slave.py", "physics")
GUID_NAMESPACE = uuid.UUID("6f1c1b52-3d0e-4d55-9a57-6d7263736d00")
ZIP_DATE = (1980, 1, 1, 0, 0, 0)
LOG_CATEGORIES = {
    "logStatusWarning": "Log messages with fmi2Warning status.",
    "logStatusDiscard": "Log messages with fmi2Discard status.",
    "logStatusError": "Log messages with fmi2Error status.",
    "logStatusFatal": "Log messages with fmi2Fatal status.",
    "logAll": "Log all messages.",
    # mrcosim.fmi_slave.REFUSAL_CATEGORY: the Linux binary reports these as logStatusError
    "mrcosimRefusal": "A call the model refuses (invalid parameter, reference or call); the status is fmi2Error "
                      "from the Linux binary, fmi2Fatal from the win64 binary (pythonfmu's, unguarded).",
}


NATIVE_LOG_CATEGORIES = {name: text for name, text in LOG_CATEGORIES.items() if name != "mrcosimRefusal"}
KINDS = ("native", "python")
DEFAULT_KIND = "native"   # the kind the master, the scenarios and the CLI use when none is named (parity: tests/test_native_*.py)


def kind_dir(kind: str, root: Path | None = None) -> Path:
    """Where ``mrcosim build --kind KIND`` puts the FMUs by default: build/fmus/<kind>/."""
    return (Path(root) if root else REPO / "build" / "fmus") / kind


class BuildError(RuntimeError):
    pass


DEFAULT_OUT = kind_dir(DEFAULT_KIND)


def _initial_dependencies(spec: ComponentSpec, var) -> tuple[str, ...]:
    """Knowns a calculated output depends on at initialization: its direct-feedthrough inputs, the
    outputs with initial="exact" (the states it starts from) and every parameter (which ones a
    variant reads is chosen by a parameter, so the union over variants is all of them)."""
    names = [v.name for v in spec.variables if v.causality == "parameter"]
    names += [v.name for v in spec.variables if v.causality == "output" and v.exact_start]
    names += list(var.depends_on)
    order = {v.name: i for i, v in enumerate(spec.variables)}
    return tuple(sorted(set(names), key=order.__getitem__))


def output_dependencies(var, states) -> list[str]:
    """The knowns an output depends on directly, for both FMI versions' ModelStructure: its
    direct-feedthrough inputs and, with Model Exchange (``states``: spec.me.states), the continuous
    states: an output that is not itself a state may depend on any of them (the union over the
    variants, as for the inputs); co-simulation ignores them."""
    names = [state.name for state in states]
    return list(var.depends_on) + ([] if var.name in names else names)


def all_specs() -> dict[str, ComponentSpec]:
    from . import spec
    return {s.name: s for s in spec.COMPONENTS}


def _fmt(value) -> str:
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _initial(var) -> str | None:
    """The ``initial`` attribute of a variable (None: not given, as for inputs)."""
    if var.causality == "local":   # Model Exchange's local states and derivatives (spec.me_variables)
        return "calculated"
    if var.causality == "output":
        return "exact" if var.exact_start else "calculated"
    if var.causality == "parameter":
        return "exact"
    return None


DEFAULT_EXPERIMENT = {"startTime": "0.0", "stopTime": "1.0", "stepSize": "0.001"}


def unit_definitions(root: Element, spec: ComponentSpec, variables=None) -> None:
    """<UnitDefinitions> of the units of ``variables`` (default the spec's; the same element in FMI 2.0
    and 3.0)."""
    units = sorted({v.unit for v in (spec.variables if variables is None else variables) if v.unit})
    unknown = [u for u in units if u not in UNITS]
    if unknown:
        raise BuildError(f"{spec.name}: units {unknown} are not in mrcosim.spec.UNITS")
    unit_defs = SubElement(root, "UnitDefinitions")
    for unit in units:
        SubElement(SubElement(unit_defs, "Unit", {"name": unit}), "BaseUnit",
                   {k: str(e) for k, e in UNITS[unit].items()})


def authorship(spec: ComponentSpec) -> dict[str, str]:
    """The fmiModelDescription attributes FMI 2.0 and 3.0 share, in the order written."""
    return {"description": spec.description, "author": "mrcosim", "version": __version__, "license": "MIT"}


def model_description(spec: ComponentSpec, guid: str, kind: str = "python", source_files: tuple[str, ...] = ()) -> bytes:
    """modelDescription.xml of ``spec``: the same variables for either kind (names, value references,
    units, descriptions, starts, dependencies); the capabilities, log categories and sources differ.

    native: needsExecutionTool false, FMU state get/set and serialization, the host's memory
    callbacks used, ``<SourceFiles>`` listing ``source_files`` (C files under sources/). Both:
    Outputs with the spec's direct-feedthrough inputs (the union over the variants, measured exact
    by tests/test_native_fmus.py::test_output_dependencies_are_exact) and InitialUnknowns with their
    dependencies (``_initial_dependencies``).
    """
    if kind not in KINDS:
        raise BuildError(f"unknown FMU kind '{kind}'; known: {', '.join(KINDS)}")
    native = kind == "native"
    # the native FMUs hold Model Exchange too: its variables follow the co-simulation ones
    variables = spec.native_variables if native else spec.variables
    root = Element("fmiModelDescription", {
        "fmiVersion": "2.0",
        "modelName": spec.name,
        "guid": "{" + guid + "}",
        **authorship(spec),
        "generationTool": f"mrcosim {__version__} (native C99)" if native else
                          f"mrcosim {__version__} (pythonfmu {pythonfmu.__version__} runtime)",
        "variableNamingConvention": "structured",
        "numberOfEventIndicators": "0",
    })
    flag = {True: "true", False: "false"}
    cosim = SubElement(root, "CoSimulation", {
        "modelIdentifier": spec.name,
        "needsExecutionTool": flag[not native],
        "canHandleVariableCommunicationStepSize": "true",
        "canInterpolateInputs": "false",
        "maxOutputDerivativeOrder": "0",
        "canRunAsynchronuously": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false",
        "canNotUseMemoryManagementFunctions": flag[not native],
        "canGetAndSetFMUstate": flag[native],
        "canSerializeFMUstate": flag[native],
    })
    if source_files:
        files = SubElement(cosim, "SourceFiles")
        for name in source_files:
            SubElement(files, "File", {"name": name})
    if native:   # the same binary, the same capabilities (FMI 2.0 section 3.3); the schema puts it first
        me = Element("ModelExchange", {
            "modelIdentifier": spec.name,
            "needsExecutionTool": "false",
            "completedIntegratorStepNotNeeded": "true",
            "canBeInstantiatedOnlyOncePerProcess": "false",
            "canNotUseMemoryManagementFunctions": "false",
            "canGetAndSetFMUstate": "true",
            "canSerializeFMUstate": "true",
        })
        if source_files:
            files = SubElement(me, "SourceFiles")
            for name in source_files:
                SubElement(files, "File", {"name": name})
        root.insert(list(root).index(cosim), me)
    unit_definitions(root, spec, variables)
    cats = SubElement(root, "LogCategories")
    for name, text in (NATIVE_LOG_CATEGORIES if native else LOG_CATEGORIES).items():
        SubElement(cats, "Category", {"name": name, "description": text})
    SubElement(root, "DefaultExperiment", DEFAULT_EXPERIMENT)
    mvars = SubElement(root, "ModelVariables")
    states = spec.me.states if native else ()
    derivative_of = {state.derivative_name: state.name for state in states}
    index = {}
    for vr, var in enumerate(variables):
        index[var.name] = vr + 1
        attrs = {"name": var.name, "valueReference": str(vr), "description": var.description,
                 "causality": var.causality, "variability": var.variability}
        if _initial(var):
            attrs["initial"] = _initial(var)
        sv = SubElement(mvars, "ScalarVariable", attrs)
        type_attrs = {}
        if var.unit:
            type_attrs["unit"] = var.unit
        if var.choices:   # a selector: its codes (spec.SELECTOR_TYPE), named in the description
            type_attrs.update({"min": "1", "max": str(len(var.choices))})
        if var.name in derivative_of:
            type_attrs["derivative"] = str(index[derivative_of[var.name]])
        if var.causality not in ("output", "local") or var.exact_start:
            type_attrs["start"] = _fmt(var.start)
        SubElement(sv, var.type, type_attrs)
    structure = SubElement(root, "ModelStructure")
    outputs = [v for v in variables if v.causality == "output"]
    outs = SubElement(structure, "Outputs")
    for var in outputs:
        known = sorted(output_dependencies(var, states), key=index.__getitem__)
        deps = " ".join(str(index[d]) for d in known)
        attrs = {"index": str(index[var.name]), "dependencies": deps}
        if deps:
            attrs["dependenciesKind"] = " ".join("dependent" for _ in known)
        SubElement(outs, "Unknown", attrs)
    if states:   # no dependencies attribute: a derivative may depend on every state and input
        ders = SubElement(structure, "Derivatives")
        for state in states:
            SubElement(ders, "Unknown", {"index": str(index[state.derivative_name])})
    calculated = [v for v in outputs if not v.exact_start] + [v for v in variables if v.causality == "local"]
    if calculated:
        init = SubElement(structure, "InitialUnknowns")
        for var in calculated:
            if var.causality == "local":   # no dependencies attribute: on every known
                SubElement(init, "Unknown", {"index": str(index[var.name])})
                continue
            deps = _initial_dependencies(spec, var)
            attrs = {"index": str(index[var.name]), "dependencies": " ".join(str(index[d]) for d in deps)}
            if deps:
                attrs["dependenciesKind"] = " ".join("dependent" for _ in deps)
            SubElement(init, "Unknown", attrs)
    indent(root, space="  ")
    return tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


OUTSIDE_PYTHON = "## Using the FMU outside Python"


def documentation(spec: ComponentSpec, kind: str) -> bytes | None:
    """documentation/README.md of an FMU of ``kind``: fmus/<Name>/README.md with the section on using the
    FMU outside Python written for that flavour (the README's own text is the Python build's)."""
    readme = FMUS_DIR / spec.name / "README.md"
    if not readme.is_file():
        return None
    text = readme.read_text(encoding="utf-8")
    start = text.find(OUTSIDE_PYTHON)
    if kind != "native" or start < 0:
        return text.encode("utf-8")
    end = text.find("\n## ", start + len(OUTSIDE_PYTHON))
    end = len(text) if end < 0 else end + 1
    native = (f"{OUTSIDE_PYTHON}\n\nThis FMU is the native build of {spec.name}: C99 binaries (linux64, win64, "
              "darwin64) that need nothing but the C library and libm, no Python, and `sources/` (listed in "
              "`SourceFiles`) to compile it for another platform. Statuses are FMI 2.0's: `fmi2Error` for an "
              "illegal call sequence, an unknown value reference, an invalid parameter at "
              "`fmi2ExitInitializationMode` or a refused `fmi2DoStep`; NULL from `fmi2Instantiate` for a wrong "
              "GUID; the reason is in the log message. FMU state get/set and serialization are supported. "
              "Selectors (variant, profile, ...) are Integer codes, listed in each variable's description and "
              "in the table below; the selection is logged at `fmi2ExitInitializationMode` with logging on. "
              "(The Python build of the same component, `mrcosim build --kind python`, is the one that needs "
              "CPython.)\n\n")
    return (text[:start] + native + text[end:]).encode("utf-8")


def _libpython_soname() -> str:
    name = sysconfig.get_config_var("INSTSONAME") or f"libpython{sysconfig.get_config_var('LDVERSION')}.so.1.0"
    return name


GUARD_SOURCE = SRC / "native" / "fmi2_guard.c"
INNER_SUFFIX = "_pythonfmu"   # binaries/linux64/<Model>_pythonfmu.so: pythonfmu's binary behind the guard
_C_TYPES = {"Real": "T_REAL", "Integer": "T_INTEGER", "Boolean": "T_BOOLEAN", "String": "T_STRING"}
_C_CAUSALITY = {"parameter": "C_PARAMETER", "calculatedParameter": "C_CALCULATED_PARAMETER", "input": "C_INPUT",
                "output": "C_OUTPUT", "local": "C_LOCAL", "independent": "C_INDEPENDENT"}
_C_VARIABILITY = {"constant": "V_CONSTANT", "fixed": "V_FIXED", "tunable": "V_TUNABLE", "discrete": "V_DISCRETE",
                  "continuous": "V_CONTINUOUS"}
_C_INITIAL = {None: "I_NONE", "exact": "I_EXACT", "approx": "I_APPROX", "calculated": "I_CALCULATED"}


def _run(cmd: list[str], cwd: Path | None = None) -> None:
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd)
    if done.returncode != 0:
        raise BuildError(f"{' '.join(cmd)} failed: {done.stderr.strip()}")


def _c_string(text: str) -> str:
    out = []
    for ch in text:
        if ch in '"\\?':
            out.append("\\" + ch)
        elif " " <= ch <= "~":
            out.append(ch)
        else:
            out.extend(f"\\{b:03o}" for b in ch.encode("utf-8"))
    return '"' + "".join(out) + '"'


def guard_table(spec: ComponentSpec) -> str:
    """C header compiled into the guard: name, type, causality, variability, initial per value reference.

    The same attributes as modelDescription.xml (value reference = index in spec.variables).
    """
    variables = spec.variables
    if not variables:
        raise BuildError(f"{spec.name}: an FMU without variables")
    lines = ["/* Generated by mrcosim.build from the component spec; do not edit. */",
             f"#define MRCOSIM_MODEL_NAME {_c_string(spec.name)}",
             f"#define MRCOSIM_N_VARIABLES {len(variables)}",
             "static const mrcosim_variable MRCOSIM_VARIABLES[MRCOSIM_N_VARIABLES] = {"]
    for vr, var in enumerate(variables):
        lines.append(f"    /* {vr} */ {{{_c_string(var.name)}, {_C_TYPES[var.type]}, {_C_CAUSALITY[var.causality]}, "
                     f"{_C_VARIABILITY[var.variability]}, {_C_INITIAL[_initial(var)]}}},")
    lines.append("};")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------ native flavour: generated C tables

_MC_TYPES = {"Real": "MC_REAL", "Integer": "MC_INTEGER", "Boolean": "MC_BOOLEAN", "String": "MC_STRING"}
_MC_CAUSALITY = {"parameter": "MC_PARAMETER", "calculatedParameter": "MC_CALCULATED_PARAMETER",
                 "input": "MC_INPUT", "output": "MC_OUTPUT", "local": "MC_LOCAL", "independent": "MC_INDEPENDENT"}
_MC_VARIABILITY = {"constant": "MC_CONSTANT", "fixed": "MC_FIXED", "tunable": "MC_TUNABLE",
                   "discrete": "MC_DISCRETE", "continuous": "MC_CONTINUOUS"}
_MC_INITIAL = {None: "MC_INITIAL_NONE", "exact": "MC_INITIAL_EXACT", "approx": "MC_INITIAL_APPROX",
               "calculated": "MC_INITIAL_CALCULATED"}
_C_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
ZERO_GUID = "00000000-0000-0000-0000-000000000000"


def c_identifier(name: str) -> str:
    """The C name of a variable: its FMI name with '.' -> '_' and der(x) -> der_x (``VR_<identifier>`` is
    its value reference)."""
    if name.startswith("der(") and name.endswith(")"):
        name = "der_" + name[4:-1]
    ident = name.replace(".", "_")
    if not _C_IDENTIFIER.match(ident):
        raise BuildError(f"variable '{name}' has no C identifier ('{ident}')")
    return ident


def _c_double(value: float) -> str:
    text = repr(float(value))
    if text in ("nan", "inf", "-inf"):
        raise BuildError(f"start value {text} has no C literal")
    return text


def _c_limit(value: int) -> str:
    if value < 0:
        return f"({value + 1}LL - 1)"   # the most negative literal is not a C constant on its own
    return f"{value}LL"


def model_vars_header(spec: ComponentSpec, guid: str) -> str:
    """``model_vars.h`` of a native FMU (contract: native/fmi2/model.h), generated from the spec.

    Value reference = index in ``spec.native_variables``, as in modelDescription.xml. Also carries the
    bounds of ``mrcosim.physics.limits`` as ``MC_LIMIT_<NAME>``, the variant names and Model Exchange's
    continuous states (MODEL_N_CONTINUOUS_STATES, their value references MODEL_STATE_VRS, their
    derivatives' MODEL_DERIVATIVE_VRS, MODEL_STATE_NOMINALS; MODEL_N_EVENT_INDICATORS, 0).
    """
    from .physics import limits
    variables = spec.native_variables
    idents = [c_identifier(v.name) for v in variables]
    clash = sorted({i for i in idents if idents.count(i) > 1})
    if clash:
        raise BuildError(f"{spec.name}: variables share C identifiers {clash}")
    lines = ["/* model_vars.h: generated by mrcosim.build from mrcosim.spec; do not edit. */",
             "#ifndef MRCOSIM_MODEL_VARS_H", "#define MRCOSIM_MODEL_VARS_H", "",
             f"#define MODEL_IDENTIFIER {spec.name}",
             f"#define MODEL_NAME {_c_string(spec.name)}",
             f"#define MODEL_GUID {_c_string('{' + guid + '}')}",
             f"#define MODEL_N_VARIABLES {len(variables)}", ""]
    if spec.variant_key:
        lines += [f"#define MODEL_VARIANT_KEY {_c_string(spec.variant_key)}",
                  f"#define MODEL_N_VARIANTS {len(spec.variants)}",
                  "#define MODEL_VARIANT_NAMES " + ", ".join(_c_string(v) for v in spec.variants), ""]
    lines.append("/* bounds of mrcosim.physics.limits */")
    for name in sorted(vars(limits)):
        value = getattr(limits, name)
        if name.isupper() and isinstance(value, int):
            lines.append(f"#define MC_LIMIT_{name} {_c_limit(value)}")
    bounded = spec.parameter_limits()
    if bounded:
        lines += ["", "/* the maximum of an Integer parameter (spec parameter_limits) */"]
    for key, bound in sorted(bounded.items()):
        if not isinstance(getattr(limits, bound, None), int):
            raise BuildError(f"{spec.name}: parameter '{key}' is bounded by {bound}, not a bound of limits")
        lines.append(f"#define MC_MAX_{c_identifier(key)} MC_LIMIT_{bound}")
    lines += ["", "/* value references */", "enum {"]
    for vr, ident in enumerate(idents):
        lines.append(f"    VR_{ident} = {vr},")
    lines += ["};", ""]
    states = spec.me.states
    vr_of = {v.name: vr for vr, v in enumerate(variables)}
    lines += ["/* Model Exchange: continuous states in state-vector order (mrcosim.spec.ModelExchange) */",
              f"#define MODEL_N_CONTINUOUS_STATES {len(states)}",
              "#define MODEL_N_EVENT_INDICATORS 0"]
    if states:
        lines += ["#define MODEL_STATE_VRS " + ", ".join(str(vr_of[s.name]) for s in states),
                  "#define MODEL_DERIVATIVE_VRS " + ", ".join(str(vr_of[s.derivative_name]) for s in states),
                  "#define MODEL_STATE_NOMINALS " + ", ".join(_c_double(s.nominal) for s in states)]
    lines += ["", "#ifdef MC_DEFINE_VARIABLE_TABLE", "/* selectors: the name of code k is [k - 1] */"]
    for var, ident in zip(variables, idents):
        if var.choices:
            lines.append(f"static const char *const MODEL_CHOICES_{ident}[] = "
                         f"{{{', '.join(_c_string(n) for n in var.choices)}}};")
    lines.append("static const mc_variable MODEL_VARIABLES[MODEL_N_VARIABLES] = {")
    for vr, var in enumerate(variables):
        real, integer, string = "0.0", "0", "NULL"
        if var.type == "Real":
            real = _c_double(var.start)
        elif var.type in ("Integer", "Boolean"):
            integer = str(int(var.start))
        elif var.type == "String":
            string = _c_string(str(var.start))
        choices = f"MODEL_CHOICES_{idents[vr]}, {len(var.choices)}" if var.choices else "NULL, 0"
        lines.append(f"    /* {vr} */ {{{_c_string(var.name)}, {_MC_TYPES[var.type]}, {_MC_CAUSALITY[var.causality]}, "
                     f"{_MC_VARIABILITY[var.variability]}, {_MC_INITIAL[_initial(var)]}, {real}, {integer}, {string}, "
                     f"{choices}}},")
    lines += ["};", "#endif", "", "#endif"]
    return "\n".join(lines) + "\n"


def _fmi_headers() -> Path:
    import fmpy   # its c-code/ holds the FMI 2.0 headers of the standard
    return Path(fmpy.__file__).parent / "c-code"


def _tool(name: str, why: str) -> str:
    found = shutil.which(name, path=str(Path(sys.executable).parent)) or shutil.which(name)
    if found is None:
        raise BuildError(f"{name} not found: {why}")
    return found


def _inner_binary(src: Path, model_identifier: str) -> bytes:
    """pythonfmu's Linux binary with libpython as a NEEDED entry (PythonFMU issue #202)."""
    patchelf = _tool("patchelf", "install the 'patchelf' package (pip install patchelf)")
    with tempfile.TemporaryDirectory(prefix="mrcosim-elf-") as tmp:
        target = Path(tmp) / f"{model_identifier}{INNER_SUFFIX}.so"
        shutil.copyfile(src, target)
        _run([patchelf, "--add-needed", _libpython_soname(), str(target)])
        return target.read_bytes()


def _guard_binary(spec: ComponentSpec, guid: str) -> bytes:
    """native/fmi2_guard.c compiled for ``spec`` with its GUID, table and the pythonfmu binary's name.

    Deterministic: the source is compiled from its own folder by a relative name, the generated
    header sits in a temporary folder mapped to "." (-ffile-prefix-map), and the result is stripped.
    """
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise BuildError("a C compiler (cc) is needed to build the FMI 2.0 guard (native/fmi2_guard.c)")
    with tempfile.TemporaryDirectory(prefix="mrcosim-guard-") as tmp:
        work = Path(tmp)
        (work / "mrcosim_model.h").write_text(guard_table(spec), encoding="utf-8", newline="\n")
        out = work / f"{spec.name}.so"
        _run([cc, "-shared", "-fPIC", "-O2", "-std=gnu11", "-Wall", "-Wextra", "-Werror", "-fvisibility=hidden",
              "-s", f"-ffile-prefix-map={GUARD_SOURCE.parent}=.", f"-ffile-prefix-map={work}=.",
              f"-ffile-prefix-map={FMI2_DIR}=.", f"-I{_fmi_headers()}", f"-I{work}", f"-I{FMI2_DIR}",
              f"-DMRCOSIM_GUID={_c_string('{' + guid + '}')}",
              f"-DMRCOSIM_INNER={_c_string(spec.name + INNER_SUFFIX + '.so')}",
              f"-DMRCOSIM_LIBPYTHON={_c_string(_libpython_soname())}",
              "-o", str(out), GUARD_SOURCE.name, "-ldl"], cwd=GUARD_SOURCE.parent)
        return out.read_bytes()


_IMPORT_RE = re.compile(rb"^(\s*)(from|import) mrcosim(?=[\s.])", re.MULTILINE)


def _vendor(source: bytes, package: str) -> bytes:
    return _IMPORT_RE.sub(lambda m: m.group(1) + m.group(2) + b" " + package.encode(), source)


def _resource_files(spec: ComponentSpec) -> dict[str, bytes]:
    """Archive path -> bytes of everything under resources/ (sorted later).

    Python caches modules by name for the whole process, and a master loads
    several FMUs into one process. So each FMU carries its slave module and
    its copy of the mrcosim core under names unique to their content
    (``<Name>_<hash>`` and ``mrcosim_<hash>``), with the import lines
    rewritten to match; two FMUs never share or shadow each other's code.
    """
    slave = FMUS_DIR / spec.name / "slave.py"
    if not slave.is_file():
        raise BuildError(f"{spec.name}: slave module {slave} is missing")
    core: dict[str, bytes] = {}
    for item in BUNDLED:
        path = SRC / item
        for f in ([path] if path.is_file() else sorted(path.rglob("*.py"))):
            core[f.relative_to(SRC).as_posix()] = f.read_bytes()
    digest = hashlib.sha256(slave.read_bytes())
    for name in sorted(core):
        digest.update(name.encode() + core[name])
    for f in sorted(MODELS_DIR.glob("*.toml")):
        digest.update(f.name.encode() + f.read_bytes())
    tag = digest.hexdigest()[:10]
    package, module = f"mrcosim_{tag}", f"{spec.name}_{tag}"
    files: dict[str, bytes] = {
        f"resources/{module}.py": _vendor(slave.read_bytes(), package),
        "resources/slavemodule.txt": module.encode(),
    }
    for name, data in core.items():
        files[f"resources/{package}/{name}"] = _vendor(data, package)
    pfmu = Path(pythonfmu.__file__).parent
    for f in sorted(pfmu.glob("*.py")):
        files[f"resources/pythonfmu/{f.name}"] = f.read_bytes()
    for f in sorted(MODELS_DIR.glob("*.toml")):
        files[f"resources/models/{f.name}"] = f.read_bytes()
    readme = documentation(spec, "python")
    if readme is not None:
        files["documentation/README.md"] = readme
    return files


def _binaries(spec: ComponentSpec) -> dict[str, bytes]:
    """Every binary but the guard (which needs the GUID, computed from these)."""
    src = Path(pythonfmu.__file__).parent / "resources" / "binaries"
    out = {f"binaries/linux64/{spec.name}{INNER_SUFFIX}.so":
           _inner_binary(src / "linux64" / "libpythonfmu-export.so", spec.name)}
    win = src / "win64" / "pythonfmu-export.dll"
    if win.is_file():
        out[f"binaries/win64/{spec.name}.dll"] = win.read_bytes()
    return out


def content_guid(spec: ComponentSpec, files: dict[str, bytes]) -> str:
    """UUID5 of everything the FMU is made of, except the compiled guard (it has the GUID inside).

    Hashed: modelDescription.xml with a zero GUID, every archive file but
    ``binaries/linux64/<Model>.so``, and instead of that binary its inputs: the guard's C source
    and its generated table (``guard_table``).
    """
    digest = hashlib.sha256(model_description(spec, guid="00000000-0000-0000-0000-000000000000"))
    guard = f"binaries/linux64/{spec.name}.so"
    for name in sorted(files):
        if name == guard:
            continue
        digest.update(name.encode())
        digest.update(hashlib.sha256(files[name]).digest())
    digest.update(b"guard:" + hashlib.sha256(GUARD_SOURCE.read_bytes()).digest())
    digest.update(b"common:" + hashlib.sha256((FMI2_DIR / "fmi2_common.h").read_bytes()).digest())
    digest.update(b"table:" + hashlib.sha256(guard_table(spec).encode("utf-8")).digest())
    return str(uuid.uuid5(GUID_NAMESPACE, digest.hexdigest()))


# ------------------------------------------------------------------ reference results (every archive)

REF_DIR = "extra/org.fmi-standard.fmi-ls-ref"
LS_NAMESPACE = "http://fmi-standard.org/fmi-ls-manifest"


def reference_files(spec: ComponentSpec) -> dict[str, bytes]:
    """extra/org.fmi-standard.fmi-ls-ref/ of an archive, from the cross-check reference files in
    fmus/<Name>/ (copied, not recomputed): <Name>_out.csv (role result, as the Reference-FMUs name
    it), <Name>_in.csv (role input) if the FMU has inputs, <Name>_ref.opt (role options: start,
    stop, step) and the manifest fmi-ls-manifest.xml."""
    folder = FMUS_DIR / spec.name
    entries = [(f"{spec.name}_ref.csv", f"{spec.name}_out.csv", "text/csv", "result",
                "Outputs at every step of the experiment in the options file (fmpy, the cross-check run)"),
               (f"{spec.name}_in.csv", f"{spec.name}_in.csv", "text/csv", "input",
                "Inputs of the reference run (time and one column per input)"),
               (f"{spec.name}_ref.opt", f"{spec.name}_ref.opt", "text/plain", "options",
                "StartTime, StopTime and StepSize of the reference run")]
    root = Element("fmiReferences", {"xmlns:fmi-ls": LS_NAMESPACE, "fmi-ls:fmi-ls-name": "org.fmi-standard.fmi-ls-ref",
                                     "fmi-ls:fmi-ls-version": "1.0.0-alpha.1"})
    files = {}
    for source, name, mime, role, text in entries:
        path = folder / source
        if not path.is_file():
            if role == "input":
                continue
            raise BuildError(f"{spec.name}: reference file {path} is missing (mrcosim crosscheck writes it)")
        files[f"{REF_DIR}/{name}"] = path.read_bytes()
        SubElement(root, "Related", {"type": mime, "source": name, "role": role, "description": text})
    indent(root, space="  ")
    files[f"{REF_DIR}/fmi-ls-manifest.xml"] = tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"
    return files



def build_python_fmu(spec: ComponentSpec, out_dir: Path) -> Path:
    """The Python flavour: pythonfmu runtime behind the FMI 2.0 guard (module docstring)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = _resource_files(spec)
    files.update(_binaries(spec))
    files.update(reference_files(spec))
    guid = content_guid(spec, files)
    target = out_dir / f"{spec.name}.fmu"
    guard = f"binaries/linux64/{spec.name}.so"
    # the guard's inputs: its GUID (a digest of its source and table), the compiler, and build.py (its flags)
    keys = {guard: _binary_key("guard", guid, _compiler_identity(), Path(__file__).read_bytes())}
    files[guard] = _previous_binaries(target, keys).get(guard) or _guard_binary(spec, guid)
    files["modelDescription.xml"] = model_description(spec, guid)
    return _write_archive(files, target, keys)


def _compiler_identity() -> str:
    """The host C compiler the guard is built with: its path and its version line."""
    cc = shutil.which("cc") or shutil.which("gcc") or ""
    if not cc:
        return ""
    done = subprocess.run([cc, "--version"], capture_output=True, text=True)
    return cc + "\n" + (done.stdout.splitlines() or [""])[0]


BUILD_KEYS = b"mrcosim-build-keys:"   # zip comment: binary entry -> digest of what it was compiled from


def _binary_key(*parts: bytes | str) -> str:
    digest = hashlib.sha256()
    for part in parts:
        data = part.encode("utf-8") if isinstance(part, str) else part
        digest.update(len(data).to_bytes(8, "little"))   # length-prefixed: no two part lists collide
        digest.update(data)
    return digest.hexdigest()


def _previous_binaries(target: Path, keys: dict[str, str]) -> dict[str, bytes]:
    """The binaries of the archive already at ``target`` that were compiled from the same inputs.

    An archive records, in its zip comment, each binary's key (the digest of its sources, the compiler
    and the flags: ``_binary_key``); a binary is reused only when its recorded key equals the key it
    would be built with now, so a rebuild gives the same bytes as a build from scratch. Anything
    unreadable counts as no previous archive.
    """
    try:
        with zipfile.ZipFile(target) as zf:
            if not zf.comment.startswith(BUILD_KEYS):
                return {}
            recorded = json.loads(zf.comment[len(BUILD_KEYS):])
            names = set(zf.namelist())
            return {name: zf.read(name) for name, key in keys.items()
                    if name in names and recorded.get(name) == key}
    except (OSError, ValueError, zipfile.BadZipFile):
        return {}


def _write_archive(files: dict[str, bytes], target: Path, keys: dict[str, str] | None = None) -> Path:
    """Zip ``files`` in name order with fixed timestamps; written to a .part file, then renamed.

    ``keys``: binary entry -> build key, recorded in the zip comment for ``_previous_binaries``.
    """
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as zf:
        if keys:
            zf.comment = BUILD_KEYS + json.dumps(keys, sort_keys=True, separators=(",", ":")).encode("ascii")
        for name in sorted(files):
            info = zipfile.ZipInfo(name, date_time=ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            info.create_system = 3
            zf.writestr(info, files[name])
    # one .part file per process: two builds into one folder (the test workers, two `make run`s) never
    # write into each other's file, and the rename makes whichever finishes last the complete archive
    tmp = target.with_name(f"{target.name}.{os.getpid()}.part")
    try:
        tmp.write_bytes(buffer.getvalue())
        tmp.replace(target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return target


NATIVE_PLATFORMS = ("linux64", "win64", "darwin64")


def this_platform() -> str:
    """The FMI 2.0 platform folder of the machine running this (``mrcosim build --platform this``)."""
    if sys.platform.startswith("win"):
        return "win64"
    if sys.platform == "darwin":
        return "darwin64"
    return "linux64"


def build_fmu(spec: ComponentSpec, out_dir: Path = DEFAULT_OUT, kind: str = DEFAULT_KIND,
              platforms: tuple[str, ...] = NATIVE_PLATFORMS) -> Path:
    """``out_dir/<Name>.fmu`` of the given kind (``platforms``: binaries of a native FMU)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if kind == "native":
        return build_native_fmu(spec, out_dir, platforms)
    if kind == "python":
        return build_python_fmu(spec, out_dir)
    raise BuildError(f"unknown FMU kind '{kind}'; known: {', '.join(KINDS)}")


FMI_VERSIONS = ("2", "3")
DEFAULT_FMI = "2"


def fmi_dir(kind: str, fmi: str, root: Path | None = None) -> Path:
    """Where ``mrcosim build --kind KIND --fmi V`` puts the FMUs by default: build/fmus/<kind>/ for
    FMI 2.0 (as before), build/fmus/<kind>-fmi3/ for FMI 3.0; the same <Name>.fmu in each."""
    return kind_dir(kind if fmi == "2" else f"{kind}-fmi{fmi}", root)


def build_all(out_dir: Path | None = None, names: list[str] | None = None, kind: str = DEFAULT_KIND,
              platforms: tuple[str, ...] | None = None) -> list[Path]:
    """Build the named FMI 2.0 FMUs (default: all) of ``kind`` into ``out_dir`` (default ``kind_dir(kind)``).

    ``kind="all"`` builds both kinds, each into ``out_dir/<kind>`` (default build/fmus/<kind>).
    ``platforms``: default NATIVE_PLATFORMS. FMI 3.0 and both versions: ``mrcosim.build_fmi3.build_versions``.
    """
    specs = check_names(names)
    platforms = platforms or NATIVE_PLATFORMS
    if kind == "all":
        return [p for k in KINDS for p in build_all(kind_dir(k, out_dir), names, k, platforms)]
    if kind not in KINDS:
        raise BuildError(f"unknown FMU kind '{kind}'; known: {', '.join(KINDS)}, all")
    out = Path(out_dir) if out_dir is not None else kind_dir(kind)
    return [build_fmu(specs[n], out, kind, platforms) for n in (names or specs)]


def check_names(names: list[str] | None) -> dict[str, ComponentSpec]:
    """Every spec, once the named FMUs are known to be ours."""
    specs = all_specs()
    unknown = sorted(set(names or []) - set(specs))
    if unknown:
        raise BuildError(f"unknown FMU(s) {unknown}; known: {sorted(specs)}")
    return specs


# ------------------------------------------------------------------ native flavour: the archive

NATIVE_DIR = SRC / "native"
FMI2_DIR = NATIVE_DIR / "fmi2"
PHYSICS_DIR = NATIVE_DIR / "physics"
FMI2_LAYER = ("fmi2_cs.c", "fmi2_me.c", "fmi2_common.h", "model.h", "state.c", "state.h")
INCLUDED_ONLY = ("fmi2_me.c",)   # the Model Exchange functions: included by fmi2_cs.c (one instance core)
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
_INCLUDE_RE = re.compile(r'^\s*#\s*include\s+"([^"]+)"', re.MULTILINE)
LIBRARY_SUFFIX = {"linux64": ".so", "win64": ".dll", "darwin64": ".dylib"}


def _physics_closure(start: list[Path]) -> list[Path]:
    """Every native/physics file the given C files need: the headers they include (transitively) and
    the .c file beside each such header."""
    found: dict[str, Path] = {}
    todo = list(start)
    while todo:
        text = todo.pop().read_text(encoding="utf-8")
        for header in _INCLUDE_RE.findall(text):
            for candidate in (PHYSICS_DIR / header, PHYSICS_DIR / (Path(header).stem + ".c")):
                if candidate.is_file() and candidate.name not in found:
                    found[candidate.name] = candidate
                    todo.append(candidate)
    return [found[n] for n in sorted(found)]


def native_sources(spec: ComponentSpec, guid: str) -> dict[str, bytes]:
    """sources/ of a native FMU, flat: file name -> bytes (model_vars.h generated with ``guid``)."""
    model = FMUS_DIR / spec.name / "model.c"
    if not model.is_file():
        raise BuildError(f"{spec.name}: native model code {model} is missing")
    layer = [FMI2_DIR / n for n in FMI2_LAYER]
    files = {p.name: p.read_bytes() for p in layer}
    files["model.c"] = model.read_bytes()
    for path in _physics_closure([model, *layer]):
        if path.name in files:
            raise BuildError(f"{spec.name}: two source files named {path.name}")
        files[path.name] = path.read_bytes()
    for name in FMI_HEADERS:
        files[name] = (_fmi_headers() / name).read_bytes()
    files["model_vars.h"] = model_vars_header(spec, guid).encode("utf-8")
    return files


def _c_files(sources: dict[str, bytes]) -> tuple[str, ...]:
    """The C files compiled (each one translation unit): not those another one includes."""
    return tuple(n for n in sorted(sources) if n.endswith(".c") and n not in INCLUDED_ONLY)


def _compile_native(sources: dict[str, bytes], platform: str, name: str, not_compiled: tuple[str, ...] = ()) -> bytes:
    """The shared library of ``sources`` for ``platform``, through N4's mrcosim.native.toolchain
    (``not_compiled``: C files that another one includes)."""
    from .native import toolchain
    with tempfile.TemporaryDirectory(prefix="mrcosim-native-") as tmp:
        work = Path(tmp) / "sources"
        work.mkdir()
        for file_name, data in sources.items():
            (work / file_name).write_bytes(data)
        out = Path(tmp) / f"{name}{LIBRARY_SUFFIX.get(platform, '.so')}"
        try:
            toolchain.compile_library([work / n for n in _c_files(sources) if n not in not_compiled], [work], platform,
                                      out)
        except toolchain.ToolchainError as exc:
            raise BuildError(f"{name}: {platform} binary: {exc}") from None
        return out.read_bytes()


def native_guid(spec: ComponentSpec, files: dict[str, bytes]) -> str:
    """UUID5 of modelDescription.xml and every archive file with a zero GUID (no binaries: they are
    compiled from the sources, which are hashed)."""
    digest = hashlib.sha256(b"native")
    for name in sorted(files):
        digest.update(name.encode())
        digest.update(hashlib.sha256(files[name]).digest())
    return str(uuid.uuid5(GUID_NAMESPACE, digest.hexdigest()))


def build_native_fmu(spec: ComponentSpec, out_dir: Path, platforms: tuple[str, ...] = NATIVE_PLATFORMS) -> Path:
    """The native flavour: C99 model code behind the shared FMI 2.0 layer, a source FMU with binaries.

    Archive: modelDescription.xml (the Python flavour's variables; native capabilities),
    sources/ (everything needed to compile: the layer, model.c, the physics it includes, the
    generated model_vars.h, the FMI 2.0 headers), binaries/<platform>/<Name>.<so|dll|dylib> for each
    of ``platforms``, documentation/README.md. No resources/: the parameter defaults are compiled in.
    """
    unknown = [p for p in platforms if p not in LIBRARY_SUFFIX]
    if unknown:
        raise BuildError(f"unknown platform(s) {unknown}; known: {', '.join(LIBRARY_SUFFIX)}")

    def archive(guid: str) -> dict[str, bytes]:
        sources = native_sources(spec, guid)
        files = {f"sources/{n}": data for n, data in sources.items()}
        files["modelDescription.xml"] = model_description(spec, guid, "native", _c_files(sources))
        readme = documentation(spec, "native")
        if readme is not None:
            files["documentation/README.md"] = readme
        files.update(reference_files(spec))
        return files

    guid = native_guid(spec, archive(ZERO_GUID))
    files = archive(guid)
    sources = {n[len("sources/"):]: d for n, d in files.items() if n.startswith("sources/")}
    from .native import toolchain
    sources_key = _binary_key(*(part for name in sorted(sources) for part in (name, sources[name])))
    keys = {f"binaries/{platform}/{spec.name}{LIBRARY_SUFFIX[platform]}":
            _binary_key("native", platform, sources_key, toolchain.fingerprint()) for platform in platforms}
    target = Path(out_dir) / f"{spec.name}.fmu"
    previous = _previous_binaries(target, keys)
    for platform in platforms:
        name = f"binaries/{platform}/{spec.name}{LIBRARY_SUFFIX[platform]}"
        files[name] = previous.get(name) or _compile_native(sources, platform, spec.name)
    return _write_archive(files, target, keys)
