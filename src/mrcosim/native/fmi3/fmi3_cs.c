/* fmi3_cs.c: the FMI 3.0 layer of every native mrcosim FMU (co-simulation here, Model Exchange in
 * fmi3_me.c, included at the end), a thin translator over the FMI 2.0 layer (fmi2/fmi2_cs.c with
 * fmi2/fmi2_me.c).
 *
 * One instance core for both versions and both interfaces: this file includes fmi2_cs.c with its
 * fmi2* entry points left unexported (below), so an FMI 3.0 binary exports only
 * fmi3* symbols and every FMI 3.0 call runs the FMI 2.0 layer's code: the same state machine,
 * value-reference and type checks, model hooks, FMU state and serialized form. The model code
 * (fmus/<Name>/model.c) is compiled unchanged. What is translated here:
 *
 * - memory: FMI 3.0 has no allocation callbacks, so the FMI 2.0 core gets the C library's calloc and
 *   free as its allocateMemory / freeMemory (every allocation still goes through that one pair);
 * - logging: the core's fmi2 logger (variadic, '%' doubled) is relayed to logMessage as plain text,
 *   with the names of FMI 2.0 functions in messages replaced by the FMI 3.0 function called;
 * - types: Float64 is the FMI 2.0 Real, Int32 the Integer, Boolean (bool) the fmi2Boolean (int),
 *   String the String; the spec has no other type, so a value reference passed for Float32, Int8..
 *   UInt64 or Binary is refused as the core refuses a wrong type;
 * - the independent variable "time" (FMI 3.0 requires one): value reference MODEL_N_VARIABLES,
 *   read as the instance's time (Model Exchange: the time fmi3SetTime set), never set;
 * - fmi3InstantiateCoSimulation / fmi3InstantiateModelExchange = fmi2Instantiate with fmi2CoSimulation /
 *   fmi2ModelExchange; fmi3EnterInitializationMode = fmi2SetupExperiment + fmi2EnterInitializationMode;
 *   fmi3DoStep = fmi2DoStep with eventHandlingNeeded, terminateSimulation and earlyReturn false and
 *   lastSuccessfulTime from the core;
 * - what the modelDescription does not declare (scheduled execution, event mode in co-simulation,
 *   clocks, configuration mode, directional derivatives, variable dependencies) is refused with a
 *   message.
 */
#include <stdlib.h>

/* The FMI 2.0 entry points stay inside this binary (hidden, -fvisibility=hidden): fmi2Functions.h
 * would export them (fmpy's copy always does, whatever FMI2_FUNCTION_PREFIX says), so its include
 * guard is set here and only the FMI 2.0 types are taken. */
#define fmi2Functions_h
#include "fmi2TypesPlatform.h"
#include "fmi2FunctionTypes.h"
#define fmi2Version "2.0"
#include "fmi2_cs.c"

#include <stdbool.h>

#include "fmi3_api.h"

#define TIME_VR ((fmi3ValueReference)MODEL_N_VARIABLES)

typedef struct {
    Instance *inner;                  /* the FMI 2.0 core (fmi2_cs.c) */
    int model_exchange;               /* made by fmi3InstantiateModelExchange (the core knows it too) */
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback log_message;
} Instance3;

/* ------------------------------------------------------------------ memory and logging */

static void *c_calloc(size_t nmemb, size_t size) { return calloc(nmemb, size); }

