"""Per-call cost of every FMU, native and Python flavour, through fmpy and through raw ctypes.

For every FMU and variant, microseconds per communication step (set the inputs, doStep, get the
outputs) of

- the Python flavour (pythonfmu behind the FMI guard) through fmpy's FMU2Slave and through raw
  ctypes calls into its binary;
- the native flavour (C) through fmpy and through raw ctypes, and its fmi2DoStep alone through
  ctypes (one call, inputs already set);
- the same physics called directly in Python (mrcosim.physics: the baseline of the FMI layers).

Then the whole quarter-car loop per 1 ms step: the monolithic C program over the native physics
(tools/bench_monolith.c, compiled here with the host cc at -O2: the speed limit) beside the four
native FMUs stepped through ctypes from Python (Gauss-Seidel order, one set/doStep/get per FMU).

Prints tables; writes nothing. Nothing here is asserted anywhere: timings depend on the machine
and its load (best of --repeat runs).

    .venv/bin/python tools/bench_fmus.py [--steps 2000] [--repeat 3] [--loop-steps 20000]
"""
from __future__ import annotations

import argparse
import ctypes
import math
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave

from mrcosim.archive import extract_temp
from mrcosim.build import all_specs, build_all
from mrcosim.native import toolchain
from mrcosim.physics import actuator, control, damper, road, vehicle

NATIVE_PHYSICS = Path(toolchain.__file__).parent / "physics"
MONOLITH = Path(__file__).resolve().parent / "bench_monolith.c"

H = 1e-3


def _inputs(k: int) -> dict:
    """Deterministic, varied inputs for step k: a 2 Hz and a 9 Hz component."""
    t = k * H
    a, b = math.sin(2 * math.pi * 2 * t), math.sin(2 * math.pi * 9 * t)
    return {"road_height": 0.01 * a, "road_velocity": 0.1 * b, "damper_force": 300 * a,
            "damper_force_velocity_gradient": 2000.0, "suspension_deflection": 0.004 * a,
            "suspension_velocity": 0.05 * b, "current": 0.15 + 0.15 * a, "body_acceleration": 2 * b,
            "body_velocity": 0.1 * a, "wheel_velocity": 0.2 * b}


def _defaults(spec) -> dict:
    return {k: v[0] for k, v in spec.parameters().items()}


def direct_runner(name: str, variant: str | None):
    """A function step(k) doing the physics of one communication step without FMI."""
    spec = all_specs()[name]
    params = _defaults(spec)
    if variant is not None:
        params[spec.variant_key] = variant
    if name == "Road":
        r = road.make_road(None, params)
        return lambda k: (r.height_at((k + 1) * H), r.velocity_at((k + 1) * H))
    if name == "Vehicle":
        car = vehicle.QuarterCar(vehicle.QuarterCarParameters.from_dict(params), params["max_internal_step"])

        def step(k):
            u = _inputs(k)
            car.step(H, u["road_height"], u["road_velocity"], u["damper_force"], u["damper_force_velocity_gradient"])
            return car.outputs(u["road_height"], u["damper_force"])
        return step
    if name == "Damper":
        model = damper.make_damper(params["variant"], params)
        state = model.initial_state(0.0, 0.0)
        n = max(1, math.ceil(H / params["max_internal_step"] - 1e-9))
        sub = H / n

        def step(k):
            nonlocal state
            u = _inputs(k)
            x, v, i = u["suspension_deflection"], u["suspension_velocity"], u["current"]
            for j in range(n if model.n_states else 0):
                base = x + v * j * sub
                state = vehicle.rk4_step(state, sub, lambda tl, s: model.derivative(s, base + v * tl, v, i))
            return model.force(state, x, v, i), model.force_velocity_gradient(state, x, v, i)
        return step
    if name == "Controller":
        p = dict(params)
        law = control.make_controller(p.pop("variant"), p)
        keys = ("body_acceleration", "body_velocity", "wheel_velocity", "suspension_deflection", "suspension_velocity")
        return lambda k: law.current(control.ControllerInputs(**{n: _inputs(k)[n] for n in keys}))
    if name == "Actuator":
        machine = actuator.Actuator(params)
        return lambda k: (machine.displacement(k * H), machine.velocity(k * H), machine.current(k * H))
    raise ValueError(name)


