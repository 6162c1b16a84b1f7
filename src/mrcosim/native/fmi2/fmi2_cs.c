/* fmi2_cs.c: the shared FMI 2.0 layer of every native mrcosim FMU: the instance core, co-simulation and
 * (in fmi2_me.c, included at the end: one translation unit, one instance type) Model Exchange.
 *
 * Compiled once per FMU together with the model's code (fmus/<Name>/model.c, contract in model.h)
 * and its generated model_vars.h. It owns everything FMI; the model owns its physics:
 *
 * - lifecycle and the FMI 2.0 co-simulation state machine per instance (instantiated,
 *   initializationMode, stepComplete, terminated, error, fatal; FMI 2.0 section 4.2.4). doStep is
 *   synchronous, so stepInProgress never exists, and a refused step is fmi2Error (error state),
 *   as in the Python flavour behind native/fmi2_guard.c. A call not allowed in the current state
 *   is fmi2Error with a message naming the state and the states that allow it;
 * - value references and types checked against the generated table; setting is allowed as the
 *   standard's table says: before initialization every variable with initial="exact" (parameters,
 *   and outputs such as the Vehicle's states, whose value then starts the model), inputs always,
 *   parameters after initialization never (they are fixed);
 * - the GUID compared in fmi2Instantiate (another GUID: NULL and a message);
 * - doStep refuses a non-finite communication point, a step size that is not finite and > 0, a
 *   non-finite input (naming the variable and the time), and an output that became non-finite;
 * - outputs are computed by the model after initialization and after each step, and again before
 *   a get when an input changed (direct feedthrough, as mrcosim.fmi_slave.SpecSlave does);
 * - FMU state: fmi2GetFMUstate/SetFMUstate/FreeFMUstate and serialization over state.h (one format
 *   and its checks for every FMI layer). A state holds every variable's value, the time, the
 *   state-machine state and the model's own state bytes; a restored state continues bit for bit.
 *   A state this FMU type did not write, or an inconsistent one, is refused with fmi2Error;
 * - logging: warnings, errors and fatal messages reach the host's logger always, others only with
 *   debug logging on (and in the categories given to fmi2SetDebugLogging, if any). Messages are
 *   passed as the logger's format string with every '%' doubled.
 *
 * No global state: two instances share nothing. Every allocation uses the host's allocateMemory /
 * freeMemory (required by FMI 2.0; fmi2Instantiate refuses callbacks without them).
 */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmi2_common.h"

#define MC_DEFINE_VARIABLE_TABLE
#include "model.h"
#include "pyrepr.h"
#include "state.h"

static const char *const TYPE_NAMES[] = {"Real", "Integer", "Boolean", "String"};

/* ------------------------------------------------------------------ the instance */

typedef struct {
    fmi2_core core;                 /* names, the host's callbacks, state, debug logging (fmi2_common.h) */
    mc_instance m;                  /* what the model sees; m.layer points back here */
    int set_up;                     /* model_setup succeeded and model_free has not run since */
    int outputs_stale;              /* an input (ME: also the time or a state) was set since the outputs were computed */
    double last_successful_time;
} Instance;

/* (fmi2_me.c) The continuous states into their variables and, with derivatives (Model Exchange), their
 * derivatives into theirs: a co-simulation instance shows its states too (the Damper's internal ones). */
static int me_refresh(Instance *g, int derivatives);

static void *host_alloc(const fmi2CallbackFunctions *host, size_t nmemb, size_t size) {
    if (nmemb == 0 || size == 0) nmemb = size = 1;
    if (nmemb > SIZE_MAX / size) return NULL;
    return host->allocateMemory(nmemb, size);
}

static char *host_strdup(const fmi2CallbackFunctions *host, const char *text) {
    size_t n = strlen(text) + 1;
    char *copy = host_alloc(host, n, 1);
    if (copy) memcpy(copy, text, n);
    return copy;
}

void *mc_alloc(const mc_instance *inst, size_t nmemb, size_t size) {
    return host_alloc(&((const Instance *)inst->layer)->core.host, nmemb, size);
}