/* FMI 2.0 function names in the core's messages -> the FMI 3.0 names (the rest: fmi2X -> fmi3X). */
static const char *const RENAMED[][2] = {
    {"fmi2GetReal", "fmi3GetFloat64"}, {"fmi2SetReal", "fmi3SetFloat64"},
    {"fmi2GetInteger", "fmi3GetInt32"}, {"fmi2SetInteger", "fmi3SetInt32"},
    {"fmi2Instantiate", "fmi3InstantiateCoSimulation"}, {"fmi2SetupExperiment", "fmi3EnterInitializationMode"},
    {"fmi2CoSimulation", "fmi3InstantiateCoSimulation"}, {"fmi2ModelExchange", "fmi3InstantiateModelExchange"},
    {"fmi2NewDiscreteStates", "fmi3UpdateDiscreteStates"}, {"fmi2GetDerivatives", "fmi3GetContinuousStateDerivatives"},
    {"fmi2GetFMUstate", "fmi3GetFMUState"}, {"fmi2SetFMUstate", "fmi3SetFMUState"},
    {"fmi2FreeFMUstate", "fmi3FreeFMUState"}, {"fmi2SerializedFMUstateSize", "fmi3SerializedFMUStateSize"},
    {"fmi2SerializeFMUstate", "fmi3SerializeFMUState"}, {"fmi2DeSerializeFMUstate", "fmi3DeserializeFMUState"},
};

static size_t rename_fmi2(const char *p, char *out, size_t room, int model_exchange) {
    size_t n = 4;
    while (p[n] && ((p[n] >= 'A' && p[n] <= 'Z') || (p[n] >= 'a' && p[n] <= 'z'))) n++;
    const char *name = NULL;
    for (size_t i = 0; i < sizeof RENAMED / sizeof RENAMED[0]; i++)
        if (strlen(RENAMED[i][0]) == n && strncmp(p, RENAMED[i][0], n) == 0) name = RENAMED[i][1];
    if (model_exchange && n == strlen("fmi2Instantiate") && strncmp(p, "fmi2Instantiate", n) == 0)
        name = "fmi3InstantiateModelExchange";
    char fallback[64];
    if (!name) {
        snprintf(fallback, sizeof fallback, "fmi3%.*s", (int)(n - 4), p + 4);
        name = fallback;
    }
    size_t k = strlen(name);
    if (k >= room) k = room - 1;
    memcpy(out, name, k);
    return n | (k << 16);
}

static void relay(fmi2ComponentEnvironment environment, fmi2String name, fmi2Status status, fmi2String category,
                  fmi2String message, ...) {
    (void)name;
    const Instance3 *w = environment;
    if (!w || !w->log_message || !message) return;
    char text[4096], out[4096];
    va_list args;
    va_start(args, message);
    vsnprintf(text, sizeof text, message, args);   /* undoes the core's '%' doubling */
    va_end(args);
    size_t k = 0;
    for (const char *p = text; *p && k + 1 < sizeof out;) {
        if (strncmp(p, "fmi2", 4) == 0 && p[4] >= 'A' && p[4] <= 'Z') {
            size_t packed = rename_fmi2(p, out + k, sizeof out - k, w->model_exchange);
            p += packed & 0xFFFF;
            k += packed >> 16;
        } else {
            out[k++] = *p++;
        }
    }
    out[k] = '\0';
    w->log_message(w->environment, (fmi3Status)status, category, out);
}

/* ------------------------------------------------------------------ guards */

#define W(instance) ((Instance3 *)(instance))
/* The core of instance, or return fmi3Error for a null instance. */
#define CORE(instance)                                   \
    Instance3 *w = W(instance);                          \
    if (!w || !w->inner) return fmi3Error;               \
    Instance *g = w->inner

static fmi3Status refuse(Instance *g, const char *fn, const char *why) {
    if (g->core.state == ST_FATAL) return (fmi3Status)fmi2_core_refuse_state(&g->core, fn, 0);
    return (fmi3Status)fmi2_core_fail(&g->core, fn, "%s", why);
}

/* The core's answer to a call of fn allowed in mask, or fmi2OK. */
static fmi3Status allowed(Instance *g, const char *fn, int mask) {
    if (g->core.state & mask) return fmi3OK;
    return (fmi3Status)fmi2_core_refuse_state(&g->core, fn, mask);
}

static fmi3Status scalars_only(Instance *g, const char *fn, size_t nvr, size_t nValues) {
    if (nvr == nValues) return fmi3OK;
    return (fmi3Status)fmi2_core_fail(&g->core, fn, "nValues is %zu for %zu value references: this FMU has "
                                      "no arrays, so the two must be equal", nValues, nvr);
}

