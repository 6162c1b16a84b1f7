/* bench_monolith.c: the quarter-car loop (Road, Vehicle, Damper, Controller) as ONE C program over the
 * native physics (src/mrcosim/native/physics/), no FMI: the speed limit the co-simulation is measured
 * against in tools/bench_fmus.py, which generates bench_parameters.h (every parameter's default from
 * mrcosim.spec) and compiles this file with the host cc.
 *
 * One 1 ms step, in the order of a Gauss-Seidel co-simulation pass: road height and velocity at t,
 * the Vehicle's outputs (with the previous damper force), the Controller's current, the Damper's
 * force and force-velocity gradient (its state advanced over the step with the relative motion
 * held), then the Vehicle's RK4 sub-steps with that force linearised. The checksum is the sum of
 * the squared body acceleration (m^2/s^4), which keeps the work live. A speed limit, not a physics
 * reference: the parity tests and mrcosim.reference are that.
 *
 * usage: bench_monolith CONTROLLER_VARIANT DAMPER_VARIANT STEPS REPEATS
 * prints: us_per_step checksum   (best of REPEATS runs of STEPS steps; the checksum keeps the work live)
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "control.h"
#include "damper.h"
#include "damper_defaults.h"
#include "road.h"
#include "vehicle.h"

#include "bench_parameters.h"

static void *bench_alloc(void *context, size_t n, size_t size) { (void)context; return calloc(n, size); }
static void bench_free(void *context, void *p) { (void)context; free(p); }

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

#define FAIL(what) do { fprintf(stderr, "%s: %s\n", what, message); return 1; } while (0)

int main(int argc, char **argv) {
    char message[MRC_MESSAGE_SIZE];
    const double h = 1e-3;
    long steps, repeats;
    double best = INFINITY, checksum = 0.0;
    MrcRoadParameters rp;
    MrcVehicleParameters vp;
    damper_params dp;
    control_params cp;
    damper_model damper;
    control_model controller;
    MrcAllocator allocator;
    if (argc != 5) { fprintf(stderr, "usage: bench_monolith CONTROLLER_VARIANT DAMPER_VARIANT STEPS REPEATS\n"); return 2; }
    steps = atol(argv[3]);
    repeats = atol(argv[4]);

    mrc_road_default_parameters(&rp);
    rp.roughness_class = "C";
    vp.ms = P_Vehicle_ms; vp.mu = P_Vehicle_mu; vp.ks = P_Vehicle_ks; vp.kt = P_Vehicle_kt;
    vp.max_internal_step = P_Vehicle_max_internal_step;
    if (mrc_vehicle_check_parameters(&vp, message, sizeof message)) FAIL("vehicle");

    memset(&dp, 0, sizeof dp);
    if (damper_variant_from_name(argv[2], &dp.variant, message, sizeof message)) FAIL("damper");
    BENCH_FILL_DAMPER(dp);
    if (damper_init(&damper, &dp, message, sizeof message)) FAIL("damper");

    memset(&cp, 0, sizeof cp);
    if (control_variant_from_name(argv[1], &cp.variant, message, sizeof message)) FAIL("controller");
    BENCH_FILL_CONTROLLER(cp);
    cp.inverse.variant = DAMPER_TANH;
    {
        static const damper_tanh_params inverse = DAMPER_TANH_DEFAULT_PARAMS;
        cp.inverse.tanh = inverse;
    }
    cp.inverse.lag_time_constant = DAMPER_TANH_DEFAULT_LAG_TIME_CONSTANT;
    if (control_init(&controller, &cp, message, sizeof message)) FAIL("controller");
    allocator.allocate = bench_alloc;
    allocator.release = bench_free;
    allocator.context = NULL;

    for (long r = 0; r < repeats; r++) {
        MrcRoad road;
        double x[4] = {0.0, 0.0, 0.0, 0.0}, state[DAMPER_MAX_STATES] = {0.0}, out[MRC_VEHICLE_OUTPUT_COUNT];
        long substeps;
        double start;
        if (mrc_road_init(&road, &rp, &allocator, message, sizeof message)) FAIL("road");
        if (damper_substeps(h, P_Damper_max_internal_step, 1000000L, &substeps, message, sizeof message))
            FAIL("damper");
        damper_initial_state(&damper, 0.0, 0.0, state);
        double force = 0.0;   /* the damper force of the previous step: the Vehicle's feedthrough input */
        checksum = 0.0;
        start = now();
        for (long k = 0; k < steps; k++) {
            double t = k * h, zr, zr_dot, current, applied, gradient;
            control_inputs u;
            if (mrc_road_height_at(&road, t, &zr, message, sizeof message) ||
                mrc_road_velocity_at(&road, t, &zr_dot, message, sizeof message)) FAIL("road");
            mrc_vehicle_outputs(x, &vp, zr, force, out);
            u.body_acceleration = out[MRC_VEHICLE_BODY_ACCELERATION];
            u.body_velocity = out[MRC_VEHICLE_BODY_VELOCITY];
            u.wheel_velocity = out[MRC_VEHICLE_WHEEL_VELOCITY];
            u.suspension_deflection = out[MRC_VEHICLE_SUSPENSION_DEFLECTION];
            u.suspension_velocity = out[MRC_VEHICLE_SUSPENSION_VELOCITY];
            if (control_current(&controller, &u, &current, message, sizeof message)) FAIL("controller");
            applied = damper_clamp_current(current, P_Damper_current_max);
            force = damper_force(&damper, state, u.suspension_deflection, u.suspension_velocity, applied);
            gradient = damper_force_velocity_gradient(&damper, state, u.suspension_deflection,
                                                      u.suspension_velocity, applied);
            damper_advance(&damper, state, u.suspension_deflection, u.suspension_velocity, applied, h, substeps);
            if (mrc_vehicle_step(x, &vp, h, zr, zr_dot, force, gradient, message, sizeof message)) FAIL("vehicle");
            checksum += out[MRC_VEHICLE_BODY_ACCELERATION] * out[MRC_VEHICLE_BODY_ACCELERATION];
        }
        {
            double elapsed = now() - start;
            if (elapsed < best) best = elapsed;
        }
        mrc_road_free(&road);
    }
    printf("%.6f %.17g\n", best / steps * 1e6, checksum);
    return 0;
}
