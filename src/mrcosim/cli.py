"""The ``mrcosim`` command line. Each subcommand is a small function; errors
that a user can fix (bad scenario, missing FMU, bad parameter) are printed as
one line naming the culprit, with exit code 2, never as a traceback."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


# Defined in its own module so that `python -m mrcosim.cli` (where this file is
# __main__) and the subcommand modules share one class.
from .errors import UserError


def cmd_build(args) -> int:
    from .build import DEFAULT_FMI, DEFAULT_KIND, BuildError, this_platform
    from .build_fmi3 import build_versions
    from fmpy.validation import validate_fmu
    kind = args.kind or DEFAULT_KIND
    fmi = args.fmi or DEFAULT_FMI
    platforms = tuple(dict.fromkeys(this_platform() if p == "this" else p for p in args.platform)) \
        if args.platform else None
    try:
        paths = build_versions(Path(args.out) if args.out else None, args.names or None, kind, platforms, fmi)
    except BuildError as exc:
        raise UserError(str(exc)) from None
    failed = 0
    for path in paths:
        problems = validate_fmu(str(path))
        status = "ok" if not problems else f"{len(problems)} problem(s)"
        print(f"{path}: fmpy validate {status}")
        for problem in problems:
            print(f"    {problem}")
        failed += bool(problems)
    if not args.names:   # a full build: the compiled engine too (master/cengine.py), reported on stderr
        from .master import cengine
        try:
            print(f"{cengine.build_engine()}: compiled engine", file=sys.stderr)
        except Exception as exc:  # a toolchain error or a read-only package tree: the FMUs are built anyway
            why = str(exc).strip().splitlines()[0] if str(exc).strip() else repr(exc)
            print(f"compiled engine not built ({why}); runs build it on first use or use the Python master",
                  file=sys.stderr)
    return 1 if failed else 0


def cmd_catalogue(args) -> int:
    from .build import all_specs
    from .docs import catalogue
    print(catalogue(all_specs().values()))
    return 0


def cmd_docs(args) -> int:
    from .build import FMUS_DIR, all_specs
    from .build import REPO
    from .docs import render_top_readme, write_readmes
    specs = list(all_specs().values())
    for path in write_readmes(specs, FMUS_DIR):
        print(f"updated {path}")
    top = REPO / "README.md"
    current = top.read_text(encoding="utf-8")
    new = render_top_readme(specs, current)
    if new != current:
        top.write_text(new, encoding="utf-8")
        print(f"updated {top}")
    return 0


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mrcosim", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("build", help="build the component FMUs and validate them")
    p.add_argument("names", nargs="*", help="FMUs to build (default: all)")
    p.add_argument("--kind", choices=("native", "python", "all"),
                   help="native: C99, no Python needed; python: the pythonfmu flavour; all: both, each into "
                        "OUT/<kind> (default: the default kind, mrcosim.build.DEFAULT_KIND)")
    p.add_argument("--fmi", choices=("2", "3", "all"),
                   help="FMI version: 2 (default), 3 (native only, into build/fmus/native-fmi3) or all (with --out: "
                        "OUT/fmi2 and OUT/fmi3); the same <Name>.fmu in each folder")
    p.add_argument("--out", help="output folder (default: build/fmus/<kind>; with --kind all the parent of both)")
    p.add_argument("--platform", action="append", choices=("linux64", "win64", "darwin64", "this"),
                   help="native binaries for this platform only (repeatable; 'this': the machine's own; "
                        "default: linux64, win64 and darwin64). A binary whose sources, compiler and flags "
                        "are unchanged is taken from the FMU already there, not compiled again")
    p.set_defaults(func=cmd_build)
    p = sub.add_parser("catalogue", help="list the FMUs with their ports and variants")
    p.set_defaults(func=cmd_catalogue)
    p = sub.add_parser("docs", help="regenerate the variable tables in fmus/*/README.md")
    p.set_defaults(func=cmd_docs)
    for register in _extensions():
        register(sub)
    return parser


def _extensions() -> list:
    """Modules that add subcommands (master, studies) each give a register(sub) function."""
    from .master.cli import register as master
    from .crosscheck import register as crosscheck
    from .studies.cli import register as studies
    from .exchange.cli import register as exchange
    from .sweep.cli import register as sweep
    return [master, crosscheck, studies, exchange, sweep]


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    try:
        return args.func(args)
    except UserError as exc:
        print(f"mrcosim: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