void mc_free(const mc_instance *inst, void *pointer) {
    if (pointer) ((const Instance *)inst->layer)->core.host.freeMemory(pointer);
}

int mc_fail(mc_instance *inst, const char *format, ...) {
    va_list args;
    va_start(args, format);
    vsnprintf(inst->message, sizeof inst->message, format, args);
    va_end(args);
    return MC_ERROR;
}

/* ------------------------------------------------------------------ logging */

void mc_log(const mc_instance *inst, mc_log_level level, const char *format, ...) {
    const Instance *g = inst->layer;
    fmi2Status status = level == MC_LOG_ERROR ? fmi2Error : level == MC_LOG_WARNING ? fmi2Warning : fmi2OK;
    va_list args;
    va_start(args, format);
    fmi2_core_vlog(&g->core, status, format, args);
    va_end(args);
}

#define GUARD(c, fn, mask) FMI2_GUARD(Instance, c, fn, mask)
#define fail(g, ...) fmi2_core_fail(&(g)->core, __VA_ARGS__)
#define glog(g, ...) fmi2_core_log(&(g)->core, __VA_ARGS__)

/* ------------------------------------------------------------------ values */

static void reset_values(Instance *g) {
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        const mc_variable *var = &MODEL_VARIABLES[vr];
        mc_value *value = &g->m.values[vr];
        value->real = var->start_real;
        value->integer = var->start_integer;
        if (var->type == MC_STRING) {
            mc_free(&g->m, value->string);
            value->string = host_strdup(&g->core.host, var->start_string ? var->start_string : "");
        }
    }
}

static int strings_allocated(const Instance *g) {
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++)
        if (MODEL_VARIABLES[vr].type == MC_STRING && !g->m.values[vr].string) return 0;
    return 1;
}

static void free_strings(const fmi2CallbackFunctions *host, mc_value values[]) {
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        if (values[vr].string) host->freeMemory(values[vr].string);
        values[vr].string = NULL;
    }
}

static void release_model(Instance *g) {
    model_free(&g->m);
    g->m.model = NULL;
    g->set_up = 0;
}

/* Recompute the outputs; with a non-finite input keep the last ones and say so (as SpecSlave does). */
static int refresh_outputs(Instance *g) {
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        const mc_variable *var = &MODEL_VARIABLES[vr];
        if (var->causality == MC_INPUT && var->type == MC_REAL && !isfinite(g->m.values[vr].real)) {
            char text[PYREPR_DOUBLE_SIZE];
            pyrepr_double(g->m.values[vr].real, text);
            glog(g, fmi2Error, "input '%s' is %s at t = %.9g s; outputs not updated", var->name, text, g->m.time);
            return MC_OK;
        }
    }
    if (model_outputs(&g->m) != MC_OK) return MC_ERROR;
    if (me_refresh(g, g->core.model_exchange) != MC_OK) return MC_ERROR;
    g->outputs_stale = 0;
    return MC_OK;
}

/* Why variable var cannot be set in state, or NULL if it can (FMI 2.0 section 4.2.4, co-simulation). */
static const char *set_refusal(const mc_variable *var, int state) {
    if (var->variability == MC_CONSTANT) return "is a constant";
    if (var->causality == MC_INPUT) return NULL;
    if (state == ST_INSTANTIATED) {
        if (var->initial == MC_INITIAL_EXACT || var->initial == MC_INITIAL_APPROX) return NULL;
        return var->causality == MC_OUTPUT ? "is computed by the FMU and cannot be set" : "has no start value to set";
    }
    if (state == ST_INIT) {
        if (var->initial == MC_INITIAL_EXACT) return NULL;
        return var->causality == MC_OUTPUT ? "is computed by the FMU and cannot be set"
                                           : "cannot be set in initializationMode";
    }
    if (var->causality == MC_PARAMETER && var->variability == MC_TUNABLE) return NULL;
    if (var->causality == MC_PARAMETER)
        return "is a fixed parameter: it can only be set before fmi2ExitInitializationMode";
    return "is computed by the FMU and can only be set before fmi2ExitInitializationMode (initial=\"exact\")";
}