/* A type the spec has no variable of: every value reference is wrong (as the core says for a type). */
static fmi3Status no_variables_of(fmi3Instance instance, const char *fn, const char *type,
                                  const fmi3ValueReference vr[], size_t nvr) {
    CORE(instance);
    fmi3Status status = allowed(g, fn, GETTER_STATES | SETTER_STATES);
    if (status != fmi3OK || nvr == 0) return status;
    if (!vr) return (fmi3Status)fmi2_core_fail(&g->core, fn, "a null pointer for valueReferences[]");
    if (vr[0] == TIME_VR)
        return (fmi3Status)fmi2_core_fail(&g->core, fn, "value reference %u ('time') is a Float64 variable, not %s",
                                          (unsigned)vr[0], type);
    if (vr[0] > TIME_VR)
        return (fmi3Status)fmi2_core_fail(&g->core, fn, "value reference %u is not a variable of %s; valid value "
                                          "references: 0..%d", (unsigned)vr[0], MODEL_NAME, MODEL_N_VARIABLES);
    const mc_variable *var = &MODEL_VARIABLES[vr[0]];
    static const char *const FMI3_TYPE[] = {"Float64", "Int32", "Boolean", "String"};
    return (fmi3Status)fmi2_core_fail(&g->core, fn, "value reference %u ('%s') is a %s variable, not %s",
                                      (unsigned)vr[0], var->name, FMI3_TYPE[var->type], type);
}

/* ------------------------------------------------------------------ common functions */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    CORE(instance);
    return (fmi3Status)fmi2SetDebugLogging(g, loggingOn ? fmi2True : fmi2False, nCategories, categories);
}

static void log_plain(fmi3InstanceEnvironment environment, fmi3LogMessageCallback log_message, const char *name,
                      const char *text) {
    if (!log_message) return;
    char message[1024];
    snprintf(message, sizeof message, "%s '%s': %s", MODEL_NAME, name ? name : "", text);
    log_message(environment, fmi3Error, "logStatusError", message);
}

/* The FMI 3.0 wrapper around an FMI 2.0 core instance of type (fmi2CoSimulation or fmi2ModelExchange). */
static fmi3Instance instantiate(fmi2Type type, const char *fn, fmi3String instanceName, fmi3String instantiationToken,
                                fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                fmi3InstanceEnvironment instanceEnvironment, fmi3LogMessageCallback logMessage) {
    Instance3 *w = calloc(1, sizeof *w);
    if (!w) {
        char text[128];
        snprintf(text, sizeof text, "%s: out of memory", fn);
        log_plain(instanceEnvironment, logMessage, instanceName, text);
        return NULL;
    }
    w->environment = instanceEnvironment;
    w->log_message = logMessage;
    w->model_exchange = type == fmi2ModelExchange;
    /* The core copies these callbacks; componentEnvironment brings its messages back here. resourcePath
     * is a native path in FMI 3.0 (a URI in 2.0): kept as given, the models read no resources. */
    fmi2CallbackFunctions callbacks = {relay, c_calloc, free, NULL, w};
    w->inner = fmi2Instantiate(instanceName, type, instantiationToken, resourcePath, &callbacks,
                               visible ? fmi2True : fmi2False, loggingOn ? fmi2True : fmi2False);
    if (!w->inner) {
        free(w);
        return NULL;
    }
    return w;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)earlyReturnAllowed, (void)requiredIntermediateVariables, (void)intermediateUpdate;
    if (eventModeUsed) {
        log_plain(instanceEnvironment, logMessage, instanceName, "fmi3InstantiateCoSimulation: eventModeUsed is "
                  "true, but this FMU has no event mode (hasEventMode is false)");
        return NULL;
    }
    if (nRequiredIntermediateVariables > 0) {
        log_plain(instanceEnvironment, logMessage, instanceName, "fmi3InstantiateCoSimulation: intermediate "
                  "variables were requested, but this FMU provides no intermediate update "
                  "(providesIntermediateUpdate is false)");
        return NULL;
    }
    return instantiate(fmi2CoSimulation, "fmi3InstantiateCoSimulation", instanceName, instantiationToken,
                       resourcePath, visible, loggingOn, instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn, (void)clockUpdate;
    (void)lockPreemption, (void)unlockPreemption;
    log_plain(instanceEnvironment, logMessage, instanceName, "fmi3InstantiateScheduledExecution: not supported: "
              "this FMU is for co-simulation and Model Exchange only");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    Instance3 *w = W(instance);
    if (!w) return;
    fmi2FreeInstance(w->inner);
    free(w);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    CORE(instance);
    fmi2Status status = fmi2SetupExperiment(g, toleranceDefined ? fmi2True : fmi2False, tolerance, startTime,
                                            stopTimeDefined ? fmi2True : fmi2False, stopTime);
    if (status != fmi2OK) return (fmi3Status)status;
    return (fmi3Status)fmi2EnterInitializationMode(g);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    CORE(instance);
    return (fmi3Status)fmi2ExitInitializationMode(g);
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    CORE(instance);
    return (fmi3Status)fmi2Terminate(g);
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    CORE(instance);
    return (fmi3Status)fmi2Reset(g);
}

