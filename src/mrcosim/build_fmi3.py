"""FMI 3.0 archives of the native FMUs (co-simulation and Model Exchange in each), and the reference
results every native archive ships.

The FMI 3.0 archive holds the same model code and physics as the FMI 2.0 one (``mrcosim.build``)
behind ``native/fmi3/fmi3_cs.c`` and ``fmi3_me.c``, a thin translator over the FMI 2.0 layer (their
file comments):

- modelDescription.xml (fmiVersion 3.0) from the same spec: the variables, value references,
  units, starts, causalities and dependencies of the FMI 2.0 description (``spec.native_variables``:
  the co-simulation ones, then Model Exchange's sample period, local states and derivatives), each
  variable typed by ``FMI3_TYPES`` (the one table from a spec type to an FMI 3.0 element), plus the
  independent variable ``time`` that FMI 3.0 requires (value reference ``len(spec.native_variables)``);
  ModelStructure dependencies are value references (FMI 3.0), not indices (FMI 2.0);
- Model Exchange from ``spec.me``: a ``<ModelExchange>`` element with the FMI 2.0 one's capabilities,
  a ``derivative`` attribute on each ``der(x)`` naming x's value reference, one
  ``<ContinuousStateDerivative>`` per state in state-vector order, the locals among the
  ``<InitialUnknown>`` (as FMI 2.0's InitialUnknowns), no ``<EventIndicator>`` (every event of these
  models is a time event);
- sources/ (the FMI 2.0 sources plus fmi3_cs.c, fmi3_me.c and the FMI 3.0 headers) with
  sources/buildDescription.xml naming what to compile (fmi3_cs.c includes fmi2_cs.c, which includes
  fmi2_me.c, and fmi3_me.c: one translation unit, so none of those three is compiled on its own);
- binaries/<tuple>/ for the FMI 3.0 platform tuples x86_64-linux, x86_64-windows, x86_64-darwin
  and aarch64-darwin (one slice each; FMI 2.0's darwin64 is one fat dylib);
- extra/org.fmi-standard.fmi-ls-ref/: the reference results (``build.reference_files``), as in
  the FMI 2.0 archives.

The instantiation token is a UUID5 of the archive with a zero token, as ``build.native_guid``.
"""
from __future__ import annotations

from pathlib import Path
from xml.etree.ElementTree import Element, SubElement, indent, tostring

from . import __version__
from . import build
from .spec import ComponentSpec

FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
"""Spec (FMI 2.0) type -> FMI 3.0 variable element; native/fmi3/fmi3_cs.c maps the same types."""

FMI3_DIR = build.NATIVE_DIR / "fmi3"
FMI3_LAYER = ("fmi3_cs.c", "fmi3_me.c", "fmi3_api.h")
FMI3_HEADERS = ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")
# FMI 3.0 platform tuple -> mrcosim.native.toolchain platform
FMI3_PLATFORMS = {"x86_64-linux": "linux64", "x86_64-windows": "win64", "x86_64-darwin": "x86_64-darwin",
                  "aarch64-darwin": "aarch64-darwin"}
# the FMI 2.0 platform names `mrcosim build --platform` takes, and the FMI 3.0 tuples each stands for
FMI2_NAMES = {"linux64": ("x86_64-linux",), "win64": ("x86_64-windows",), "darwin64": ("x86_64-darwin", "aarch64-darwin")}
SUFFIX = {"x86_64-linux": ".so", "x86_64-windows": ".dll", "x86_64-darwin": ".dylib", "aarch64-darwin": ".dylib"}
NOT_COMPILED = ("fmi2_cs.c", "fmi3_me.c")   # included by fmi3_cs.c (fmi2_me.c: by fmi2_cs.c, build.INCLUDED_ONLY)

def _start(var) -> str:
    if var.type == "Boolean":
        return "true" if var.start else "false"
    return build._fmt(var.start)