static fmi2Status check_references(Instance *g, const char *fn, const fmi2ValueReference vr[], size_t nvr,
                                   const void *values, mc_type type, int setting) {
    if (nvr > 0 && (!vr || !values)) return fail(g, fn, "a null pointer for %s", !vr ? "vr[]" : "value[]");
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= (fmi2ValueReference)MODEL_N_VARIABLES)
            return fail(g, fn, "value reference %u is not a variable of %s; valid value references: 0..%d",
                        (unsigned)vr[i], MODEL_NAME, MODEL_N_VARIABLES - 1);
        const mc_variable *var = &MODEL_VARIABLES[vr[i]];
        if (var->type != type)
            return fail(g, fn, "value reference %u ('%s') is a %s variable, not %s", (unsigned)vr[i], var->name,
                        TYPE_NAMES[var->type], TYPE_NAMES[type]);
        if (setting) {
            const char *why = set_refusal(var, g->core.state);
            if (why) return fail(g, fn, "value reference %u ('%s') %s", (unsigned)vr[i], var->name, why);
            if (type == MC_STRING && !((const fmi2String *)values)[i])
                return fail(g, fn, "a null pointer as the value of '%s'", var->name);
            if (type == MC_STRING && !fmi2_valid_utf8((const unsigned char *)((const fmi2String *)values)[i]))
                return fail(g, fn, "the value of '%s' is not valid UTF-8", var->name);
        }
    }
    return fmi2OK;
}

/* ------------------------------------------------------------------ common functions */

FMI2_SHARED_FUNCTIONS(Instance)