/* ------------------------------------------------------------------ getters and setters */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[],
                          size_t nValues) {
    static const char fn[] = "fmi3GetFloat64";
    CORE(instance);
    if (scalars_only(g, fn, nvr, nValues) != fmi3OK) return fmi3Error;
    size_t i = 0;
    while (i < nvr) {
        if (vr && values && vr[i] == TIME_VR) {
            fmi3Status status = allowed(g, fn, GETTER_STATES);
            if (status != fmi3OK) return status;
            values[i++] = g->m.time;
            continue;
        }
        size_t n = 0;   /* the run of model variables from i (one call into the core) */
        while (i + n < nvr && !(vr && vr[i + n] == TIME_VR)) n++;
        fmi2Status status = fmi2GetReal(g, vr ? vr + i : NULL, n, values ? values + i : NULL);
        if (status != fmi2OK) return (fmi3Status)status;
        i += n;
    }
    return nvr ? fmi3OK : (fmi3Status)fmi2GetReal(g, vr, 0, values);
}

static fmi3Status refuse_time(Instance *g, const char *fn, const fmi3ValueReference vr[], size_t nvr) {
    for (size_t i = 0; vr && i < nvr; i++)
        if (vr[i] == TIME_VR)
            return (fmi3Status)fmi2_core_fail(&g->core, fn, "value reference %u ('time') is the independent "
                                              "variable: it cannot be set", (unsigned)TIME_VR);
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues) {
    static const char fn[] = "fmi3SetFloat64";
    CORE(instance);
    if (scalars_only(g, fn, nvr, nValues) != fmi3OK) return fmi3Error;
    fmi3Status status = allowed(g, fn, SETTER_STATES);
    if (status != fmi3OK) return status;
    if (refuse_time(g, fn, vr, nvr) != fmi3OK) return fmi3Error;
    return (fmi3Status)fmi2SetReal(g, vr, nvr, values);
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Int32 values[],
                        size_t nValues) {
    CORE(instance);
    if (scalars_only(g, "fmi3GetInt32", nvr, nValues) != fmi3OK) return fmi3Error;
    return (fmi3Status)fmi2GetInteger(g, vr, nvr, values);
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 values[],
                        size_t nValues) {
    CORE(instance);
    if (scalars_only(g, "fmi3SetInt32", nvr, nValues) != fmi3OK) return fmi3Error;
    return (fmi3Status)fmi2SetInteger(g, vr, nvr, values);
}

