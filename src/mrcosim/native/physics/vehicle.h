/* Quarter car (Meng & Zhou 2019, eq. 10-11): the native flavour of
 * src/mrcosim/physics/vehicle.py, which is the specification:
 *
 *     ms*zs_dd = -ks*(zs - zu) - Fd
 *     mu*zu_dd = -kt*(zu - zr) + ks*(zs - zu) + Fd
 *
 * state x = [zs, vs, zu, vu] (m, m/s, m, m/s) from static equilibrium. One
 * communication step of length h takes n = max(1, ceil(h/max_internal_step -
 * 1e-9)) classical RK4 sub-steps with the road held to first order,
 * zr(t) = zr + zr_dot*t, and the damper force linearised about the step's
 * start, Fd = F + g*((vs - vu) - (vs - vu)_0). The arithmetic follows the
 * Python code operation by operation, so both flavours agree bit for bit
 * where their libm agrees (no libm call is made in a step at all).
 *
 * Pure functions of (state, inputs, parameters); no globals.
 */
#ifndef MRCOSIM_VEHICLE_H
#define MRCOSIM_VEHICLE_H

#include <stddef.h>

#include "support.h"

typedef struct {
    double ms;                 /* sprung mass, kg */
    double mu;                 /* unsprung mass, kg */
    double ks;                 /* suspension stiffness, N/m */
    double kt;                 /* tyre stiffness, N/m */
    double max_internal_step;  /* largest RK4 sub-step, s */
} MrcVehicleParameters;

/* The VEHICLE spec's outputs, in its order. */
enum {
    MRC_VEHICLE_BODY_DISPLACEMENT,
    MRC_VEHICLE_BODY_VELOCITY,
    MRC_VEHICLE_BODY_ACCELERATION,
    MRC_VEHICLE_WHEEL_DISPLACEMENT,
    MRC_VEHICLE_WHEEL_VELOCITY,
    MRC_VEHICLE_SUSPENSION_DEFLECTION,
    MRC_VEHICLE_SUSPENSION_VELOCITY,
    MRC_VEHICLE_TYRE_DEFLECTION,
    MRC_VEHICLE_OUTPUT_COUNT
};

/* QuarterCarParameters.from_dict then QuarterCar's check, with their messages. */
int mrc_vehicle_check_parameters(const MrcVehicleParameters *p, char *message, size_t message_size);

/* Sub-steps one communication step of h s takes; -1 (with a message naming
 * h) when it would pass MAX_SUBSTEPS_PER_STEP or is not a number. */
long mrc_vehicle_substeps(const MrcVehicleParameters *p, double h, char *message, size_t message_size);

/* vehicle.derivative: dx/dt of eq. 10-11 at road height zr and damper force (what QuarterCar.step
 * integrates, and Model Exchange's derivatives). */
void mrc_vehicle_derivative(const double x[4], const MrcVehicleParameters *p, double zr, double damper_force,
                            double dx[4]);

/* QuarterCar.step: advance x over h. x is left untouched on failure. */
int mrc_vehicle_step(double x[4], const MrcVehicleParameters *p, double h, double zr, double zr_dot,
                     double damper_force, double force_velocity_gradient, char *message, size_t message_size);

/* QuarterCar.outputs for the current state and inputs. */
void mrc_vehicle_outputs(const double x[4], const MrcVehicleParameters *p, double zr, double damper_force,
                         double out[MRC_VEHICLE_OUTPUT_COUNT]);

#endif