static void free_instance(Instance *g) {
    const fmi2CallbackFunctions host = g->core.host;
    fmi2_core_free_categories(&g->core);
    free_strings(&host, g->m.values);
    if (g->core.name) host.freeMemory(g->core.name);
    if (g->m.resource_location) host.freeMemory((void *)g->m.resource_location);
    host.freeMemory(g);
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)visible;
    const char *name = instanceName ? instanceName : "";
    if (!functions) return NULL;   /* nowhere to say why */
    if (!functions->allocateMemory || !functions->freeMemory) {
        fmi2_log_host(functions, MODEL_NAME, name, fmi2Error, "fmi2Instantiate: the callbacks allocateMemory and freeMemory are "
                 "required (FMI 2.0 section 2.1.5); got a null pointer");
        return NULL;
    }
    if (fmi2_blank(name)) {
        fmi2_log_host(functions, MODEL_NAME, name, fmi2Error, "fmi2Instantiate: instanceName must be a non-empty string");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation && fmuType != fmi2ModelExchange) {
        fmi2_log_host(functions, MODEL_NAME, name, fmi2Error, "fmi2Instantiate: fmuType %d is not an FMI 2.0 type "
                 "(fmi2ModelExchange = %d, fmi2CoSimulation = %d)", (int)fmuType, (int)fmi2ModelExchange,
                 (int)fmi2CoSimulation);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID) != 0) {
        fmi2_log_host(functions, MODEL_NAME, name, fmi2Error, "fmi2Instantiate: GUID %s is not this FMU's GUID %s: the "
                 "modelDescription.xml used and this binary are from different builds", fmuGUID ? fmuGUID : "(null)",
                 MODEL_GUID);
        return NULL;
    }
    Instance *g = host_alloc(functions, 1, sizeof *g);
    if (!g) {
        fmi2_log_host(functions, MODEL_NAME, name, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    memset(g, 0, sizeof *g);
    g->core.host = *functions;
    g->core.model_name = MODEL_NAME;
    g->core.name = host_strdup(functions, name);
    g->m.layer = g;
    g->m.instance_name = g->core.name;
    g->m.resource_location = fmuResourceLocation ? host_strdup(functions, fmuResourceLocation) : NULL;
    reset_values(g);
    if (!g->m.instance_name || (fmuResourceLocation && !g->m.resource_location) || !strings_allocated(g)) {
        free_instance(g);
        fmi2_log_host(functions, MODEL_NAME, name, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    g->core.logging_on = loggingOn == fmi2True;
    g->core.model_exchange = fmuType == fmi2ModelExchange;
    g->core.state = ST_INSTANTIATED;
    g->outputs_stale = 1;
    return g;
}

void fmi2FreeInstance(fmi2Component c) {
    Instance *g = (Instance *)c;
    if (!g) return;
    release_model(g);
    free_instance(g);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    GUARD(c, "fmi2SetupExperiment", ST_INSTANTIATED);
    (void)toleranceDefined, (void)tolerance, (void)stopTimeDefined, (void)stopTime;
    if (!isfinite(startTime))
        return fail(g, "fmi2SetupExperiment", "startTime must be finite, got %g", startTime);
    g->m.time = startTime;
    g->last_successful_time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    GUARD(c, "fmi2EnterInitializationMode", ST_INSTANTIATED);
    g->core.state = ST_INIT;
    return fmi2OK;
}

const char *mc_choice(const mc_instance *inst, int vr) {
    const mc_variable *var = &MODEL_VARIABLES[vr];
    int32_t code = inst->values[vr].integer;
    return code >= 1 && code <= var->n_choices ? var->choices[code - 1] : "";
}

/* Every selector's code names one of its choices (the text of mrcosim.spec.selector_code's ValueError);
 * the selection is logged (info: with debug logging on), one line per instance. */
static int check_selectors(Instance *g) {
    char line[512] = "", codes[512];
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        const mc_variable *var = &MODEL_VARIABLES[vr];
        if (var->n_choices == 0) continue;
        int32_t code = g->m.values[vr].integer;
        if (code < 1 || code > var->n_choices) {
            size_t k = 0;
            codes[0] = '\0';
            for (int i = 0; i < var->n_choices && k < sizeof codes; i++)
                k += (size_t)snprintf(codes + k, sizeof codes - k, "%s%d = %s", i ? ", " : "", i + 1, var->choices[i]);
            return mc_fail(&g->m, "parameter '%s' = %ld is not one of its names or codes (%s)", var->name,
                           (long)code, codes);
        }
        size_t k = strlen(line);
        if (k < sizeof line)
            snprintf(line + k, sizeof line - k, "%s%s = %ld (%s)", k ? ", " : "", var->name, (long)code,
                     var->choices[code - 1]);
    }
    if (line[0]) glog(g, fmi2OK, "selection: %s", line);
    return MC_OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    GUARD(c, "fmi2ExitInitializationMode", ST_INIT);
    release_model(g);
    g->m.message[0] = '\0';
    if (check_selectors(g) != MC_OK || model_setup(&g->m) != MC_OK) {
        release_model(g);
        return fail(g, "fmi2ExitInitializationMode", "invalid parameter: %s", g->m.message);
    }
    g->set_up = 1;
    if (refresh_outputs(g) != MC_OK)
        return fail(g, "fmi2ExitInitializationMode", "outputs at t = %.9g s: %s", g->m.time, g->m.message);
    g->core.state = g->core.model_exchange ? ST_EVENT : ST_STEP;   /* ME: the initial event iteration follows */
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    GUARD(c, "fmi2Terminate", ST_STEP | ST_EVENT | ST_CONT);
    g->core.state = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    GUARD(c, "fmi2Reset", ALL_BUT_FATAL);
    release_model(g);
    reset_values(g);
    if (!strings_allocated(g)) {
        g->core.state = ST_FATAL;
        glog(g, fmi2Fatal, "fmi2Reset: out of memory");
        return fmi2Fatal;
    }
    g->m.time = 0.0;
    g->last_successful_time = 0.0;
    g->outputs_stale = 1;
    g->core.state = ST_INSTANTIATED;
    return fmi2OK;
}

/* ------------------------------------------------------------------ getters and setters */

static fmi2Status before_get(Instance *g, const char *fn) {
    if (g->outputs_stale && g->set_up && (g->core.state & (ST_STEP | ST_EVENT | ST_CONT)) && refresh_outputs(g) != MC_OK)
        return fail(g, fn, "outputs at t = %.9g s: %s", g->m.time, g->m.message);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    GUARD(c, "fmi2GetReal", GETTER_STATES);
    if (check_references(g, "fmi2GetReal", vr, nvr, value, MC_REAL, 0) != fmi2OK) return fmi2Error;
    if (before_get(g, "fmi2GetReal") != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) value[i] = g->m.values[vr[i]].real;
    return fmi2OK;
}

static fmi2Status get_integers(Instance *g, const char *fn, const fmi2ValueReference vr[], size_t nvr,
                               fmi2Integer value[], mc_type type) {
    if (check_references(g, fn, vr, nvr, value, type, 0) != fmi2OK) return fmi2Error;
    if (before_get(g, fn) != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) value[i] = g->m.values[vr[i]].integer;
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    GUARD(c, "fmi2GetInteger", GETTER_STATES);
    return get_integers(g, "fmi2GetInteger", vr, nvr, value, MC_INTEGER);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    GUARD(c, "fmi2GetBoolean", GETTER_STATES);
    return get_integers(g, "fmi2GetBoolean", vr, nvr, value, MC_BOOLEAN);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    GUARD(c, "fmi2GetString", GETTER_STATES);
    if (check_references(g, "fmi2GetString", vr, nvr, value, MC_STRING, 0) != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) value[i] = mc_string(&g->m, (int)vr[i]);
    return fmi2OK;
}

static void mark_inputs_set(Instance *g, const fmi2ValueReference vr[], size_t nvr) {
    for (size_t i = 0; i < nvr; i++)
        if (MODEL_VARIABLES[vr[i]].causality == MC_INPUT) g->outputs_stale = 1;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    GUARD(c, "fmi2SetReal", SETTER_STATES);
    if (check_references(g, "fmi2SetReal", vr, nvr, value, MC_REAL, 1) != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) g->m.values[vr[i]].real = value[i];
    mark_inputs_set(g, vr, nvr);
    return fmi2OK;
}

static fmi2Status set_integers(Instance *g, const char *fn, const fmi2ValueReference vr[], size_t nvr,
                               const fmi2Integer value[], mc_type type) {
    if (check_references(g, fn, vr, nvr, value, type, 1) != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; i++)
        g->m.values[vr[i]].integer = type == MC_BOOLEAN ? (value[i] != fmi2False) : value[i];
    mark_inputs_set(g, vr, nvr);
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    GUARD(c, "fmi2SetInteger", SETTER_STATES);
    return set_integers(g, "fmi2SetInteger", vr, nvr, value, MC_INTEGER);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    GUARD(c, "fmi2SetBoolean", SETTER_STATES);
    return set_integers(g, "fmi2SetBoolean", vr, nvr, value, MC_BOOLEAN);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    GUARD(c, "fmi2SetString", SETTER_STATES);
    if (check_references(g, "fmi2SetString", vr, nvr, value, MC_STRING, 1) != fmi2OK) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        char *copy = host_strdup(&g->core.host, value[i]);
        if (!copy) return fail(g, "fmi2SetString", "out of memory");
        mc_free(&g->m, g->m.values[vr[i]].string);
        g->m.values[vr[i]].string = copy;
    }
    mark_inputs_set(g, vr, nvr);
    return fmi2OK;
}

/* ------------------------------------------------------------------ FMU state (format and checks: state.h) */

/* The states a state may carry, and whether the model is set up in each (model_setup runs in
 * fmi2ExitInitializationMode; a failure there or in fmi2DoStep leads to the error state). */
static const mc_state_rule STATE_RULES[] = {
    {ST_INSTANTIATED, 0}, {ST_INIT, 0}, {ST_STEP, 1}, {ST_TERMINATED, 1}, {ST_ERROR, -1}, {ST_EVENT, 1}, {ST_CONT, 1},
};

static int valid_utf8(const char *text) {
    return fmi2_valid_utf8((const unsigned char *)text);
}

static const mc_state_rules RULES = {STATE_RULES, sizeof STATE_RULES / sizeof STATE_RULES[0], valid_utf8};

static fmi2Status state_fail(Instance *g, const char *fn) {
    return fail(g, fn, "%s", g->m.message);
}

static int same_parameters(const Instance *g, const mc_value values[]) {
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        const mc_variable *var = &MODEL_VARIABLES[vr];
        if (var->causality != MC_PARAMETER) continue;
        const mc_value *a = &g->m.values[vr], *b = &values[vr];
        if (var->type == MC_REAL && memcmp(&a->real, &b->real, sizeof a->real) != 0) return 0;
        if ((var->type == MC_INTEGER || var->type == MC_BOOLEAN) && a->integer != b->integer) return 0;
        if (var->type == MC_STRING && strcmp(mc_string(&g->m, vr), b->string) != 0) return 0;
    }
    return 1;
}

