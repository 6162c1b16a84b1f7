"""``mrcosim rig``, ``mrcosim identify``, ``mrcosim sensitivity``: the paper's damper studies.

Exit codes: 0 done; 1 the study ran but failed (a level fit did not converge
or fits worse than allowed, or the co-simulation stopped); 2 bad input (the
message names the file, row, option or key), nothing written.
"""
from __future__ import annotations

import sys
import time


def _user_error(exc) -> Exception:
    from ..errors import UserError
    return UserError(str(exc))


def cmd_rig(args) -> int:
    from ..master.cosim import ConfigurationError, CoSimulationError
    from ..master.scenario import ScenarioError
    from ..master.ssp import SystemStructureError
    from ..physics.params import ParameterSetError
    from .rig import RigError, RigOptions, run_rig, write_rig
    currents = None
    if args.currents is not None:
        try:
            currents = [float(c) for c in args.currents.replace(",", " ").split()]
        except ValueError:
            raise _user_error(f"--currents {args.currents!r}: expected numbers in A separated by spaces") from None
    options = RigOptions(damper=args.damper, parameter_set=args.parameter_set, amplitude=args.amplitude,
                         frequency=args.frequency, currents=currents, cycles_per_level=args.cycles_per_level,
                         settle_cycles=args.settle_cycles, step=args.step,
                         noise_displacement=args.noise_displacement, noise_velocity=args.noise_velocity,
                         noise_force=args.noise_force, seed=args.seed)
    start = time.perf_counter()
    try:
        data = run_rig(options, scenario_path=args.scenario, fmu_dir=args.fmu_dir, progress=True)
    except (RigError, ScenarioError, ConfigurationError, SystemStructureError, ParameterSetError) as exc:
        raise _user_error(exc) from None
    except CoSimulationError as exc:
        print(f"mrcosim rig: error: the co-simulation stopped: {exc}; nothing written", file=sys.stderr)
        return 1
    paths = write_rig(data, args.out)
    info = data.info
    print(f"damper {info['damper']['variant']} ({info['damper']['parameter_set']}), "
          f"{1e3 * info['actuator']['amplitude']:g} mm, {info['actuator']['frequency']:g} Hz, levels "
          f"{', '.join(f'{c:g}' for c in data.levels)} A; kept the last {info['kept_cycles_per_level']} of "
          f"{info['actuator']['cycles_per_level']} cycles per level ({info['rows']} rows, "
          f"{time.perf_counter() - start:.1f} s)")
    print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0


def cmd_identify(args) -> int:
    from .identify import DataError, DESettings, IdentificationFailed, identify, read_test_csv, write_identification
    settings = DESettings(maxiter=args.maxiter, popsize=args.popsize, seed=args.seed, workers=args.workers,
                          tol=args.tol, atol=args.atol, polish="none" if args.no_polish else "least_squares")
    try:
        settings.check()
        data = read_test_csv(args.data)
        print(f"{data.path}: {data.time.size} rows; DE strategy={settings.strategy}, F={settings.mutation}, "
              f"CR={settings.recombination}, maxiter={settings.maxiter}, popsize={settings.popsize} "
              f"({6 * settings.popsize} members), seed={settings.seed}, workers={settings.workers}")
        ident = identify(data, settings, sign_smoothing=args.sign_smoothing, max_nrmse=args.max_nrmse,
                         min_samples_per_cycle=args.min_samples_per_cycle, progress=True)
    except (DataError, ValueError) as exc:
        raise _user_error(exc) from None
    except IdentificationFailed as exc:
        print(f"mrcosim identify: error: {exc}", file=sys.stderr)
        return 1
    paths = write_identification(ident, args.out)
    p = ident.polynomials
    print("polynomials p(I) = p_0 + p_1*I + p_2*I^2 (SI):")
    for name in ("c0", "k0", "alpha", "nu"):
        c = p[name]["coefficients"]
        print(f"  {name:<5} {c[0]:.6g}, {c[1]:.6g}, {c[2]:.6g}  ({', '.join(p[name]['units'])})")
    for name in ("beta", "f0"):
        q = p[name]
        print(f"  {name:<5} {q['value']:.6g} {q['unit']} (mean of the levels; std {q['std']:.3g}, "
              f"range {q['min']:.6g}..{q['max']:.6g})")
    print("NRMSE per level, level fit / identified set: "
          + ", ".join(f"{f.current:g} A {100 * f.nrmse:.2f} % / {100 * v['nrmse']:.2f} %"
                      for f, v in zip(ident.fits, ident.validation)))
    print(f"identification took {ident.seconds:.1f} s; wrote {', '.join(str(q) for q in paths)}")
    return 0


