/* fmi2_cs.c: the shared FMI 2.0 co-simulation layer of every native mrcosim FMU.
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
 * - FMU state: fmi2GetFMUstate/SetFMUstate/FreeFMUstate and serialization. A state holds every
 *   variable's value, the time, the state-machine state and the model's own state bytes; a
 *   restored state continues bit for bit. Serialized form: a header (magic, format version, the
 *   FMU's GUID, total size) checked on deserialization, then the same content in this platform's
 *   byte order;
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

static const char *const TYPE_NAMES[] = {"Real", "Integer", "Boolean", "String"};

/* ------------------------------------------------------------------ the instance */

typedef struct {
    fmi2_core core;                 /* names, the host's callbacks, state, debug logging (fmi2_common.h) */
    mc_instance m;                  /* what the model sees; m.layer points back here */
    int set_up;                     /* model_setup succeeded and model_free has not run since */
    int outputs_stale;              /* an input was set since the outputs were computed */
    double last_successful_time;
} Instance;

/* An FMU state (fmi2FMUstate): copies of everything a restore needs. */
typedef struct {
    int state, set_up, outputs_stale;
    double time, last_successful_time;
    mc_value values[MODEL_N_VARIABLES];   /* strings: own copies */
    size_t model_size;
    unsigned char *model_bytes;
} Snapshot;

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
    if (fmuType != fmi2CoSimulation) {
        fmi2_log_host(functions, MODEL_NAME, name, fmi2Error, "fmi2Instantiate: fmuType %d is not supported: this FMU is for "
                 "co-simulation only (fmi2CoSimulation = %d)", (int)fmuType, (int)fmi2CoSimulation);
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
    g->core.state = ST_STEP;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    GUARD(c, "fmi2Terminate", ST_STEP);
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
    if (g->outputs_stale && g->set_up && g->core.state == ST_STEP && refresh_outputs(g) != MC_OK)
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

/* ------------------------------------------------------------------ FMU state */

static void snapshot_clear(const fmi2CallbackFunctions *host, Snapshot *s) {
    free_strings(host, s->values);
    if (s->model_bytes) host->freeMemory(s->model_bytes);
    s->model_bytes = NULL;
    s->model_size = 0;
}

/* Copy the instance into s (s cleared first). */
static fmi2Status snapshot_take(Instance *g, Snapshot *s, const char *fn) {
    snapshot_clear(&g->core.host, s);
    s->state = g->core.state;
    s->set_up = g->set_up;
    s->outputs_stale = g->outputs_stale;
    s->time = g->m.time;
    s->last_successful_time = g->last_successful_time;
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        s->values[vr] = g->m.values[vr];
        s->values[vr].string = NULL;
        if (MODEL_VARIABLES[vr].type == MC_STRING) {
            s->values[vr].string = host_strdup(&g->core.host, mc_string(&g->m, vr));
            if (!s->values[vr].string) return fail(g, fn, "out of memory");
        }
    }
    if (g->set_up) {
        s->model_size = model_state_size(&g->m);
        s->model_bytes = host_alloc(&g->core.host, s->model_size, 1);
        if (!s->model_bytes) return fail(g, fn, "out of memory");
        if (s->model_size) model_state_save(&g->m, s->model_bytes);
    }
    return fmi2OK;
}

static int same_parameters(const Instance *g, const Snapshot *s) {
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        const mc_variable *var = &MODEL_VARIABLES[vr];
        if (var->causality != MC_PARAMETER) continue;
        const mc_value *a = &g->m.values[vr], *b = &s->values[vr];
        if (var->type == MC_REAL && memcmp(&a->real, &b->real, sizeof a->real) != 0) return 0;
        if ((var->type == MC_INTEGER || var->type == MC_BOOLEAN) && a->integer != b->integer) return 0;
        if (var->type == MC_STRING && strcmp(mc_string(&g->m, vr), b->string ? b->string : "") != 0) return 0;
    }
    return 1;
}