def _open(fmu: Path, variant_key: str | None, variant: str | None):
    md = read_model_description(str(fmu))
    unzip = str(extract_temp(fmu))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="bench")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    if variant is not None:
        from mrcosim.master.cosim import selector_choices
        from mrcosim.spec import selector_code
        vr = next(v.valueReference for v in md.modelVariables if v.name == variant_key)
        slave.setInteger([vr], [selector_code(variant_key, selector_choices(md)[variant_key], variant)])
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    ins = [(v.name, v.valueReference) for v in md.modelVariables if v.causality == "input"]
    outs = [v.valueReference for v in md.modelVariables if v.causality == "output"]

    def close():
        slave.terminate()
        slave.freeInstance()
        shutil.rmtree(unzip, ignore_errors=True)
    return md, unzip, slave, ins, outs, close


def fmi_runner(fmu: Path, variant_key: str | None, variant: str | None):
    """step(k) through fmpy's FMU2Slave (its Python wrappers around ctypes)."""
    _, _, slave, ins, outs, close = _open(fmu, variant_key, variant)
    in_vrs = [vr for _, vr in ins]

    def step(k):
        u = _inputs(k)
        if in_vrs:
            slave.setReal(in_vrs, [u[n] for n, _ in ins])
        slave.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
        return slave.getReal(outs)
    return step, close


class Raw:
    """The FMU's own fmi2SetReal / fmi2DoStep / fmi2GetReal through ctypes, argument types declared once."""

    def __init__(self, library: Path, component, ins, outs):
        lib = ctypes.CDLL(str(library))
        self.component = component
        self.set_real, self.do_step, self.get_real = lib.fmi2SetReal, lib.fmi2DoStep, lib.fmi2GetReal
        for f in (self.set_real, self.get_real):
            f.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t,
                          ctypes.POINTER(ctypes.c_double)]
            f.restype = ctypes.c_int
        self.do_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
        self.do_step.restype = ctypes.c_int
        self.names = [n for n, _ in ins]
        self.in_vrs = (ctypes.c_uint * max(1, len(ins)))(*[vr for _, vr in ins])
        self.in_values = (ctypes.c_double * max(1, len(ins)))()
        self.n_in = len(ins)
        self.out_vrs = (ctypes.c_uint * len(outs))(*outs)
        self.out_values = (ctypes.c_double * len(outs))()
        self.n_out = len(outs)

    def step(self, k):
        if self.n_in:
            u = _inputs(k)
            for i, name in enumerate(self.names):
                self.in_values[i] = u[name]
            if self.set_real(self.component, self.in_vrs, self.n_in, self.in_values) > 1:
                raise RuntimeError("fmi2SetReal failed")
        if self.do_step(self.component, k * H, H, 1) > 1:
            raise RuntimeError(f"fmi2DoStep failed at step {k}")
        if self.get_real(self.component, self.out_vrs, self.n_out, self.out_values) > 1:
            raise RuntimeError("fmi2GetReal failed")
        return self.out_values


def raw_runner(fmu: Path, variant_key: str | None, variant: str | None, do_step_only: bool = False):
    """step(k) by raw ctypes calls into the binary fmpy loaded (same component, no fmpy wrapper)."""
    md, unzip, slave, ins, outs, close = _open(fmu, variant_key, variant)
    ident = md.coSimulation.modelIdentifier
    raw = Raw(Path(unzip) / "binaries" / "linux64" / f"{ident}.so", slave.component, ins, outs)
    if not do_step_only:
        return raw.step, close
    raw.step(0)   # inputs set once
    do_step, component = raw.do_step, raw.component

    def step(k):
        if do_step(component, k * H, H, 1) > 1:
            raise RuntimeError(f"fmi2DoStep failed at step {k}")
    return step, close


def best_time(step, steps: int, repeat: int) -> float:
    best = math.inf
    for r in range(repeat):
        start = time.perf_counter()
        for k in range(r * steps, (r + 1) * steps):
            step(k)
        best = min(best, time.perf_counter() - start)
    return best / steps * 1e6


def _c_value(value) -> str:
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(float(value)) if isinstance(value, float) else str(int(value))