def model_description(spec: ComponentSpec, token: str) -> bytes:
    """modelDescription.xml (FMI 3.0, co-simulation and Model Exchange) of a native FMU; see the module
    docstring."""
    variables = spec.native_variables
    time_vr = len(variables)
    root = Element("fmiModelDescription", {
        "fmiVersion": "3.0",
        "modelName": spec.name,
        "instantiationToken": "{" + token + "}",
        **build.authorship(spec),
        "generationTool": f"mrcosim {__version__} (native C99, FMI 3.0 over the FMI 2.0 layer)",
        "variableNamingConvention": "structured",
    })
    # the capabilities of FMI 2.0's <ModelExchange> (build.model_description), in FMI 3.0's words
    SubElement(root, "ModelExchange", {
        "modelIdentifier": spec.name,
        "needsCompletedIntegratorStep": "false",
        "canGetAndSetFMUState": "true",
        "canSerializeFMUState": "true",
    })
    SubElement(root, "CoSimulation", {
        "modelIdentifier": spec.name,
        "canHandleVariableCommunicationStepSize": "true",
        "canGetAndSetFMUState": "true",
        "canSerializeFMUState": "true",
        "hasEventMode": "false",
    })
    build.unit_definitions(root, spec, variables)
    cats = SubElement(root, "LogCategories")
    for name, text in build.NATIVE_LOG_CATEGORIES.items():
        SubElement(cats, "Category", {"name": name, "description": text})
    SubElement(root, "DefaultExperiment", build.DEFAULT_EXPERIMENT)
    mvars = SubElement(root, "ModelVariables")
    SubElement(mvars, "Float64", {"name": "time", "valueReference": str(time_vr), "causality": "independent",
                                  "variability": "continuous", "description": "Simulation time (s)"})
    vr_of = {v.name: vr for vr, v in enumerate(variables)}
    derivative_of = {state.derivative_name: state.name for state in spec.me.states}
    for vr, var in enumerate(variables):
        element = FMI3_TYPES.get(var.type)
        if element is None:
            raise build.BuildError(f"{spec.name}: variable '{var.name}' of type {var.type} has no FMI 3.0 type "
                                   f"(mrcosim.build_fmi3.FMI3_TYPES)")
        attrs = {"name": var.name, "valueReference": str(vr), "description": var.description,
                 "causality": var.causality, "variability": var.variability}
        if build._initial(var):
            attrs["initial"] = build._initial(var)
        has_start = var.causality not in ("output", "local") or var.exact_start
        if var.unit and element == "Float64":
            attrs["unit"] = var.unit
        if var.choices:   # a selector: its codes, as in FMI 2.0 (build.model_description)
            attrs.update({"min": "1", "max": str(len(var.choices))})
        if var.name in derivative_of:
            attrs["derivative"] = str(vr_of[derivative_of[var.name]])
        if has_start and element != "String":
            attrs["start"] = _start(var)
        node = SubElement(mvars, element, attrs)
        if has_start and element == "String":
            SubElement(node, "Start", {"value": str(var.start)})
    structure = SubElement(root, "ModelStructure")
    outputs = [v for v in variables if v.causality == "output"]

    def unknown(tag: str, var, deps) -> None:
        """deps None: no dependencies attribute (the unknown may depend on every known)."""
        attrs = {"valueReference": str(vr_of[var.name])}
        if deps is not None:
            attrs["dependencies"] = " ".join(str(vr_of[d]) for d in deps)
        if deps:
            attrs["dependenciesKind"] = " ".join("dependent" for _ in deps)
        SubElement(structure, tag, attrs)

    by_name = {v.name: v for v in variables}
    for var in outputs:
        unknown("Output", var, sorted(build.output_dependencies(var, spec.me.states), key=vr_of.__getitem__))
    for state in spec.me.states:   # in state-vector order (MODEL_STATE_VRS)
        unknown("ContinuousStateDerivative", by_name[state.derivative_name], None)
    for var in outputs:
        if not var.exact_start:
            unknown("InitialUnknown", var, build._initial_dependencies(spec, var))
    for var in variables:   # the local states and derivatives, as FMI 2.0's InitialUnknowns
        if var.causality == "local":
            unknown("InitialUnknown", var, None)
    indent(root, space="  ")
    return tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


def build_description(spec: ComponentSpec, c_files: tuple[str, ...]) -> bytes:
    """sources/buildDescription.xml: the C files to compile (FMI 3.0 section 2.4.8)."""
    root = Element("fmiBuildDescription", {"fmiVersion": "3.0"})
    config = SubElement(root, "BuildConfiguration", {"modelIdentifier": spec.name})
    files = SubElement(config, "SourceFileSet", {"language": "C99"})
    for name in c_files:
        SubElement(files, "SourceFile", {"name": name})
    indent(root, space="  ")
    return tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


