/* Controller model: the semi-active control laws of native/physics/control.h behind the generated CONTROLLER
 * variables (the C twin of fmus/Controller/slave.py; contract: native/fmi2/model.h).
 *
 * Every law is a static map of the inputs at the communication point: no state. The continuous skyhook
 * inverts the default 'tanh' damper (control.py SkyhookContinuous._setup reads
 * damper.default_parameters("tanh")); a native FMU has no models/ folder, so those values are compiled in
 * from damper_defaults.h, generated from the same parameter set.
 */
#include "model.h"

#include <string.h>

#include "control.h"
#include "damper_defaults.h"

static const damper_tanh_params INVERSE_TANH = DAMPER_TANH_DEFAULT_PARAMS;

int model_setup(mc_instance *inst) {
    char error[MC_MESSAGE_SIZE];
    control_params p;
    control_model *m = mc_alloc(inst, 1, sizeof *m);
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
    if (control_init(m, &p, error, sizeof error) != 0) return mc_fail(inst, "%s", error);
    return MC_OK;
}

int model_outputs(mc_instance *inst) {
    const control_model *m = inst->model;
    char error[MC_MESSAGE_SIZE];
    double current;
    control_inputs u;
    u.body_acceleration = mc_real(inst, VR_body_acceleration);
    u.body_velocity = mc_real(inst, VR_body_velocity);
    u.wheel_velocity = mc_real(inst, VR_wheel_velocity);
    u.suspension_deflection = mc_real(inst, VR_suspension_deflection);
    u.suspension_velocity = mc_real(inst, VR_suspension_velocity);
    if (control_check_inputs(&u, error, sizeof error) != 0 || control_current(m, &u, &current, error, sizeof error) != 0)
        return mc_fail(inst, "%s", error);
    mc_set_real(inst, VR_current, current);
    return MC_OK;
}

int model_step(mc_instance *inst, double t, double h) {
    (void)inst, (void)t, (void)h;   /* a static map of the inputs at the communication point */
    return MC_OK;
}

void model_free(mc_instance *inst) {
    mc_free(inst, inst->model);
    inst->model = NULL;
}

size_t model_state_size(const mc_instance *inst) {
    (void)inst;
    return 0;
}

void model_state_save(const mc_instance *inst, void *buffer) {
    (void)inst, (void)buffer;
}

int model_state_load(mc_instance *inst, const void *buffer, size_t size) {
    (void)buffer;
    if (size != 0) return mc_fail(inst, "FMU state of %zu bytes, expected 0 (the controller has no state)", size);
    return MC_OK;
}
