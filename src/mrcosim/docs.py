"""Tables derived from the component specs: FMU READMEs and the catalogue.

Each ``fmus/<Name>/README.md`` has hand-written equations and, between the
markers below, a table generated from the spec. ``mrcosim docs`` rewrites the
generated part; a test fails when a README and its spec disagree.
"""
from __future__ import annotations

from pathlib import Path

from .spec import ComponentSpec, codes_text

BEGIN = "<!-- BEGIN GENERATED: mrcosim docs -->"
END = "<!-- END GENERATED: mrcosim docs -->"


def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def variables_table(spec: ComponentSpec) -> str:
    lines = []
    if spec.variants:
        codes = next((v.choices for v in spec.variables if v.name == spec.variant_key and v.choices), ())
        lines += [f"Variants (parameter `{spec.variant_key}`" + (", Integer code: name" if codes else "") + "):", ""]
        lines += [f"- `{codes.index(name) + 1 if name in codes else name}`" + (f" `{name}`" if name in codes else "")
                  + f": {text}" for name, text in spec.variants.items()]
        lines.append("")
    selectors = [v for v in spec.variables if v.choices]
    if selectors:
        lines += ["Selectors are Integer parameters, one code per name (`mrcosim.spec.SELECTOR_TYPE`: the type "
                  "every SSP host applies from a binding); scenarios, sweeps and `--set` take the names, the "
                  "master sets the codes: " + "; ".join(f"`{v.name}` {codes_text(v.choices)}" for v in selectors)
                  + ".", ""]
    lines += ["| name | causality | type | unit | start | description |",
              "|---|---|---|---|---|---|"]
    for var in spec.variables:
        start = "" if var.causality == "output" and not var.exact_start else var.start
        if var.depends_on:
            extra = f" Direct feedthrough from: {', '.join(var.depends_on)}."
        else:
            extra = ""
        lines.append(f"| `{var.name}` | {var.causality} | {var.type} | {_cell(var.unit or '')} | "
                     f"{_cell(start)} | {_cell(var.description)}{extra} |")
    return "\n".join(lines)


def flavours_section(spec: ComponentSpec) -> str:
    """Both flavours of the FMU: where the code is, what each binary needs (from mrcosim.build)."""
    from . import build
    physics = [p.name for p in build._physics_closure([build.FMUS_DIR / spec.name / "model.c",
                                                       *(build.FMI2_DIR / n for n in build.FMI2_LAYER)])] \
        if (build.FMUS_DIR / spec.name / "model.c").is_file() else []
    c_files = ", ".join(f"`{n}`" for n in physics if n.endswith(".c")) or "none"
    exact = [v.name for v in spec.variables if v.causality == "output" and v.exact_start]
    native_default = " (the default)" if build.DEFAULT_KIND == "native" else ""
    python_default = " (the default)" if build.DEFAULT_KIND == "python" else ""
    return "\n".join([
        "## Flavours", "",
        f"Two builds of the same component, with the variables below (names, value references, units, "
        f"starts, dependencies) and the same results: `mrcosim build --kind native` or `--kind python` "
        f"writes `{spec.name}.fmu` into `build/fmus/<kind>/` (parity: `tests/test_native_fmus.py`, "
        f"`tests/test_native_parity.py`).", "",
        f"- **native**{native_default}: C99, nothing needed but the operating system's C library and libm. "
        f"Model code `fmus/{spec.name}/model.c` with the C physics of `src/mrcosim/native/physics/` "
        f"({c_files}) behind the shared FMI 2.0 layer `src/mrcosim/native/fmi2/`. Binaries: "
        f"`binaries/linux64/{spec.name}.so` (glibc >= 2.17), `binaries/win64/{spec.name}.dll`, "
        f"`binaries/darwin64/{spec.name}.dylib` (universal x86_64 + arm64); `sources/` compiles it "
        f"anywhere else (listed in `SourceFiles`). FMU state get/set and serialization supported."
        + (" The outputs with initial=\"exact\" (" + ", ".join(f"`{n}`" for n in exact)
           + ") can be set before initialization: they are the initial state." if exact else ""),
        f"- **python**{python_default}: `fmus/{spec.name}/slave.py` on `mrcosim.physics` in the pythonfmu "
        f"runtime; needs CPython 3.11 with its shared library findable (Linux: libpython3.11.so.1.0, "
        f"e.g. on LD_LIBRARY_PATH; Windows: python3.dll and the MSVC runtime on PATH; no macOS binary). "
        f"No FMU state.",
    ])


