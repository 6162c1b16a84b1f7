"""Named parameter sets: TOML files under ``models/`` with provenance and units.

A set file looks like::

    [set]
    component = "damper"          # which FMU kind it parametrises
    variant = "tanh"              # which variant of that kind
    description = "..."
    provenance = "..."            # where every number comes from

    [parameters]
    "tanh.c0_0" = { value = 1700.0, unit = "N.s/m", description = "..." }

Values are SI. The FMUs carry ``models/`` in their resources, so the same files
give the FMU defaults, the monolithic reference and the tests their numbers.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path


class ParameterSetError(ValueError):
    """A parameter set file is missing or malformed; the message names file and key."""


@dataclass(frozen=True)
class ParameterSet:
    name: str
    component: str
    variant: str
    description: str
    provenance: str
    values: dict = field(default_factory=dict)
    units: dict = field(default_factory=dict)
    descriptions: dict = field(default_factory=dict)
    path: Path | None = None


# Folders searched before the one next to this file. An FMU instance puts its
# own resources/models first: Python may have imported this module from
# another unpacked copy of the same FMU, which its host may since have deleted.
SEARCH_PATH: list[Path] = []


def add_search_dir(directory: str | Path) -> None:
    directory = Path(directory)
    # folders of FMU copies the host has removed since (the master removes each after its run) go
    SEARCH_PATH[:] = [d for d in SEARCH_PATH if d != directory and d.is_dir()]
    SEARCH_PATH.insert(0, directory)


def models_dir() -> Path:
    """The ``models/`` folder: the repository's, or ``resources/models`` inside an FMU."""
    for candidate in SEARCH_PATH:
        if candidate.is_dir():
            return candidate
    here = Path(__file__).resolve()
    for parent in here.parents:
        candidate = parent / "models"
        if candidate.is_dir() and any(candidate.glob("*.toml")):
            return candidate
    raise ParameterSetError(f"no models/ folder with parameter sets found above {here}")


def available_sets(component: str | None = None) -> list[str]:
    names = []
    for path in sorted(models_dir().glob("*.toml")):
        if component is None or load_parameter_set(path.stem).component == component:
            names.append(path.stem)
    return names


_CACHE: dict[tuple, ParameterSet] = {}   # (path, mtime) -> set: a rewritten file is read again


def load_parameter_set(name_or_path: str | Path) -> ParameterSet:
    """Load a set by name (``models/<name>.toml``) or by path."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = models_dir() / f"{name_or_path}.toml"
    path = path.resolve()
    try:
        stamp = path.stat().st_mtime_ns
    except OSError:
        stamp = None
    if (path, stamp) in _CACHE:
        return _CACHE[(path, stamp)]
    if not path.is_file():
        known = ", ".join(p.stem for p in sorted(models_dir().glob("*.toml")))
        raise ParameterSetError(f"parameter set '{name_or_path}' not found ({path}); known sets: {known}")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ParameterSetError(f"{path}: not valid TOML: {exc}") from None
    head = data.get("set")
    if not isinstance(head, dict):
        raise ParameterSetError(f"{path}: missing [set] table")
    for key in ("component", "variant", "description", "provenance"):
        if not isinstance(head.get(key), str):
            raise ParameterSetError(f"{path}: [set].{key} must be a string")
    table = data.get("parameters")
    if not isinstance(table, dict) or not table:
        raise ParameterSetError(f"{path}: missing or empty [parameters] table")
    values, units, descriptions = {}, {}, {}
    for key, entry in table.items():
        if not (isinstance(entry, dict) and {"value", "unit"} <= set(entry) <= {"value", "unit", "description"}):
            raise ParameterSetError(
                f"{path}: parameters.{key} must be {{ value = ..., unit = \"...\", description = \"...\" }}")
        value = entry["value"]
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            raise ParameterSetError(f"{path}: parameters.{key}.value must be a number or string")
        values[key] = value
        units[key] = str(entry["unit"])
        descriptions[key] = str(entry.get("description", ""))
    pset = ParameterSet(path.stem, head["component"], head["variant"], head["description"],
                        head["provenance"], values, units, descriptions, path)
    _CACHE[(path, stamp)] = pset
    return pset