def bench_parameters_header() -> str:
    """bench_parameters.h for bench_monolith.c: every parameter default from mrcosim.spec (not written twice).

    P_<FMU>_<name> constants, and BENCH_FILL_DAMPER / BENCH_FILL_CONTROLLER filling the physics'
    parameter structs the way fmus/Damper/model.c and fmus/Controller/model.c read them.
    """
    specs = all_specs()
    lines = ["/* Generated by tools/bench_fmus.py from mrcosim.spec; do not edit. */"]
    for name in ("Vehicle", "Damper", "Controller"):
        for key, (value, *_rest) in specs[name].parameters().items():
            if not isinstance(value, str):
                lines.append(f"#define P_{name}_{key.replace('.', '_')} {_c_value(value)}")
    damper_fields = []
    for key, (value, *_rest) in specs["Damper"].parameters().items():
        group, _, field = key.partition(".")
        if not field:
            continue   # variant, current_max, max_internal_step: read by the loop itself
        indexed = re.fullmatch(r"(\w+)_(\d)", field)
        if group in ("tanh", "bingham") and indexed:
            damper_fields.append(f"(p).{group}.{indexed.group(1)}[{indexed.group(2)}] = {_c_value(value)};")
        elif group == "lag":
            damper_fields.append(f"(p).lag_{field} = {_c_value(value)};")
        else:
            damper_fields.append(f"(p).{group}.{field} = {_c_value(value)};")
    lines.append("#define BENCH_FILL_DAMPER(p) do { " + " ".join(damper_fields) + " } while (0)")
    controller_fields = [f"(p).{key.replace('.', '_')} = {_c_value(value)};"
                         for key, (value, *_rest) in specs["Controller"].parameters().items() if key != "variant"]
    lines.append("#define BENCH_FILL_CONTROLLER(p) do { " + " ".join(controller_fields) + " } while (0)")
    return "\n".join(lines) + "\n"


