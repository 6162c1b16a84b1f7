"""The fmpy-based co-simulation master: SSP system structures, scenarios, runs.

The names below are imported on first use (PEP 562): a command that only needs the scenario's constants
(``mrcosim --help``, ``mrcosim catalogue``) does not pay for fmpy, numpy and scipy (issue 17).
"""
import importlib
import sys
import types

_EXPORTS = {"ConfigurationError": "cosim", "CoSimulation": "cosim", "CoSimulationError": "cosim",
            "Recorder": "cosim", "CaseResult": "run", "Result": "run", "run": "run",
            "ScenarioError": "scenario", "load_scenario": "scenario", "SystemStructureError": "ssp",
            "derive_system": "ssp", "read_ssd": "ssp", "write_ssd": "ssp"}
__all__ = list(_EXPORTS)


def __getattr__(name):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    globals()[name] = value
    return value


class _Package(types.ModuleType):
    def __setattr__(self, name, value):
        # Importing the submodule mrcosim.master.run binds the package's ``run`` to that module; the
        # package's ``run`` is the function, as when this file imported it eagerly.
        if name in _EXPORTS and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