def model_exchange_section(spec: ComponentSpec) -> str:
    """The native build's Model Exchange interface, from the spec's ``me`` (states, sample period, events)."""
    me = spec.me
    lines = ["## Model Exchange (native build)", "",
             "The native archive holds FMI 2.0 Model Exchange beside co-simulation (one binary, the same model "
             "code: `src/mrcosim/native/fmi2/fmi2_me.c`). No event indicators: every event is a time event "
             "(`nextEventTime` of `fmi2NewDiscreteStates`)."]
    if me.states:
        lines += ["", f"Continuous states, in state-vector order ({len(me.states)}): "
                  + ", ".join(f"`{s.name}` (derivative `{s.derivative_name}`, nominal {s.nominal})" for s in me.states)
                  + "." + (f" {me.states_note[0].upper()}{me.states_note[1:]}." if me.states_note else "")]
    else:
        lines += ["", "No continuous states."]
    if me.sample_period:
        name, default, _ = me.sample_period
        lines += ["", f"Sampled: time events every `{name}` s (default {default}) from the start time; co-simulation "
                      "samples at each doStep instead."]
    if me.time_events:
        lines += ["", f"Time events: {me.time_events}."]
    extra = spec.me_variables
    if extra:
        lines += ["", "Variables added for Model Exchange (after the co-simulation ones: every value reference "
                      "above stays):", "", "| name | causality | type | unit | start | description |",
                  "|---|---|---|---|---|---|"]
        for var in extra:
            start = var.start if var.causality == "parameter" else ""
            lines.append(f"| `{var.name}` | {var.causality} | {var.type} | {_cell(var.unit or '')} | {_cell(start)} | "
                         f"{_cell(var.description)} |")
    return "\n".join(lines)


def generated_block(spec: ComponentSpec) -> str:
    return (f"{BEGIN}\n{flavours_section(spec)}\n\n## Variables\n\n{variables_table(spec)}\n\n"
            f"{model_exchange_section(spec)}\n{END}")


def render_readme(spec: ComponentSpec, current: str) -> str:
    block = generated_block(spec)
    if BEGIN in current and END in current:
        head, rest = current.split(BEGIN, 1)
        tail = rest.split(END, 1)[1]
        return head + block + tail
    return current.rstrip() + "\n\n" + block + "\n"


def write_readmes(specs, fmus_dir: Path) -> list[Path]:
    changed = []
    for spec in specs:
        path = fmus_dir / spec.name / "README.md"
        current = path.read_text(encoding="utf-8") if path.exists() else f"# {spec.name}\n\n{spec.description}\n"
        new = render_readme(spec, current)
        if new != current:
            path.write_text(new, encoding="utf-8")
            changed.append(path)
    return changed


def catalogue(specs) -> str:
    out = []
    for spec in specs:
        counts = {c: len(spec.by_causality(c)) for c in ("parameter", "input", "output")}
        out.append(f"{spec.name}: {spec.description}")
        if spec.variants:
            out.append(f"  variants ({spec.variant_key}): {', '.join(spec.variants)}")
        for causality in ("input", "output"):
            names = [f"{v.name} [{v.unit}]" for v in spec.by_causality(causality)]
            out.append(f"  {causality}s: {', '.join(names)}")
        out.append(f"  parameters: {counts['parameter']}")
    return "\n".join(out)


def catalogue_markdown(specs) -> str:
    """The FMU catalogue of the top-level README: ports with units, variants, parameters."""
    out = []
    for spec in specs:
        out += [f"### {spec.name}", "", spec.description, ""]
        if spec.variants:
            codes = next((v.choices for v in spec.variables if v.name == spec.variant_key), ())
            out.append(f"Variants (selector `{spec.variant_key}`, Integer code in the FMU, name in scenarios): "
                       + ", ".join(f"`{v}`" + (f" = {codes.index(v) + 1}" if v in codes else "")
                                   for v in spec.variants) + ".")
            out.append("")
        out += ["| port | causality | unit | description |", "|---|---|---|---|"]
        for var in spec.variables:
            if var.causality in ("input", "output"):
                out.append(f"| `{var.name}` | {var.causality} | {var.unit} | {_cell(var.description)} |")
        params = spec.by_causality("parameter")
        out += ["", f"Parameters ({len(params)}): " + ", ".join(f"`{p.name}`" for p in params)
                + f". Units, defaults and descriptions: [fmus/{spec.name}/README.md](fmus/{spec.name}/README.md).", ""]
    return "\n".join(out).rstrip()


def render_top_readme(specs, current: str) -> str:
    block = f"{BEGIN}\n{catalogue_markdown(specs)}\n{END}"
    if BEGIN not in current or END not in current:
        raise ValueError("README.md has no generated-catalogue markers")
    head, rest = current.split(BEGIN, 1)
    return head + block + rest.split(END, 1)[1]
