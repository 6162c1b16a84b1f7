"""``mrcosim export-container``: the container FMU of one scenario case.

The writer (what the container holds, its coupling semantics, its variables)
is ``mrcosim.master.container``: the master's container engine uses it for
each run, so it lives beneath the master's run; this module, above the
master, only picks the case.
"""
from __future__ import annotations

from pathlib import Path

from ..master.container import OUTPUTS, ContainerError, transfer_order, write_container
from ..master.run import prepare
from ..master.scenario import load_scenario
from .ssp_export import _pick_plan

__all__ = ["OUTPUTS", "ContainerError", "export_container", "transfer_order", "write_container"]


def export_container(scenario, case: str, *, out, seed: int | None = None, fmu_dir=None,
                     overrides: list[str] | None = None) -> Path:
    """Write the container FMU of one scenario case; returns its path."""
    overrides = list(overrides or [])
    if seed is not None:
        overrides.append(f"experiment.seeds=[{int(seed)}]")
    scen = load_scenario(scenario, overrides)
    _, plans = prepare(scen, fmu_dir)
    try:
        _, _, cosim, _ = _pick_plan(plans, case, seed)
    except ValueError as exc:
        raise ContainerError(str(exc)) from None
    description = (f"Quarter-car loop (Road, Vehicle, Damper, Controller) of scenario '{scen.name}', "
                   f"case '{case}', in fmpy's container FMU ({cosim.coupling} coupling)")
    return write_container(cosim, out, step=scen.experiment.step, stop=scen.experiment.stop_time,
                           description=description)
