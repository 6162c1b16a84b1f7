/* Actuator model: the damper test machine of native/physics/actuator.h behind the generated ACTUATOR
 * variables (the C twin of fmus/Actuator/slave.py; contract: native/fmi2/model.h).
 *
 * State: the time t the outputs are for (the Python slave's self.t). The current levels are parsed
 * parameters, rebuilt by model_setup, not state.
 *
 * Model Exchange: a function of time without continuous states; t follows the host's time
 * (fmi2SetTime), and a time event marks each change of current level, at k*level_duration (the
 * level index is int(t/level_duration + 1e-9), so the level changes 1e-9 level durations before the
 * event: the host integrates that sliver with the new level).
 */
#include "model.h"

#include <math.h>
#include <string.h>

#include "actuator.h"

typedef struct {
    actuator machine;
    double t;   /* s: time of the outputs */
} actuator_model;

int model_setup(mc_instance *inst) {
    const char *currents = mc_string(inst, VR_currents);
    size_t n = actuator_count_levels(currents);
    actuator_model *m = mc_alloc(inst, 1, sizeof *m);
    double *levels = mc_alloc(inst, n ? n : 1, sizeof *levels);
    if (!m || !levels) {
        mc_free(inst, m);
        mc_free(inst, levels);
        return mc_fail(inst, "out of memory");
    }
    inst->model = m;
    m->machine.levels = levels;   /* owned from here: model_free releases it even if validation fails */
    char error[MC_MESSAGE_SIZE];
    if (actuator_init(&m->machine, mc_real(inst, VR_amplitude), mc_real(inst, VR_frequency),
                      (long)mc_integer(inst, VR_cycles_per_level), currents, levels, error, sizeof error) != 0)
        return mc_fail(inst, "%s", error);
    m->t = mc_time(inst);
    return MC_OK;
}

int model_outputs(mc_instance *inst) {
    const actuator_model *m = inst->model;
    mc_set_real(inst, VR_suspension_deflection, actuator_displacement(&m->machine, m->t));
    mc_set_real(inst, VR_suspension_velocity, actuator_velocity(&m->machine, m->t));
    mc_set_real(inst, VR_current, actuator_current(&m->machine, m->t));
    return MC_OK;
}

int model_step(mc_instance *inst, double t, double h) {
    actuator_model *m = inst->model;
    m->t = t + h;
    return MC_OK;
}

void model_free(mc_instance *inst) {
    actuator_model *m = inst->model;
    if (!m) return;
    mc_free(inst, (void *)m->machine.levels);
    mc_free(inst, m);
    inst->model = NULL;
}

size_t model_state_size(const mc_instance *inst) {
    (void)inst;
    return sizeof(double);
}

void model_state_save(const mc_instance *inst, void *buffer) {
    const actuator_model *m = inst->model;
    memcpy(buffer, &m->t, sizeof m->t);
}

int model_state_load(mc_instance *inst, const void *buffer, size_t size) {
    actuator_model *m = inst->model;
    if (size != sizeof m->t) return mc_fail(inst, "FMU state of %zu bytes, expected %zu", size, sizeof m->t);
    memcpy(&m->t, buffer, sizeof m->t);
    return MC_OK;
}

int model_set_time(mc_instance *inst) {
    actuator_model *m = inst->model;
    m->t = mc_time(inst);
    return MC_OK;
}

int model_event_update(mc_instance *inst, int *again) {
    *again = 0;
    (void)inst;   /* the level is a function of time */
    return MC_OK;
}

int model_next_time_event(const mc_instance *inst, double *t_next) {
    const actuator_model *m = inst->model;
    double k = floor(m->t / m->machine.level_duration + 1e-9) + 1.0;
    if (!(k < (double)m->machine.n_levels)) return 0;   /* the last level holds for ever (or t is not finite) */
    *t_next = k * m->machine.level_duration;
    return 1;
}