def cmd_sensitivity(args) -> int:
    from ..physics.params import ParameterSetError
    from .sensitivity import compute, table, write
    if not (args.step_percent > 0 and args.max_percent > 0):
        raise _user_error(f"--step-percent and --max-percent must be > 0, got {args.step_percent!r}, "
                          f"{args.max_percent!r}")
    n = int(round(args.max_percent / args.step_percent))
    variations = [k * args.step_percent for k in range(-n, n + 1)]
    try:
        result = compute(args.parameter_set, samples=args.samples, variations=variations,
                         amplitude=args.amplitude, frequency=args.frequency, current=args.current)
    except (ParameterSetError, ValueError) as exc:
        raise _user_error(exc) from None
    paths = write(result, args.out)
    print(table(result))
    print(f"(E in N, eq. 5 with N = {result.samples}; the RMS force change, E*sqrt(N), is in the CSV/JSON)")
    print("Paper's claims (Fig. 5), for the model as written:")
    for i, claim in enumerate(result.claims, 1):
        print(f"  {i}. {claim['claim']}: {claim['statement']}")
    print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("rig", help="virtual damper test (paper section 2): rig.csv and hysteresis loops")
    p.add_argument("--out", required=True, help="output folder (rig.csv, rig.json, hysteresis.png)")
    p.add_argument("--damper", help="damper variant: tanh, bouc_wen, bingham, linear (default: the scenario's)")
    p.add_argument("--parameter-set", help="damper parameter set: a name in models/ or a path to a .toml set")
    p.add_argument("--noise-force", type=float, default=0.0, help="force noise standard deviation, N (default 0)")
    p.add_argument("--noise-displacement", type=float, default=0.0,
                   help="displacement noise standard deviation, m (default 0)")
    p.add_argument("--noise-velocity", type=float, default=0.0,
                   help="velocity noise standard deviation, m/s (default 0)")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise generator (default 0)")
    p.add_argument("--settle-cycles", type=int, default=2,
                   help="start-up cycles dropped at every current level (default 2: keep the last of 3)")
    p.add_argument("--cycles-per-level", type=int, help="sine periods per current level (scenario: 3)")
    p.add_argument("--currents", help="current levels in A, e.g. '0 0.1 0.3' (scenario: the paper's six)")
    p.add_argument("--amplitude", type=float, help="displacement amplitude, m (scenario: 0.004)")
    p.add_argument("--frequency", type=float, help="sine frequency, Hz (scenario: 2)")
    p.add_argument("--step", type=float, help="communication step = sample interval, s (scenario: 0.001)")
    p.add_argument("--scenario", help="rig scenario TOML (default scenarios/damper-rig.toml)")
    p.add_argument("--fmu-dir", help="folder with the FMUs (default build/fmus/native, built when missing)")
    p.set_defaults(func=cmd_rig)

    p = sub.add_parser("identify", help="fit the tanh damper model to sine-test data by differential evolution")
    p.add_argument("data", help="CSV with time,displacement,velocity,force,current (SI; docs/damper-test-data.md)")
    p.add_argument("--out", required=True, help="output folder (identified.json, damper-tanh-identified.toml, plots)")
    p.add_argument("--maxiter", type=int, default=400, help="DE generations at most (paper: 400)")
    p.add_argument("--popsize", type=int, default=15, help="SciPy popsize multiplier: popsize*6 members (default 15)")
    p.add_argument("--seed", type=int, default=0, help="DE seed (default 0)")
    p.add_argument("--workers", type=int, default=1, help="processes for the cost (default 1: vectorised)")
    p.add_argument("--tol", type=float, default=0.01, help="DE relative convergence tolerance (default 0.01)")
    p.add_argument("--atol", type=float, default=1e-4, help="DE absolute convergence tolerance on the NRMSE "
                                                            "(default 1e-4)")
    p.add_argument("--max-nrmse", type=float, default=0.10, help="a level fitting worse than this fails "
                                                                 "(default 0.10)")
    p.add_argument("--sign-smoothing", type=float, default=1e-4,
                   help="eps of sgn(x) = tanh(x/eps) in the fitted model, m (default 1e-4, as the shipped sets; "
                        "0 = exact sign)")
    p.add_argument("--min-samples-per-cycle", type=float, default=50.0,
                   help="reject levels sampled more coarsely (default 50)")
    p.add_argument("--no-polish", action="store_true", help="skip the least-squares polish after DE")
    p.set_defaults(func=cmd_identify)

    p = sub.add_parser("sensitivity", help="one-at-a-time sensitivity of the tanh model (paper eq. 5, Fig. 5)")
    p.add_argument("--out", required=True, help="output folder (sensitivity.csv, sensitivity.json, sensitivity.png)")
    p.add_argument("--samples", type=int, default=500, help="N, samples over one sine period (default 500)")
    p.add_argument("--parameter-set", default="damper-tanh-0A-reference",
                   help="tanh parameter set (default damper-tanh-0A-reference, the paper's 0 A set)")
    p.add_argument("--step-percent", type=float, default=10.0, help="variation step, %% (default 10)")
    p.add_argument("--max-percent", type=float, default=50.0, help="largest variation, %% (default 50)")
    p.add_argument("--amplitude", type=float, default=0.004, help="sine amplitude, m (default 0.004)")
    p.add_argument("--frequency", type=float, default=2.0, help="sine frequency, Hz (default 2)")
    p.add_argument("--current", type=float, default=0.0, help="coil current, A (default 0)")
    p.set_defaults(func=cmd_sensitivity)


__all__ = ["register", "cmd_rig", "cmd_identify", "cmd_sensitivity"]