/* Make the instance what s says; the model is set up again if its parameters differ. */
static fmi2Status snapshot_restore(Instance *g, const Snapshot *s, const char *fn) {
    int rebuild = s->set_up && !(g->set_up && same_parameters(g, s));
    if (!s->set_up || rebuild) release_model(g);
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        char *copy = NULL;
        if (MODEL_VARIABLES[vr].type == MC_STRING) {
            copy = host_strdup(&g->core.host, s->values[vr].string ? s->values[vr].string : "");
            if (!copy) return fail(g, fn, "out of memory");
            mc_free(&g->m, g->m.values[vr].string);
        }
        g->m.values[vr] = s->values[vr];
        g->m.values[vr].string = copy;
    }
    g->m.time = s->time;
    g->last_successful_time = s->last_successful_time;
    g->outputs_stale = s->outputs_stale;
    if (rebuild) {
        g->m.message[0] = '\0';
        if (model_setup(&g->m) != MC_OK) {
            release_model(g);
            return fail(g, fn, "the state's parameters are refused by the model: %s", g->m.message);
        }
        g->set_up = 1;
    }
    if (s->set_up && model_state_load(&g->m, s->model_bytes, s->model_size) != MC_OK) {
        release_model(g);
        return fail(g, fn, "the model refused the state: %s", g->m.message);
    }
    g->core.state = s->state;
    return fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    GUARD(c, "fmi2GetFMUstate", ALL_BUT_FATAL);
    if (!FMUstate) return fail(g, "fmi2GetFMUstate", "a null pointer for FMUstate");
    Snapshot *s = *FMUstate;
    if (!s) {
        s = host_alloc(&g->core.host, 1, sizeof *s);
        if (!s) return fail(g, "fmi2GetFMUstate", "out of memory");
        memset(s, 0, sizeof *s);
    }
    int state = g->core.state;
    fmi2Status status = snapshot_take(g, s, "fmi2GetFMUstate");
    if (status != fmi2OK) {
        snapshot_clear(&g->core.host, s);
        if (!*FMUstate) g->core.host.freeMemory(s);
        return status;
    }
    s->state = state;
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    GUARD(c, "fmi2SetFMUstate", ALL_BUT_FATAL);
    if (!FMUstate) return fail(g, "fmi2SetFMUstate", "a null pointer for FMUstate");
    return snapshot_restore(g, (const Snapshot *)FMUstate, "fmi2SetFMUstate");
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    GUARD(c, "fmi2FreeFMUstate", ALL_BUT_FATAL);
    if (!FMUstate || !*FMUstate) return fmi2OK;
    snapshot_clear(&g->core.host, (Snapshot *)*FMUstate);
    g->core.host.freeMemory(*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

/* Serialized form, native byte order:
 *   header: magic "MRCOSIMS", uint32 format version, uint32 header size, GUID (MODEL_GUID, 40 bytes,
 *           zero padded), uint64 total size;
 *   body:   int32 state, set_up, outputs_stale; double time, last_successful_time; per variable in
 *           value-reference order a double (Real), an int32 (Integer, Boolean) or a uint32 length and
 *           the bytes (String); uint64 model state size and the model state bytes. */
#define SERIAL_MAGIC "MRCOSIMS"
#define SERIAL_VERSION 1u
#define SERIAL_GUID_BYTES 40
#define SERIAL_HEADER (8 + 4 + 4 + SERIAL_GUID_BYTES + 8)

static size_t serialized_size(const Snapshot *s) {
    size_t n = SERIAL_HEADER + 3 * 4 + 2 * 8 + 8 + s->model_size;
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        mc_type type = MODEL_VARIABLES[vr].type;
        n += type == MC_REAL ? 8 : type == MC_STRING ? 4 + strlen(s->values[vr].string ? s->values[vr].string : "") : 4;
    }
    return n;
}

static unsigned char *put(unsigned char *p, const void *data, size_t n) {
    memcpy(p, data, n);
    return p + n;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    GUARD(c, "fmi2SerializedFMUstateSize", ALL_BUT_FATAL);
    if (!FMUstate || !size) return fail(g, "fmi2SerializedFMUstateSize", "a null pointer for %s",
                                        !FMUstate ? "FMUstate" : "size");
    *size = serialized_size((const Snapshot *)FMUstate);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    GUARD(c, "fmi2SerializeFMUstate", ALL_BUT_FATAL);
    if (!FMUstate || !serializedState)
        return fail(g, "fmi2SerializeFMUstate", "a null pointer for %s", !FMUstate ? "FMUstate" : "serializedState");
    const Snapshot *s = FMUstate;
    uint64_t total = serialized_size(s);
    if (size < total)
        return fail(g, "fmi2SerializeFMUstate", "the buffer has %zu bytes, the state needs %llu "
                    "(fmi2SerializedFMUstateSize)", size, (unsigned long long)total);
    unsigned char *p = (unsigned char *)serializedState;
    uint32_t version = SERIAL_VERSION, header = SERIAL_HEADER;
    char guid[SERIAL_GUID_BYTES] = {0};
    strncpy(guid, MODEL_GUID, sizeof guid - 1);
    p = put(p, SERIAL_MAGIC, 8);
    p = put(p, &version, 4);
    p = put(p, &header, 4);
    p = put(p, guid, sizeof guid);
    p = put(p, &total, 8);
    int32_t flags[3] = {s->state, s->set_up, s->outputs_stale};
    p = put(p, flags, sizeof flags);
    p = put(p, &s->time, 8);
    p = put(p, &s->last_successful_time, 8);
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        const mc_value *v = &s->values[vr];
        switch (MODEL_VARIABLES[vr].type) {
        case MC_REAL: p = put(p, &v->real, 8); break;
        case MC_STRING: {
            const char *text = v->string ? v->string : "";
            uint32_t n = (uint32_t)strlen(text);
            p = put(p, &n, 4);
            p = put(p, text, n);
            break;
        }
        default: p = put(p, &v->integer, 4); break;
        }
    }
    uint64_t model_size = s->model_size;
    p = put(p, &model_size, 8);
    if (s->model_size) put(p, s->model_bytes, s->model_size);
    return fmi2OK;
}

