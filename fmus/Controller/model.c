/* Controller model: the semi-active control laws of native/physics/control.h behind the generated CONTROLLER
 * variables (the C twin of fmus/Controller/slave.py; contract: native/fmi2/model.h).
 *
 * Every law is a static map of its inputs; the FMU samples them with one sample of computation delay
 * (slave.py): model_step computes the current from the inputs of the communication point and the output
 * holds it until the next step. State: that held current. The continuous skyhook
 * inverts the default 'tanh' damper (control.py SkyhookContinuous._setup reads
 * damper.default_parameters("tanh")); a native FMU has no models/ folder, so those values are compiled in
 * from damper_defaults.h, generated from the same parameter set.
 *
 * Model Exchange: the same law, sampled at time events t0 + k*sample_period (t0 the start time), in
 * two super-dense steps at the same time: the first fmi2NewDiscreteStates puts out the current sampled
 * at k - 1 and asks for another iteration (newDiscreteStatesNeeded); the host propagates it (Damper
 * force -> Vehicle acceleration -> these inputs); the second samples the inputs. So the law sees the
 * body acceleration with the force at the current applied at t_k, as co-simulation's doStep from t_k
 * does with the outputs of t_k, and the output lags one sample as in co-simulation with doStep =
 * sample_period (which ignores sample_period). Discrete state: the held current, the pending one,
 * the samples taken and the phase between the two steps. The sample period is checked in either
 * interface (one refusal whichever the host uses).
 */
#include "model.h"

#include <math.h>
#include <string.h>

#include "control.h"
#include "damper_defaults.h"
#include "pyrepr.h"

static const damper_tanh_params INVERSE_TANH = DAMPER_TANH_DEFAULT_PARAMS;

/* The evolving state (the FMU state's bytes). Co-simulation changes only held. */
typedef struct {
    double held;      /* A: the output, computed by the last step (before it: the law at rest) */
    double pending;   /* A, ME: the law at the last sample, the output from the next sample on */
    double t0;        /* s, ME: the start time, sample 0 */
    double samples;   /* ME: samples taken (an integer) */
    double phase;     /* ME: 1 between the two event iterations of a sample (held updated, inputs not yet sampled) */
} controller_state;

typedef struct {
    control_model law;
    double sample_period;   /* s, ME only */
    controller_state s;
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
    m->sample_period = mc_real(inst, VR_sample_period);
    if (!(m->sample_period > 0.0 && isfinite(m->sample_period))) {
        char text[PYREPR_DOUBLE_SIZE];
        return mc_fail(inst, "controller parameter 'sample_period' must be a positive finite number of s, got %s",
                       pyrepr_double(m->sample_period, text));
    }
    memset(&rest, 0, sizeof rest);
    if (sample(inst, &m->law, &rest, &m->s.held) != MC_OK) return MC_ERROR;
    m->s.pending = m->s.held;
    m->s.t0 = mc_time(inst);
    m->s.samples = 0.0;
    m->s.phase = 0.0;
    return MC_OK;
}

int model_outputs(mc_instance *inst) {
    const controller_model *m = inst->model;
    mc_set_real(inst, VR_current, m->s.held);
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
    m->s.held = current;   /* a refused step keeps the state */
    return MC_OK;
}

void model_free(mc_instance *inst) {
    mc_free(inst, inst->model);
    inst->model = NULL;
}

size_t model_state_size(const mc_instance *inst) {
    const controller_model *m = inst->model;
    return sizeof m->s;
}

void model_state_save(const mc_instance *inst, void *buffer) {
    const controller_model *m = inst->model;
    memcpy(buffer, &m->s, sizeof m->s);
}

int model_state_load(mc_instance *inst, const void *buffer, size_t size) {
    controller_model *m = inst->model;
    controller_state s;
    if (size != sizeof s) return mc_fail(inst, "FMU state of %zu bytes, expected %zu", size, sizeof s);
    memcpy(&s, buffer, sizeof s);
    /* not what any step or sample of this instance makes */
    if (!(s.held >= m->law.i_min && s.held <= m->law.i_max))
        return mc_fail(inst, "FMU state: held current %g A outside [i_min, i_max]", s.held);
    if (!(s.pending >= m->law.i_min && s.pending <= m->law.i_max))
        return mc_fail(inst, "FMU state: pending current %g A outside [i_min, i_max]", s.pending);
    if (!isfinite(s.t0) || !(s.samples >= 0.0 && s.samples < 9007199254740992.0 && s.samples == floor(s.samples)) ||
        !(s.phase == 0.0 || s.phase == 1.0))
        return mc_fail(inst, "FMU state: sample clock (t0 = %g s, %g samples, phase %g) is not one this FMU makes",
                       s.t0, s.samples, s.phase);
    m->s = s;
    return MC_OK;
}

/* ---- Model Exchange */

static double sample_time(const controller_model *m, double k) {
    return m->s.t0 + k * m->sample_period;
}

int model_set_time(mc_instance *inst) {
    (void)inst;
    return MC_OK;
}

/* An event at or (within a millionth of a period) before the next sample time takes the sample: a
 * host reaches the time event we announced, maybe rounded; an event between samples (another FMU's)
 * changes nothing. The sample is two iterations (file comment): held <- pending, then the inputs. */
int model_event_update(mc_instance *inst, int *again) {
    controller_model *m = inst->model;
    double current;
    control_inputs u;
    *again = 0;
    if (m->s.phase == 0.0) {
        if (!(mc_time(inst) >= sample_time(m, m->s.samples) - 1e-6 * m->sample_period)) return MC_OK;
        m->s.held = m->s.pending;
        m->s.phase = 1.0;
        *again = 1;
        return MC_OK;
    }
    u.body_acceleration = mc_real(inst, VR_body_acceleration);
    u.body_velocity = mc_real(inst, VR_body_velocity);
    u.wheel_velocity = mc_real(inst, VR_wheel_velocity);
    u.suspension_deflection = mc_real(inst, VR_suspension_deflection);
    u.suspension_velocity = mc_real(inst, VR_suspension_velocity);
    if (sample(inst, &m->law, &u, &current) != MC_OK) return MC_ERROR;   /* refused: phase 1 stays */
    m->s.pending = current;
    m->s.phase = 0.0;
    /* the next sample after the time reached (a host that skipped samples resumes on the grid) */
    do {
        m->s.samples += 1.0;
    } while (sample_time(m, m->s.samples) <= mc_time(inst) + 1e-6 * m->sample_period);
    return MC_OK;
}

int model_next_time_event(const mc_instance *inst, double *t_next) {
    const controller_model *m = inst->model;
    *t_next = sample_time(m, m->s.samples);
    return 1;
}
