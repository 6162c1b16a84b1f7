/* Vehicle model: the quarter car of native/physics/vehicle.h behind the generated VEHICLE variables (the
 * C twin of fmus/Vehicle/slave.py; contract: native/fmi2/model.h).
 *
 * State: x = [zs, vs, zu, vu]. It starts from the outputs body_displacement, body_velocity,
 * wheel_displacement and wheel_velocity (initial="exact", settable before initialization as FMI 2.0
 * allows; start 0, the Python flavour's fixed start). Parameters are read by model_setup, not state.
 * Model Exchange: the same x is the state vector; its derivative is vehicle.derivative (eq. 10-11) with
 * the road_height and damper_force inputs as they are (no road hold, no force linearisation: those
 * approximate the inputs within a co-simulation step, which an ME host does not need).
 */
#include "model.h"

#include <string.h>

#include "vehicle.h"

/* the sub-step bound of support.h is that of mrcosim.physics.limits (generated into model_vars.h) */
typedef char max_substeps_is_limits_py[(MAX_SUBSTEPS_PER_STEP == MC_LIMIT_MAX_SUBSTEPS_PER_STEP) ? 1 : -1];

typedef struct {
    MrcVehicleParameters p;
    double x[4];
} vehicle_model;

int model_setup(mc_instance *inst) {
    char error[MRC_MESSAGE_SIZE];
    vehicle_model *m = mc_alloc(inst, 1, sizeof *m);
    if (!m) return mc_fail(inst, "out of memory");
    inst->model = m;
    m->p.ms = mc_real(inst, VR_ms);
    m->p.mu = mc_real(inst, VR_mu);
    m->p.ks = mc_real(inst, VR_ks);
    m->p.kt = mc_real(inst, VR_kt);
    m->p.max_internal_step = mc_real(inst, VR_max_internal_step);
    if (mrc_vehicle_check_parameters(&m->p, error, sizeof error) != 0) return mc_fail(inst, "%s", error);
    m->x[0] = mc_real(inst, VR_body_displacement);
    m->x[1] = mc_real(inst, VR_body_velocity);
    m->x[2] = mc_real(inst, VR_wheel_displacement);
    m->x[3] = mc_real(inst, VR_wheel_velocity);
    return MC_OK;
}

int model_outputs(mc_instance *inst) {
    static const int vr[MRC_VEHICLE_OUTPUT_COUNT] = {
        VR_body_displacement, VR_body_velocity, VR_body_acceleration, VR_wheel_displacement,
        VR_wheel_velocity, VR_suspension_deflection, VR_suspension_velocity, VR_tyre_deflection};
    const vehicle_model *m = inst->model;
    double out[MRC_VEHICLE_OUTPUT_COUNT];
    int k;
    mrc_vehicle_outputs(m->x, &m->p, mc_real(inst, VR_road_height), mc_real(inst, VR_damper_force), out);
    for (k = 0; k < MRC_VEHICLE_OUTPUT_COUNT; k++) mc_set_real(inst, vr[k], out[k]);
    return MC_OK;
}

int model_step(mc_instance *inst, double t, double h) {
    vehicle_model *m = inst->model;
    char error[MRC_MESSAGE_SIZE];
    (void)t;
    if (mrc_vehicle_step(m->x, &m->p, h, mc_real(inst, VR_road_height), mc_real(inst, VR_road_velocity),
                         mc_real(inst, VR_damper_force), mc_real(inst, VR_damper_force_velocity_gradient),
                         error, sizeof error) != 0)
        return mc_fail(inst, "%s", error);
    return MC_OK;
}

void model_free(mc_instance *inst) {
    mc_free(inst, inst->model);
    inst->model = NULL;
}

size_t model_state_size(const mc_instance *inst) {
    (void)inst;
    return sizeof(double[4]);
}

void model_state_save(const mc_instance *inst, void *buffer) {
    const vehicle_model *m = inst->model;
    memcpy(buffer, m->x, sizeof m->x);
}

int model_state_load(mc_instance *inst, const void *buffer, size_t size) {
    vehicle_model *m = inst->model;
    if (size != sizeof m->x) return mc_fail(inst, "FMU state of %zu bytes, expected %zu", size, sizeof m->x);
    memcpy(m->x, buffer, sizeof m->x);
    return MC_OK;
}

void model_get_states(const mc_instance *inst, double *x) {
    const vehicle_model *m = inst->model;
    memcpy(x, m->x, sizeof m->x);
}

void model_set_states(mc_instance *inst, const double *x) {
    vehicle_model *m = inst->model;
    memcpy(m->x, x, sizeof m->x);
}

int model_derivatives(mc_instance *inst, double *dx) {
    const vehicle_model *m = inst->model;
    mrc_vehicle_derivative(m->x, &m->p, mc_real(inst, VR_road_height), mc_real(inst, VR_damper_force), dx);
    return MC_OK;
}

int model_set_time(mc_instance *inst) {
    (void)inst;   /* autonomous: time enters through the inputs */
    return MC_OK;
}

int model_event_update(mc_instance *inst, int *again) {
    *again = 0;
    (void)inst;
    return MC_OK;
}

int model_next_time_event(const mc_instance *inst, double *t_next) {
    (void)inst, (void)t_next;
    return 0;
}