/* Make the instance what a checked state says; the model is set up again if its parameters differ. */
static fmi2Status state_restore(Instance *g, const mc_state *s, const char *fn) {
    mc_state_layer layer;
    mc_value values[MODEL_N_VARIABLES];
    const unsigned char *model_bytes;
    size_t model_size;
    if (mc_state_decode(&g->m, s, &layer, values, &model_bytes, &model_size) != MC_OK) return state_fail(g, fn);
    if (!(layer.state & (g->core.model_exchange ? ME_STATES : CS_STATES)))   /* checked before anything changes */
        return fail(g, fn, "the state was saved in state %s, which a %s instance has not",
                    fmi2_state_name(layer.state), g->core.model_exchange ? "Model Exchange" : "co-simulation");
    int rebuild = layer.set_up && !(g->set_up && same_parameters(g, values));
    if (!layer.set_up || rebuild) release_model(g);
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        mc_free(&g->m, g->m.values[vr].string);
        g->m.values[vr] = values[vr];
    }
    g->m.time = layer.time;
    g->last_successful_time = layer.last_successful_time;
    g->outputs_stale = layer.outputs_stale;
    if (rebuild) {
        g->m.message[0] = '\0';
        if (model_setup(&g->m) != MC_OK) {
            release_model(g);
            return fail(g, fn, "the state's parameters are refused by the model: %s", g->m.message);
        }
        g->set_up = 1;
    }
    if (layer.set_up && model_state_load(&g->m, model_bytes, model_size) != MC_OK) {
        release_model(g);
        return fail(g, fn, "the model refused the state: %s", g->m.message);
    }
    /* the outputs are computed again from the restored model rather than taken from the state: the
     * same bits for a state this FMU wrote, and no values it never computed for a crafted one */
    if (layer.set_up) g->outputs_stale = 1;
    g->core.state = layer.state;
    return fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    GUARD(c, "fmi2GetFMUstate", ALL_BUT_FATAL);
    if (!FMUstate) return fail(g, "fmi2GetFMUstate", "a null pointer for FMUstate");
    mc_state_layer layer = {g->core.state, g->set_up, g->outputs_stale, g->m.time, g->last_successful_time};
    mc_state *s = *FMUstate;
    if (mc_state_get(&g->m, &layer, &s) != MC_OK) return state_fail(g, "fmi2GetFMUstate");
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    GUARD(c, "fmi2SetFMUstate", ALL_BUT_FATAL);
    if (!FMUstate) return fail(g, "fmi2SetFMUstate", "a null pointer for FMUstate");
    const mc_state *s = mc_state_of(&g->m, FMUstate, &RULES);
    if (!s) return state_fail(g, "fmi2SetFMUstate");
    return state_restore(g, s, "fmi2SetFMUstate");
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    GUARD(c, "fmi2FreeFMUstate", ALL_BUT_FATAL);
    if (!FMUstate || !*FMUstate) return fmi2OK;
    mc_state *s = *FMUstate;
    if (mc_state_free(&g->m, &s) != MC_OK) return state_fail(g, "fmi2FreeFMUstate");
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    GUARD(c, "fmi2SerializedFMUstateSize", ALL_BUT_FATAL);
    if (!FMUstate || !size) return fail(g, "fmi2SerializedFMUstateSize", "a null pointer for %s",
                                        !FMUstate ? "FMUstate" : "size");
    const mc_state *s = mc_state_of(&g->m, FMUstate, NULL);
    if (!s) return state_fail(g, "fmi2SerializedFMUstateSize");
    *size = mc_state_serialized_size(s);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    GUARD(c, "fmi2SerializeFMUstate", ALL_BUT_FATAL);
    if (!FMUstate || !serializedState)
        return fail(g, "fmi2SerializeFMUstate", "a null pointer for %s", !FMUstate ? "FMUstate" : "serializedState");
    const mc_state *s = mc_state_of(&g->m, FMUstate, NULL);
    if (!s || mc_state_serialize(&g->m, s, serializedState, size) != MC_OK)
        return state_fail(g, "fmi2SerializeFMUstate");
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    static const char fn[] = "fmi2DeSerializeFMUstate";
    GUARD(c, fn, ALL_BUT_FATAL);
    if (!serializedState || !FMUstate)
        return fail(g, fn, "a null pointer for %s", !serializedState ? "serializedState" : "FMUstate");
    mc_state *s = *FMUstate;
    if (mc_state_deserialize(&g->m, serializedState, size, &RULES, &s) != MC_OK) return state_fail(g, fn);
    *FMUstate = s;
    return fmi2OK;
}