/* fmi3Boolean is a C99 bool, fmi2Boolean an int: one value at a time through the core. */
fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Boolean values[],
                          size_t nValues) {
    CORE(instance);
    if (scalars_only(g, "fmi3GetBoolean", nvr, nValues) != fmi3OK) return fmi3Error;
    if (nvr == 0 || !vr || !values) return (fmi3Status)fmi2GetBoolean(g, vr, nvr, NULL);
    for (size_t i = 0; i < nvr; i++) {
        fmi2Boolean value = fmi2False;
        fmi2Status status = fmi2GetBoolean(g, vr + i, 1, &value);
        if (status != fmi2OK) return (fmi3Status)status;
        values[i] = value != fmi2False;
    }
    return fmi3OK;
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Boolean values[], size_t nValues) {
    CORE(instance);
    if (scalars_only(g, "fmi3SetBoolean", nvr, nValues) != fmi3OK) return fmi3Error;
    if (nvr == 0 || !vr || !values) return (fmi3Status)fmi2SetBoolean(g, vr, nvr, NULL);
    for (size_t i = 0; i < nvr; i++) {
        fmi2Boolean value = values[i] ? fmi2True : fmi2False;
        fmi2Status status = fmi2SetBoolean(g, vr + i, 1, &value);
        if (status != fmi2OK) return (fmi3Status)status;
    }
    return fmi3OK;
}

fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3String values[],
                         size_t nValues) {
    CORE(instance);
    if (scalars_only(g, "fmi3GetString", nvr, nValues) != fmi3OK) return fmi3Error;
    return (fmi3Status)fmi2GetString(g, vr, nvr, values);
}

fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3String values[],
                         size_t nValues) {
    CORE(instance);
    if (scalars_only(g, "fmi3SetString", nvr, nValues) != fmi3OK) return fmi3Error;
    return (fmi3Status)fmi2SetString(g, vr, nvr, values);
}

/* The types this FMU has no variables of. */
#define NO_VARIABLES(Type, CType, Const)                                                                   \
    fmi3Status fmi3Get##Type(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,             \
                             CType values[], size_t nValues) {                                              \
        (void)values, (void)nValues;                                                                        \
        return no_variables_of(instance, "fmi3Get" #Type, #Type, vr, nvr);                                  \
    }                                                                                                       \
    fmi3Status fmi3Set##Type(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,             \
                             Const CType values[], size_t nValues) {                                        \
        (void)values, (void)nValues;                                                                        \
        return no_variables_of(instance, "fmi3Set" #Type, #Type, vr, nvr);                                  \
    }
NO_VARIABLES(Float32, fmi3Float32, const)
NO_VARIABLES(Int8, fmi3Int8, const)
NO_VARIABLES(UInt8, fmi3UInt8, const)
NO_VARIABLES(Int16, fmi3Int16, const)
NO_VARIABLES(UInt16, fmi3UInt16, const)
NO_VARIABLES(UInt32, fmi3UInt32, const)
NO_VARIABLES(Int64, fmi3Int64, const)
NO_VARIABLES(UInt64, fmi3UInt64, const)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[],
                         fmi3Binary values[], size_t nValues) {
    (void)valueSizes, (void)values, (void)nValues;
    return no_variables_of(instance, "fmi3GetBinary", "Binary", vr, nvr);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
    (void)valueSizes, (void)values, (void)nValues;
    return no_variables_of(instance, "fmi3SetBinary", "Binary", vr, nvr);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]) {
    (void)values;
    return no_variables_of(instance, "fmi3GetClock", "Clock", vr, nvr);
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]) {
    (void)values;
    return no_variables_of(instance, "fmi3SetClock", "Clock", vr, nvr);
}

/* ------------------------------------------------------------------ what this FMU does not declare */