/* Reads from a bounded buffer; every read checks what is left. */
typedef struct {
    const unsigned char *p;
    size_t left;
} Reader;

static int take(Reader *r, void *out, size_t n) {
    if (r->left < n) return 0;
    if (out) memcpy(out, r->p, n);
    r->p += n;
    r->left -= n;
    return 1;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    static const char fn[] = "fmi2DeSerializeFMUstate";
    GUARD(c, fn, ALL_BUT_FATAL);
    if (!serializedState || !FMUstate)
        return fail(g, fn, "a null pointer for %s", !serializedState ? "serializedState" : "FMUstate");
    Reader r = {(const unsigned char *)serializedState, size};
    char magic[8], guid[SERIAL_GUID_BYTES];
    uint32_t version, header;
    uint64_t total;
    if (!take(&r, magic, 8) || memcmp(magic, SERIAL_MAGIC, 8) != 0)
        return fail(g, fn, "not a serialized %s FMU state (no %s header)", MODEL_NAME, SERIAL_MAGIC);
    if (!take(&r, &version, 4) || !take(&r, &header, 4) || !take(&r, guid, sizeof guid) || !take(&r, &total, 8))
        return fail(g, fn, "the serialized state is truncated in its header (%zu bytes)", size);
    if (version != SERIAL_VERSION || header != SERIAL_HEADER)
        return fail(g, fn, "serialized state format version %u, this FMU reads version %u", (unsigned)version,
                    SERIAL_VERSION);
    guid[sizeof guid - 1] = '\0';
    if (strcmp(guid, MODEL_GUID) != 0)
        return fail(g, fn, "the serialized state is of GUID %s, not this FMU's %s", guid, MODEL_GUID);
    if (total != size)
        return fail(g, fn, "the serialized state says %llu bytes, got %zu", (unsigned long long)total, size);
    Snapshot *s = host_alloc(&g->core.host, 1, sizeof *s);
    if (!s) return fail(g, fn, "out of memory");
    memset(s, 0, sizeof *s);
    int32_t flags[3];
    int ok = take(&r, flags, sizeof flags) && take(&r, &s->time, 8) && take(&r, &s->last_successful_time, 8);
    for (int vr = 0; ok && vr < MODEL_N_VARIABLES; vr++) {
        mc_value *v = &s->values[vr];
        switch (MODEL_VARIABLES[vr].type) {
        case MC_REAL: ok = take(&r, &v->real, 8); break;
        case MC_STRING: {
            uint32_t n;
            ok = take(&r, &n, 4) && n <= r.left;
            if (!ok) break;
            v->string = host_alloc(&g->core.host, (size_t)n + 1, 1);
            ok = v->string && take(&r, v->string, n);
            if (ok) v->string[n] = '\0';
            break;
        }
        default: ok = take(&r, &v->integer, 4); break;
        }
    }
    uint64_t model_size = 0;
    ok = ok && take(&r, &model_size, 8) && model_size == r.left;
    int states = ST_INSTANTIATED | ST_INIT | ST_STEP | ST_TERMINATED | ST_ERROR;
    ok = ok && (flags[0] & states) && !(flags[0] & (flags[0] - 1)) && (flags[1] == 0 || flags[1] == 1);
    if (ok && model_size) {
        s->model_size = (size_t)model_size;
        s->model_bytes = host_alloc(&g->core.host, s->model_size, 1);
        ok = s->model_bytes && take(&r, s->model_bytes, s->model_size);
    }
    if (!ok) {
        snapshot_clear(&g->core.host, s);
        g->core.host.freeMemory(s);
        return fail(g, fn, "the serialized state is malformed (sizes or flags do not match its header)");
    }
    s->state = flags[0];
    s->set_up = flags[1];
    s->outputs_stale = flags[2] != 0;
    if (*FMUstate) {
        snapshot_clear(&g->core.host, (Snapshot *)*FMUstate);
        g->core.host.freeMemory(*FMUstate);
    }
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
