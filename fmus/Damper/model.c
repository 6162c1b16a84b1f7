/* Damper model: the MR damper models of native/physics/damper.h behind the generated DAMPER variables
 * (the C twin of fmus/Damper/slave.py; contract: native/fmi2/model.h).
 *
 * State: the damper's internal states (Bouc-Wen z, y, u; the lag's i_eff) and whether the clamp warning
 * was logged. Parameters are parsed into the damper model by model_setup, not state.
 *
 * Model Exchange: the state vector is the spec's maximum [bouc_wen.z, bouc_wen.y, bouc_wen.u, lag.i_eff]
 * (MODEL_N_CONTINUOUS_STATES = 4); a variant's own states (damper_n_states: [z, y, u] and/or [i_eff])
 * sit in their slots, the unused slots read 0 with derivative 0. The derivative is damper_derivative,
 * what damper_advance integrates in co-simulation, at the clamped current.
 */
#include "model.h"

#include <math.h>
#include <string.h>

#include "damper.h"
#include "pyrepr.h"

typedef struct {
    double state[DAMPER_MAX_STATES];
    int clamp_logged; /* the clamp warning is logged once per instance, as in the Python slave */
} damper_dynamic;

typedef struct {
    damper_model damper;
    double current_max;       /* A */
    double max_internal_step; /* s */
    damper_dynamic dyn;
} damper_fmu;

static void read_parameters(const mc_instance *inst, damper_params *p) {
    static const int c0[3] = {VR_tanh_c0_0, VR_tanh_c0_1, VR_tanh_c0_2};
    static const int k0[3] = {VR_tanh_k0_0, VR_tanh_k0_1, VR_tanh_k0_2};
    static const int alpha[3] = {VR_tanh_alpha_0, VR_tanh_alpha_1, VR_tanh_alpha_2};
    static const int nu[3] = {VR_tanh_nu_0, VR_tanh_nu_1, VR_tanh_nu_2};
    static const int bc0[3] = {VR_bingham_c0_0, VR_bingham_c0_1, VR_bingham_c0_2};
    static const int bfc[3] = {VR_bingham_fc_0, VR_bingham_fc_1, VR_bingham_fc_2};
    damper_bouc_wen_params *bw = &p->bouc_wen;
    for (int k = 0; k < 3; k++) {
        p->tanh.c0[k] = mc_real(inst, c0[k]);
        p->tanh.k0[k] = mc_real(inst, k0[k]);
        p->tanh.alpha[k] = mc_real(inst, alpha[k]);
        p->tanh.nu[k] = mc_real(inst, nu[k]);
        p->bingham.c0[k] = mc_real(inst, bc0[k]);
        p->bingham.fc[k] = mc_real(inst, bfc[k]);
    }
    p->tanh.beta = mc_real(inst, VR_tanh_beta);
    p->tanh.f0 = mc_real(inst, VR_tanh_f0);
    p->tanh.sign_smoothing = mc_real(inst, VR_tanh_sign_smoothing);
    bw->c0a = mc_real(inst, VR_bouc_wen_c0a);
    bw->c0b = mc_real(inst, VR_bouc_wen_c0b);
    bw->k0 = mc_real(inst, VR_bouc_wen_k0);
    bw->c1a = mc_real(inst, VR_bouc_wen_c1a);
    bw->c1b = mc_real(inst, VR_bouc_wen_c1b);
    bw->k1 = mc_real(inst, VR_bouc_wen_k1);
    bw->x0 = mc_real(inst, VR_bouc_wen_x0);
    bw->alpha_a = mc_real(inst, VR_bouc_wen_alpha_a);
    bw->alpha_b = mc_real(inst, VR_bouc_wen_alpha_b);
    bw->gamma = mc_real(inst, VR_bouc_wen_gamma);
    bw->beta = mc_real(inst, VR_bouc_wen_beta);
    bw->A = mc_real(inst, VR_bouc_wen_A);
    bw->n = mc_real(inst, VR_bouc_wen_n);
    bw->eta = mc_real(inst, VR_bouc_wen_eta);
    bw->volts_per_amp = mc_real(inst, VR_bouc_wen_volts_per_amp);
    p->bingham.f0 = mc_real(inst, VR_bingham_f0);
    p->bingham.sign_smoothing = mc_real(inst, VR_bingham_sign_smoothing);
    p->linear.c = mc_real(inst, VR_linear_c);
    p->lag_time_constant = mc_real(inst, VR_lag_time_constant);
}

/* The commanded current clamped to [0, current_max]; the first clamp of an instance is logged. */
static double clamped(const mc_instance *inst, damper_fmu *m, double current, double t) {
    double value = damper_clamp_current(current, m->current_max);
    if (value != current && !m->dyn.clamp_logged) {
        char text[PYREPR_DOUBLE_SIZE], top[PYREPR_DOUBLE_SIZE];
        m->dyn.clamp_logged = 1;
        mc_log(inst, MC_LOG_WARNING, "current %s A at t = %.9g s is outside [0, %s] A and is clamped (logged once)",
               pyrepr_double(current, text), t, pyrepr_double(m->current_max, top));
    }
    return value;
}