#define NOT_DECLARED(fn, why)         \
    CORE(instance);                   \
    return refuse(g, fn, "not supported: " why)

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference, (void)nDependencies;
    NOT_DECLARED("fmi3GetNumberOfVariableDependencies", "the dependencies are in modelDescription.xml");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    (void)dependent, (void)elementIndicesOfDependent, (void)independents, (void)elementIndicesOfIndependents;
    (void)dependencyKinds, (void)nDependencies;
    NOT_DECLARED("fmi3GetVariableDependencies", "the dependencies are in modelDescription.xml");
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed, (void)sensitivity;
    (void)nSensitivity;
    NOT_DECLARED("fmi3GetDirectionalDerivative", "providesDirectionalDerivatives is false");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed, (void)sensitivity;
    (void)nSensitivity;
    NOT_DECLARED("fmi3GetAdjointDerivative", "providesAdjointDerivatives is false");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    NOT_DECLARED("fmi3EnterConfigurationMode", "this FMU has no structural parameters");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    NOT_DECLARED("fmi3ExitConfigurationMode", "this FMU has no structural parameters");
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                  fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    (void)vr, (void)nvr, (void)intervals, (void)qualifiers;
    NOT_DECLARED("fmi3GetIntervalDecimal", "this FMU has no clocks");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                   fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions, (void)qualifiers;
    NOT_DECLARED("fmi3GetIntervalFraction", "this FMU has no clocks");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                               fmi3Float64 shifts[]) {
    (void)vr, (void)nvr, (void)shifts;
    NOT_DECLARED("fmi3GetShiftDecimal", "this FMU has no clocks");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    NOT_DECLARED("fmi3GetShiftFraction", "this FMU has no clocks");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                  const fmi3Float64 intervals[]) {
    (void)vr, (void)nvr, (void)intervals;
    NOT_DECLARED("fmi3SetIntervalDecimal", "this FMU has no clocks");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                   const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    NOT_DECLARED("fmi3SetIntervalFraction", "this FMU has no clocks");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                               const fmi3Float64 shifts[]) {
    (void)vr, (void)nvr, (void)shifts;
    NOT_DECLARED("fmi3SetShiftDecimal", "this FMU has no clocks");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    NOT_DECLARED("fmi3SetShiftFraction", "this FMU has no clocks");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    NOT_DECLARED("fmi3EvaluateDiscreteStates", "this FMU has no clocks (providesEvaluateDiscreteStates is false)");
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    NOT_DECLARED("fmi3EnterStepMode", "this FMU has no event mode (hasEventMode is false)");
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                    const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues) {
    (void)vr, (void)nvr, (void)orders, (void)values, (void)nValues;
    NOT_DECLARED("fmi3GetOutputDerivatives", "maxOutputDerivativeOrder is 0");
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference, (void)activationTime;
    NOT_DECLARED("fmi3ActivateModelPartition", "scheduled execution");
}

/* ------------------------------------------------------------------ FMU state: the core's */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    CORE(instance);
    return (fmi3Status)fmi2GetFMUstate(g, (fmi2FMUstate *)FMUState);
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    CORE(instance);
    return (fmi3Status)fmi2SetFMUstate(g, (fmi2FMUstate)FMUState);
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    CORE(instance);
    return (fmi3Status)fmi2FreeFMUstate(g, (fmi2FMUstate *)FMUState);
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    CORE(instance);
    return (fmi3Status)fmi2SerializedFMUstateSize(g, (fmi2FMUstate)FMUState, size);
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size) {
    CORE(instance);
    return (fmi3Status)fmi2SerializeFMUstate(g, (fmi2FMUstate)FMUState, (fmi2Byte *)serializedState, size);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    CORE(instance);
    return (fmi3Status)fmi2DeSerializeFMUstate(g, (const fmi2Byte *)serializedState, size, (fmi2FMUstate *)FMUState);
}

/* ------------------------------------------------------------------ co-simulation */

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    static const char fn[] = "fmi3DoStep";
    CORE(instance);
    fmi3Status status = allowed(g, fn, ST_STEP);
    if (status != fmi3OK) return status;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime)
        return (fmi3Status)fmi2_core_fail(&g->core, fn, "a null pointer for %s",
                                          !eventHandlingNeeded ? "eventHandlingNeeded"
                                          : !terminateSimulation ? "terminateSimulation"
                                          : !earlyReturn ? "earlyReturn" : "lastSuccessfulTime");
    status = (fmi3Status)fmi2DoStep(g, currentCommunicationPoint, communicationStepSize,
                                    noSetFMUStatePriorToCurrentPoint ? fmi2True : fmi2False);
    *eventHandlingNeeded = false;
    *terminateSimulation = false;
    *earlyReturn = false;
    *lastSuccessfulTime = g->last_successful_time;
    return status;
}

/* ------------------------------------------------------------------ Model Exchange */

#include "fmi3_me.c"
