/* Controller model: the semi-active control laws of native/physics/control.h behind the generated CONTROLLER
 * variables (the C twin of fmus/Controller/slave.py; contract: native/fmi2/model.h).
 *
 * Every law is a static map of its inputs; the FMU samples them with one sample of computation delay
 * (slave.py): model_step computes the current from the inputs of the communication point and the output
 * holds it until the next step. State: that held current. The continuous skyhook
 * inverts the default 'tanh' damper (control.py SkyhookContinuous._setup reads
 * damper.default_parameters("tanh")); a native FMU has no models/ folder, so those values are compiled in
 * from damper_defaults.h, generated from the same parameter set.
 */
#include "model.h"

#include <string.h>

#include "control.h"
#include "damper_defaults.h"

static const damper_tanh_params INVERSE_TANH = DAMPER_TANH_DEFAULT_PARAMS;

typedef struct {
    control_model law;
    double held;   /* A: the output, computed by the last step (before it: the law at rest) */
} controller_model;

static int sample(mc_instance *inst, const control_model *law, const control_inputs *u, double *current) {
    char error[MC_MESSAGE_SIZE];
    if (control_check_inputs(u, error, sizeof error) != 0 || control_current(law, u, current, error, sizeof error) != 0)
        return mc_fail(inst, "%s", error);
    return MC_OK;
}

int model_setup(mc_instance *inst) {
    char error[MC_MESSAGE_SIZE];
    control_params p;
    control_inputs rest;   /* slave.py _AT_REST: every input at its start value, 0 */
    controller_model *m = mc_alloc(inst, 1, sizeof *m);
    if (!m) return mc_fail(inst, "out of memory");
    inst->model = m;
    memset(&p, 0, sizeof p);
    if (control_variant_from_name(mc_choice(inst, VR_variant), &p.variant, error, sizeof error) != 0)
        return mc_fail(inst, "%s", error);
    p.i_min = mc_real(inst, VR_i_min);
    p.i_max = mc_real(inst, VR_i_max);
    p.passive_current = mc_real(inst, VR_passive_current);
    p.fuzzy_k_velocity = mc_real(inst, VR_fuzzy_k_velocity);
    p.fuzzy_k_acceleration = mc_real(inst, VR_fuzzy_k_acceleration);
    p.fuzzy_rule_pb_pb = mc_choice(inst, VR_fuzzy_rule_pb_pb);
    p.fuzzy_output_gain = mc_real(inst, VR_fuzzy_output_gain);
    p.improved_fuzzy_k_velocity = mc_real(inst, VR_improved_fuzzy_k_velocity);
    p.improved_fuzzy_k_acceleration = mc_real(inst, VR_improved_fuzzy_k_acceleration);
    p.improved_fuzzy_kc_min = mc_real(inst, VR_improved_fuzzy_kc_min);
    p.improved_fuzzy_kc_max = mc_real(inst, VR_improved_fuzzy_kc_max);
    p.skyhook_c_sky = mc_real(inst, VR_skyhook_c_sky);
    p.skyhook_tolerance = mc_real(inst, VR_skyhook_tolerance);
    p.hybrid_weight = mc_real(inst, VR_hybrid_weight);
    p.sh_add_alpha = mc_real(inst, VR_sh_add_alpha);
    p.inverse.variant = DAMPER_TANH;
    p.inverse.tanh = INVERSE_TANH;
    p.inverse.lag_time_constant = DAMPER_TANH_DEFAULT_LAG_TIME_CONSTANT;
    if (control_init(&m->law, &p, error, sizeof error) != 0) return mc_fail(inst, "%s", error);
    memset(&rest, 0, sizeof rest);
    return sample(inst, &m->law, &rest, &m->held);
}

int model_outputs(mc_instance *inst) {
    const controller_model *m = inst->model;
    mc_set_real(inst, VR_current, m->held);
    return MC_OK;
}

int model_step(mc_instance *inst, double t, double h) {
    controller_model *m = inst->model;
    double current;
    control_inputs u;
    (void)t, (void)h;
    u.body_acceleration = mc_real(inst, VR_body_acceleration);
    u.body_velocity = mc_real(inst, VR_body_velocity);
    u.wheel_velocity = mc_real(inst, VR_wheel_velocity);
    u.suspension_deflection = mc_real(inst, VR_suspension_deflection);
    u.suspension_velocity = mc_real(inst, VR_suspension_velocity);
    if (sample(inst, &m->law, &u, &current) != MC_OK) return MC_ERROR;
    m->held = current;   /* a refused step keeps the state */
    return MC_OK;
}

void model_free(mc_instance *inst) {
    mc_free(inst, inst->model);
    inst->model = NULL;
}

size_t model_state_size(const mc_instance *inst) {
    const controller_model *m = inst->model;
    return sizeof m->held;
}

void model_state_save(const mc_instance *inst, void *buffer) {
    const controller_model *m = inst->model;
    memcpy(buffer, &m->held, sizeof m->held);
}

int model_state_load(mc_instance *inst, const void *buffer, size_t size) {
    controller_model *m = inst->model;
    double held;
    if (size != sizeof held) return mc_fail(inst, "FMU state of %zu bytes, expected %zu", size, sizeof held);
    memcpy(&held, buffer, sizeof held);
    if (!(held >= m->law.i_min && held <= m->law.i_max))   /* not what any step of this instance makes */
        return mc_fail(inst, "FMU state: held current %g A outside [i_min, i_max]", held);
    m->held = held;
    return MC_OK;
}