def native_sources(spec: ComponentSpec, token: str) -> dict[str, bytes]:
    """sources/ of the FMI 3.0 archive: the FMI 2.0 sources, fmi3_cs.c, fmi3_me.c, the FMI 3.0 headers and
    buildDescription.xml."""
    files = build.native_sources(spec, token)
    for name in FMI3_LAYER:
        files[name] = (FMI3_DIR / name).read_bytes()
    for name in FMI3_HEADERS:
        files[name] = (build._fmi_headers() / name).read_bytes()
    files["buildDescription.xml"] = build_description(spec, c_files(files))
    return files


def c_files(sources: dict[str, bytes]) -> tuple[str, ...]:
    return tuple(n for n in build._c_files(sources) if n not in NOT_COMPILED)


def build_native_fmu(spec: ComponentSpec, out_dir: Path, platforms: tuple[str, ...] = tuple(FMI3_PLATFORMS)) -> Path:
    """``out_dir/<Name>.fmu``: the FMI 3.0 archive, co-simulation and Model Exchange (module docstring)."""
    unknown = [p for p in platforms if p not in FMI3_PLATFORMS]
    if unknown:
        raise build.BuildError(f"unknown FMI 3.0 platform(s) {unknown}; known: {', '.join(FMI3_PLATFORMS)}")

    def archive(token: str) -> dict[str, bytes]:
        files = {f"sources/{n}": data for n, data in native_sources(spec, token).items()}
        files["modelDescription.xml"] = model_description(spec, token)
        readme = build.FMUS_DIR / spec.name / "README.md"
        if readme.is_file():
            files["documentation/README.md"] = readme.read_bytes()
        files.update(build.reference_files(spec))
        return files

    token = build.native_guid(spec, archive(build.ZERO_GUID))
    files = archive(token)
    sources = {n[len("sources/"):]: d for n, d in files.items() if n.startswith("sources/")}
    for platform in platforms:
        files[f"binaries/{platform}/{spec.name}{SUFFIX[platform]}"] = \
            build._compile_native(sources, FMI3_PLATFORMS[platform], spec.name, not_compiled=NOT_COMPILED)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return build._write_archive(files, out_dir / f"{spec.name}.fmu")


def build_versions(out_dir: Path | None = None, names: list[str] | None = None, kind: str = build.DEFAULT_KIND,
                   platforms: tuple[str, ...] | None = None, fmi: str = build.DEFAULT_FMI) -> list[Path]:
    """``mrcosim build --fmi``: ``fmi`` "2" (``build.build_all``), "3" (FMI 3.0, native only)
    or "all": each version into ``out_dir/fmi<V>`` (default ``build.fmi_dir``). ``platforms``: FMI 2.0
    platform names (for FMI 3.0 they stand for their tuples, darwin64 for both architectures) or FMI 3.0
    tuples."""
    if fmi == "all":
        return [p for v in build.FMI_VERSIONS
                for p in build_versions(Path(out_dir) / f"fmi{v}" if out_dir is not None else None, names, kind,
                                        platforms, v)]
    if fmi not in build.FMI_VERSIONS:
        raise build.BuildError(f"unknown FMI version '{fmi}'; known: {', '.join(build.FMI_VERSIONS)}, all")
    if fmi == "2":
        return build.build_all(out_dir, names, kind, platforms)
    specs = build.check_names(names)
    kind = "native" if kind == "all" else kind   # the only kind with FMI 3.0
    if kind != "native":
        raise build.BuildError(f"FMI 3.0 is built for the native kind only (the {kind} flavour's runtime, "
                               f"pythonfmu, is FMI 2.0)")
    out = Path(out_dir) if out_dir is not None else build.fmi_dir(kind, fmi)
    tuples = tuple(dict.fromkeys(t for p in platforms for t in FMI2_NAMES.get(p, (p,)))) if platforms \
        else tuple(FMI3_PLATFORMS)
    return [build_native_fmu(specs[n], out, tuples) for n in (names or specs)]