def monolith(work: Path) -> Path:
    """tools/bench_monolith.c with the native physics, host cc -O2 (the flags of the FMUs)."""
    (work / "bench_parameters.h").write_text(bench_parameters_header(), encoding="utf-8")
    physics = sorted(str(p) for p in NATIVE_PHYSICS.glob("*.c") if p.stem != "actuator")
    exe = work / "bench_monolith"
    cmd = [toolchain.host_cc(), *toolchain.COMMON_FLAGS, f"-I{NATIVE_PHYSICS}", f"-I{work}", "-o", str(exe),
           str(MONOLITH), *physics, "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"compiling {MONOLITH.name} failed:\n{done.stderr}")
    return exe


def monolithic_c_loop(controller: dict, seed, stop_time: float, period: float, repeat: int = 3) -> dict:
    """tools/bench.py's C-loop row: the monolith's best wall time over ``stop_time`` at 1 ms steps.

    The variant's default parameters and the monolith's own road (a speed limit: the cost of the
    arithmetic does not depend on the gains); no time histories, so ``columns`` is None."""
    steps = int(round(stop_time / H))
    with tempfile.TemporaryDirectory() as tmp:
        exe = monolith(Path(tmp))
        done = subprocess.run([str(exe), str(controller.get("variant", "passive")), "tanh", str(steps), str(repeat)],
                              capture_output=True, text=True, check=True)
    return {"wall_time": float(done.stdout.split()[0]) * 1e-6 * steps, "columns": None}


def loop_through_ctypes(fmu_dir: Path, controller: str, steps: int, repeat: int) -> float:
    """us per 1 ms step of the four native FMUs stepped from Python by raw ctypes calls (Gauss-Seidel order)."""
    names = ("Road", "Vehicle", "Controller", "Damper")
    opened = {}
    try:
        for name in names:
            spec = all_specs()[name]
            variant = controller if name == "Controller" else None
            md, unzip, slave, ins, outs, close = _open(fmu_dir / f"{name}.fmu", spec.variant_key, variant)
            raw = Raw(Path(unzip) / "binaries" / "linux64" / f"{name}.so", slave.component, ins, outs)
            out_names = [v.name for v in md.modelVariables if v.causality == "output"]
            opened[name] = (raw, close, {n: i for i, n in enumerate(out_names)}, [n for n, _ in ins])
        road_, vehicle_, controller_, damper_ = (opened[n] for n in names)

        def feed(target, sources):
            raw, _, _, in_names = target
            for i, name in enumerate(in_names):
                for src_raw, _, index, _ in sources:
                    if name in index:
                        raw.in_values[i] = src_raw.out_values[index[name]]
                        break
            raw.set_real(raw.component, raw.in_vrs, raw.n_in, raw.in_values)

        def one(k):
            t = k * H
            for target, sources in ((road_, ()), (controller_, (vehicle_,)), (damper_, (vehicle_, controller_)),
                                    (vehicle_, (road_, damper_))):
                raw = target[0]
                if sources:
                    feed(target, sources)
                raw.do_step(raw.component, t, H, 1)
                raw.get_real(raw.component, raw.out_vrs, raw.n_out, raw.out_values)
        return best_time(one, steps, repeat)
    finally:
        for _, close, _, _ in opened.values():
            close()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=2000, help="steps per timed run, per FMU and variant")
    parser.add_argument("--repeat", type=int, default=3, help="timed runs; the best is reported")
    parser.add_argument("--loop-steps", type=int, default=20000, help="steps per timed run of the whole loop")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        py_dir, native_dir = Path(tmp) / "python", Path(tmp) / "native"
        build_all(py_dir, kind="python")
        build_all(native_dir, kind="native", platforms=("linux64",))
        rows = []
        for name, spec in all_specs().items():
            for variant in (list(spec.variants) if spec.variants else [None]):
                if name == "Road" and variant == "csv":
                    continue  # needs a user file; playback costs the same as the filtered-noise grid lookup
                direct = best_time(direct_runner(name, variant), args.steps, args.repeat)
                timings = []
                for runner, folder in ((fmi_runner, py_dir), (raw_runner, py_dir), (fmi_runner, native_dir),
                                       (raw_runner, native_dir)):
                    step, close = runner(folder / f"{name}.fmu", spec.variant_key, variant)
                    try:
                        timings.append(best_time(step, args.steps, args.repeat))
                    finally:
                        close()
                step, close = raw_runner(native_dir / f"{name}.fmu", spec.variant_key, variant, do_step_only=True)
                try:
                    do_step = best_time(step, args.steps * 5, args.repeat)
                finally:
                    close()
                rows.append((name, variant or "-", *timings, do_step, direct))
        exe = monolith(Path(tmp))
        loops = []
        for controller in ("passive", "fuzzy", "skyhook_onoff"):
            out = subprocess.run([str(exe), controller, "tanh", str(args.loop_steps), str(args.repeat)],
                                 capture_output=True, text=True, check=True).stdout.split()
            loops.append((controller, float(out[0]),
                          loop_through_ctypes(native_dir, controller, args.loop_steps // 4, args.repeat)))
    print("us per communication step (set inputs + doStep + get outputs), best of "
          f"{args.repeat} x {args.steps} steps, h = {H} s")
    print(f"{'FMU':<11}{'variant':<20}{'py fmpy':>9}{'py ctypes':>10}{'C fmpy':>9}{'C ctypes':>10}"
          f"{'C doStep':>10}{'physics(py)':>12}{'py/C ctypes':>12}")
    for name, variant, py_fmpy, py_raw, c_fmpy, c_raw, c_do, direct in rows:
        print(f"{name:<11}{variant:<20}{py_fmpy:>9.2f}{py_raw:>10.2f}{c_fmpy:>9.2f}{c_raw:>10.2f}{c_do:>10.3f}"
              f"{direct:>12.2f}{py_raw / c_raw:>12.1f}")
    print("\npy = Python flavour, C = native flavour; 'C doStep' = fmi2DoStep alone through ctypes (inputs set once);"
          "\nphysics(py) = the same step of mrcosim.physics called directly in Python (no FMI).")
    print(f"\nwhole loop (Road + Vehicle + tanh Damper + Controller), us per 1 ms step, best of {args.repeat}:")
    print(f"{'controller':<16}{'monolithic C':>14}{'4 native FMUs via ctypes':>26}{'ratio':>8}")
    for controller, mono, fmus in loops:
        print(f"{controller:<16}{mono:>14.3f}{fmus:>26.2f}{fmus / mono:>8.1f}")


if __name__ == "__main__":
    main()