int model_setup(mc_instance *inst) {
    char text[PYREPR_DOUBLE_SIZE], error[MC_MESSAGE_SIZE];
    damper_params p;
    damper_fmu *m = mc_alloc(inst, 1, sizeof *m);
    if (!m) return mc_fail(inst, "out of memory");
    inst->model = m;
    m->current_max = mc_real(inst, VR_current_max);
    if (!(m->current_max > 0.0 && isfinite(m->current_max)))
        return mc_fail(inst, "damper parameter 'current_max' must be > 0 A, got %s", pyrepr_double(m->current_max, text));
    m->max_internal_step = mc_real(inst, VR_max_internal_step);
    if (!(m->max_internal_step > 0.0))
        return mc_fail(inst, "damper parameter 'max_internal_step' must be > 0 s, got %s",
                       pyrepr_double(m->max_internal_step, text));
    memset(&p, 0, sizeof p);
    if (damper_variant_from_name(mc_choice(inst, VR_variant), &p.variant, error, sizeof error) != 0)
        return mc_fail(inst, "%s", error);
    read_parameters(inst, &p);
    if (damper_init(&m->damper, &p, error, sizeof error) != 0) return mc_fail(inst, "%s", error);
    damper_initial_state(&m->damper, mc_real(inst, VR_suspension_deflection), clamped(inst, m, 0.0, mc_time(inst)),
                         m->dyn.state);
    return MC_OK;
}

int model_outputs(mc_instance *inst) {
    damper_fmu *m = inst->model;
    char error[MC_MESSAGE_SIZE];
    double x = mc_real(inst, VR_suspension_deflection), v = mc_real(inst, VR_suspension_velocity);
    double current = clamped(inst, m, mc_real(inst, VR_current), mc_time(inst));
    double force = damper_force(&m->damper, m->dyn.state, x, v, current);
    if (damper_check_force(&m->damper, force, x, v, current, error, sizeof error) != 0)
        return mc_fail(inst, "%s", error);
    mc_set_real(inst, VR_damper_force, force);
    mc_set_real(inst, VR_damper_force_velocity_gradient,
                damper_force_velocity_gradient(&m->damper, m->dyn.state, x, v, current));
    mc_set_real(inst, VR_applied_current, damper_effective_current(&m->damper, m->dyn.state, current));
    return MC_OK;
}

int model_step(mc_instance *inst, double t, double h) {
    damper_fmu *m = inst->model;
    char error[MC_MESSAGE_SIZE];
    long count;
    double x0, v, current;
    if (damper_n_states(&m->damper) == 0) return MC_OK;
    x0 = mc_real(inst, VR_suspension_deflection);
    v = mc_real(inst, VR_suspension_velocity);
    current = clamped(inst, m, mc_real(inst, VR_current), t);
    if (damper_substeps(h, m->max_internal_step, (long)MC_LIMIT_MAX_SUBSTEPS_PER_STEP, &count, error, sizeof error))
        return mc_fail(inst, "%s", error);
    damper_advance(&m->damper, m->dyn.state, x0, v, current, h, count);
    return MC_OK;
}

void model_free(mc_instance *inst) {
    mc_free(inst, inst->model);
    inst->model = NULL;
}

size_t model_state_size(const mc_instance *inst) {
    (void)inst;
    return sizeof(damper_dynamic);
}

void model_state_save(const mc_instance *inst, void *buffer) {
    const damper_fmu *m = inst->model;
    memcpy(buffer, &m->dyn, sizeof m->dyn);
}

int model_state_load(mc_instance *inst, const void *buffer, size_t size) {
    damper_fmu *m = inst->model;
    if (size != sizeof m->dyn) return mc_fail(inst, "FMU state of %zu bytes, expected %zu", size, sizeof m->dyn);
    memcpy(&m->dyn, buffer, sizeof m->dyn);
    return MC_OK;
}

/* Slot k of the ME state vector -> index in dyn.state, or -1 when the variant has no such state. */
static int state_index(const damper_model *d, int slot) {
    if (slot < 3) return d->inner_states == 3 ? slot : -1;
    return d->lagged ? d->inner_states : -1;
}

typedef char me_state_slots_are_the_specs[(MODEL_N_CONTINUOUS_STATES == 4 && DAMPER_MAX_STATES == 4) ? 1 : -1];

void model_get_states(const mc_instance *inst, double *x) {
    const damper_fmu *m = inst->model;
    for (int k = 0; k < MODEL_N_CONTINUOUS_STATES; k++) {
        int i = state_index(&m->damper, k);
        x[k] = i < 0 ? 0.0 : m->dyn.state[i];
    }
}

void model_set_states(mc_instance *inst, const double *x) {
    damper_fmu *m = inst->model;
    for (int k = 0; k < MODEL_N_CONTINUOUS_STATES; k++) {
        int i = state_index(&m->damper, k);
        if (i >= 0) m->dyn.state[i] = x[k];
    }
}

int model_derivatives(mc_instance *inst, double *dx) {
    damper_fmu *m = inst->model;
    double ds[DAMPER_MAX_STATES];
    double x = mc_real(inst, VR_suspension_deflection), v = mc_real(inst, VR_suspension_velocity);
    double current = clamped(inst, m, mc_real(inst, VR_current), mc_time(inst));
    if (damper_n_states(&m->damper) > 0) damper_derivative(&m->damper, m->dyn.state, x, v, current, ds);
    for (int k = 0; k < MODEL_N_CONTINUOUS_STATES; k++) {
        int i = state_index(&m->damper, k);
        dx[k] = i < 0 ? 0.0 : ds[i];
    }
    return MC_OK;
}

int model_set_time(mc_instance *inst) {
    (void)inst;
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