/* ------------------------------------------------------------------ co-simulation */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    static const char fn[] = "fmi2DoStep";
    GUARD(c, fn, ST_STEP);
    (void)noSetFMUStatePriorToCurrentPoint;
    double t = currentCommunicationPoint, h = communicationStepSize;
    char text[PYREPR_DOUBLE_SIZE];
    if (!isfinite(t)) {
        pyrepr_double(t, text);
        return fail(g, fn, "currentCommunicationPoint must be finite, got %s", text);
    }
    if (!(h > 0.0) || !isfinite(h)) {
        pyrepr_double(h, text);
        return fail(g, fn, "communication step size must be finite and > 0, got %s at t = %.9g s", text, t);
    }
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        const mc_variable *var = &MODEL_VARIABLES[vr];
        if (var->causality == MC_INPUT && var->type == MC_REAL && !isfinite(g->m.values[vr].real)) {
            pyrepr_double(g->m.values[vr].real, text);
            return fail(g, fn, "input '%s' is %s at t = %.9g s; step refused", var->name, text, t);
        }
    }
    g->m.message[0] = '\0';
    if (model_step(&g->m, t, h) != MC_OK) return fail(g, fn, "step from t = %.9g s failed: %s", t, g->m.message);
    g->m.time = t + h;
    if (refresh_outputs(g) != MC_OK)
        return fail(g, fn, "outputs at t = %.9g s: %s", g->m.time, g->m.message);
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        const mc_variable *var = &MODEL_VARIABLES[vr];
        if (var->causality == MC_OUTPUT && var->type == MC_REAL && !isfinite(g->m.values[vr].real)) {
            pyrepr_double(g->m.values[vr].real, text);
            return fail(g, fn, "output '%s' became %s at t = %.9g s", var->name, text, g->m.time);
        }
    }
    g->last_successful_time = g->m.time;
    return fmi2OK;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    GUARD(c, "fmi2GetRealStatus", STATUS_STATES);
    if (!value) return fail(g, "fmi2GetRealStatus", "a null pointer for value");
    if (s != fmi2LastSuccessfulTime) return fmi2_core_no_status(&g->core, "fmi2GetRealStatus", (int)s);
    *value = g->last_successful_time;
    return fmi2OK;
}

/* ------------------------------------------------------------------ Model Exchange */

#include "fmi2_me.c"
