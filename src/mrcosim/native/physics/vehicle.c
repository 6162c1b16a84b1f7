/* See vehicle.h. Each expression is written as vehicle.py evaluates it (left
 * to right, the same grouping): derivative(), rk4_step(), QuarterCar.step. */
#include "vehicle.h"

#include <math.h>

int mrc_vehicle_check_parameters(const MrcVehicleParameters *p, char *message, size_t size)
{
    const char *names[4] = {"ms", "mu", "ks", "kt"};
    double values[4];
    char repr[64];
    int i;
    values[0] = p->ms;
    values[1] = p->mu;
    values[2] = p->ks;
    values[3] = p->kt;
    for (i = 0; i < 4; i++) {
        if (!isfinite(values[i]) || values[i] <= 0.0) {
            mrc_repr_double(repr, sizeof repr, values[i]);
            mrc_format(message, size, "vehicle parameter '%s' must be a positive finite number, got %s",
                       names[i], repr);
            return -1;
        }
    }
    if (!(p->max_internal_step > 0.0 && isfinite(p->max_internal_step))) {
        mrc_repr_double(repr, sizeof repr, p->max_internal_step);
        mrc_format(message, size, "vehicle parameter 'max_internal_step' must be > 0 s, got %s", repr);
        return -1;
    }
    return 0;
}

long mrc_vehicle_substeps(const MrcVehicleParameters *p, double h, char *message, size_t size)
{
    double q = h / p->max_internal_step - 1e-9, n;
    if (!(q <= (double)MAX_SUBSTEPS_PER_STEP)) {
        char hr[64], sr[64];
        mrc_repr_double(hr, sizeof hr, h);
        mrc_repr_double(sr, sizeof sr, p->max_internal_step);
        mrc_format(message, size, "communication step h = %s s needs more than MAX_SUBSTEPS_PER_STEP = %ld "
                   "RK4 sub-steps of max_internal_step = %s s", hr, (long)MAX_SUBSTEPS_PER_STEP, sr);
        return -1;
    }
    n = ceil(q);
    return n < 1.0 ? 1L : (long)n;
}

typedef struct {
    const MrcVehicleParameters *p;
    double zr, zr_dot, damper_force, gradient, zd0, t_offset;
} StepInputs;

void mrc_vehicle_derivative(const double x[4], const MrcVehicleParameters *p, double zr, double damper_force,
                            double dx[4])
{
    double fs = p->ks * (x[0] - x[2]) + damper_force;
    dx[0] = x[1];
    dx[1] = -fs / p->ms;
    dx[2] = x[3];
    dx[3] = (fs - p->kt * (x[2] - zr)) / p->mu;
}

/* the closure f(t_local, x) of QuarterCar.step around derivative() */
static void f(const StepInputs *in, double t_local, const double x[4], double dx[4])
{
    double t = in->t_offset + t_local;
    double force = in->damper_force + in->gradient * ((x[1] - x[3]) - in->zd0);
    double zr = in->zr + in->zr_dot * t;
    mrc_vehicle_derivative(x, in->p, zr, force, dx);
}

static void rk4_step(double x[4], double h, const StepInputs *in)
{
    double k1[4], k2[4], k3[4], k4[4], y[4];
    int i;
    f(in, 0.0, x, k1);
    for (i = 0; i < 4; i++)
        y[i] = x[i] + 0.5 * h * k1[i];
    f(in, 0.5 * h, y, k2);
    for (i = 0; i < 4; i++)
        y[i] = x[i] + 0.5 * h * k2[i];
    f(in, 0.5 * h, y, k3);
    for (i = 0; i < 4; i++)
        y[i] = x[i] + h * k3[i];
    f(in, h, y, k4);
    for (i = 0; i < 4; i++)
        x[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

int mrc_vehicle_step(double x[4], const MrcVehicleParameters *p, double h, double zr, double zr_dot,
                     double damper_force, double force_velocity_gradient, char *message, size_t size)
{
    long n = mrc_vehicle_substeps(p, h, message, size), i;
    double sub;
    StepInputs in;
    if (n < 0)
        return -1;
    sub = h / (double)n;
    in.p = p;
    in.zr = zr;
    in.zr_dot = zr_dot;
    in.damper_force = damper_force;
    in.gradient = force_velocity_gradient;
    in.zd0 = x[1] - x[3];
    for (i = 0; i < n; i++) {
        in.t_offset = (double)i * sub;
        rk4_step(x, sub, &in);
    }
    return 0;
}

void mrc_vehicle_outputs(const double x[4], const MrcVehicleParameters *p, double zr, double damper_force,
                         double out[MRC_VEHICLE_OUTPUT_COUNT])
{
    out[MRC_VEHICLE_BODY_DISPLACEMENT] = x[0];
    out[MRC_VEHICLE_BODY_VELOCITY] = x[1];
    out[MRC_VEHICLE_BODY_ACCELERATION] = -(p->ks * (x[0] - x[2]) + damper_force) / p->ms;
    out[MRC_VEHICLE_WHEEL_DISPLACEMENT] = x[2];
    out[MRC_VEHICLE_WHEEL_VELOCITY] = x[3];
    out[MRC_VEHICLE_SUSPENSION_DEFLECTION] = x[0] - x[2];
    out[MRC_VEHICLE_SUSPENSION_VELOCITY] = x[1] - x[3];
    out[MRC_VEHICLE_TYRE_DEFLECTION] = x[2] - zr;
}
