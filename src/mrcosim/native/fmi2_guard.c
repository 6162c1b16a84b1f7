/* fmi2_guard.c: the FMI 2.0 layer in front of the pythonfmu runtime.
 *
 * Built by mrcosim.build once per FMU as binaries/linux64/<Model>.so. The
 * pythonfmu 0.7.0 binary is shipped next to it as <Model>_pythonfmu.so; this
 * library loads it and forwards every FMI 2.0 co-simulation call to it,
 * adding what the pythonfmu runtime cannot give (mrcosim.fmi_slave says why):
 *
 * - the FMI 2.0 co-simulation state machine per instance: instantiated,
 *   initializationMode, stepComplete, terminated, error, fatal (FMI 2.0
 *   section 4.2.4; doStep is synchronous, so stepInProgress never exists,
 *   and stepFailed is not reached because a refused step is fmi2Error). A
 *   call not allowed in the current state returns fmi2Error with a message;
 * - value references and types checked against a table compiled in from the
 *   component spec (mrcosim_model.h, written by mrcosim.build): an unknown
 *   value reference, a wrong type, setting an output, setting a fixed
 *   parameter after initialization give fmi2Error naming the reference, and
 *   so does a String value that is not UTF-8 (Python could not take it);
 * - the GUID compiled in (MRCOSIM_GUID) compared in fmi2Instantiate: another
 *   GUID gives NULL and a message;
 * - status mapping: the slave returns False from do_step only after logging
 *   why (NaN input, refused step), which pythonfmu reports as fmi2Discard;
 *   here it is fmi2Error. A Python exception is fmi2Fatal in pythonfmu; when
 *   it is an FmuRefusal (raised only through SpecSlave._refusal, which logs
 *   the reason with category mrcosimRefusal and keeps the Python objects
 *   alive across pythonfmu's double release) the instance is sound, so it
 *   becomes fmi2Error (invalid parameter at fmi2ExitInitializationMode) and
 *   fmi2Reset re-creates the Python slave.
 *   Any other exception stays fmi2Fatal: the instance accepts no further
 *   call, and fmi2FreeInstance does not release the pythonfmu instance,
 *   because pythonfmu already released its Python objects and a second
 *   release crashes the process.
 *
 * The error state follows FMI 2.0 section 2.1.3: after fmi2Error the
 * instance cannot continue; fmi2Reset, fmi2FreeInstance, fmi2SetDebugLogging
 * and the fmi2GetXXX functions (for inspection) are the calls left.
 *
 * Answered here without pythonfmu: the FMU state, directional derivative,
 * input/output derivative and cancel-step functions are fmi2Error (the
 * modelDescription declares none of these capabilities); fmi2GetXXXStatus
 * is fmi2Discard ("not able to return the status") except
 * fmi2GetRealStatus(fmi2LastSuccessfulTime), which is forwarded. An output
 * with initial="exact" (the Vehicle's states) can be set where FMI 2.0
 * allows it, in instantiated and initializationMode: its start value, from
 * which the model starts; other outputs are refused. A non-finite start or
 * stop time (fmi2SetupExperiment) or communication point / step size
 * (fmi2DoStep) is fmi2Error here, before Python sees it.
 *
 * Logging: the pythonfmu instance always logs everything to this library,
 * which passes warnings, errors and fatal messages to the host's logger
 * always, and the others only when debug logging is on (and, with
 * categories set by fmi2SetDebugLogging, in those categories). A message
 * without a category gets logStatus<Status> (logAll for fmi2OK). Messages
 * are passed as the logger's format string with every '%' doubled, so a
 * '%' in a message is printed, not interpreted.
 *
 * The constructor re-opens libpython (MRCOSIM_LIBPYTHON) with RTLD_GLOBAL
 * before it loads the pythonfmu binary with RTLD_NOW | RTLD_LOCAL: hosts
 * that dlopen the FMU with RTLD_LOCAL (FMI Library, OMSimulator, a plain C
 * program) would otherwise load libpython into a local scope, and Python's
 * own extension modules fail with "undefined symbol: PyFloat_Type". A load
 * failure is reported by fmi2Instantiate (NULL and a message). The
 * pythonfmu binary is never unloaded (its Python interpreter is finalised
 * by its own destructor at process exit).
 *
 * pythonfmu 0.7.0 defect worked around at load: its global
 * std::shared_ptr<PyState> is destroyed by a C++ exit handler, and its ELF
 * destructor (onLibraryUnload -> finalizePythonInterpreter, which assigns
 * nullptr to that shared_ptr) runs after it, in _dl_fini: it decrements the
 * reference count inside the freed control block (valgrind: "Invalid read of
 * size 4 ... in finalizePythonInterpreter", a block of 128 bytes freed by
 * __run_exit_handlers) and can release it a second time. Where glibc has put
 * that block in a bin, the count overlaps the bin's list pointer, and the
 * process aborts after main with "corrupted double-linked list" (seen in 4 of
 * 7 runs of tools/bench_fmus.py). The first time this library loads a
 * pythonfmu binary it registers finalizePythonInterpreter itself as an exit
 * handler (__cxa_atexit with no DSO: it runs at exit only, never at a
 * dlclose of this library, and its code is pythonfmu's, which is never
 * unloaded). Exit handlers run in reverse order of registration, so it runs
 * before pythonfmu's own static destructor: the PyState is released once,
 * there, and the destructor and the late fini call then see an empty pointer.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmi2_common.h"   /* states, logging, checks shared with the native layer (fmi2/) */

#ifndef MRCOSIM_GUID
#error "define MRCOSIM_GUID as the GUID of modelDescription.xml, braces included"
#endif
#ifndef MRCOSIM_INNER
#error "define MRCOSIM_INNER as the file name of the pythonfmu binary next to this one"
#endif
#ifndef MRCOSIM_LIBPYTHON
#error "define MRCOSIM_LIBPYTHON as the libpython soname"
#endif

/* The log category of mrcosim.fmi_slave's SpecSlave._refusal: the message before a deliberate,
 * compensated exception (pythonfmu flushes the slave's log queue before it reports the exception as
 * fmi2Fatal, and its own fatal message does not say which exception it was). */
#define REFUSAL_CATEGORY "mrcosimRefusal"

enum { T_REAL, T_INTEGER, T_BOOLEAN, T_STRING };
enum { C_PARAMETER, C_CALCULATED_PARAMETER, C_INPUT, C_OUTPUT, C_LOCAL, C_INDEPENDENT };
enum { V_CONSTANT, V_FIXED, V_TUNABLE, V_DISCRETE, V_CONTINUOUS };
enum { I_NONE, I_EXACT, I_APPROX, I_CALCULATED };

typedef struct {
    const char *name;
    int type, causality, variability, initial;
} mrcosim_variable;

/* MRCOSIM_MODEL_NAME, MRCOSIM_N_VARIABLES, MRCOSIM_VARIABLES[] (index = value reference) */
#include "mrcosim_model.h"

static const char *const TYPE_NAMES[] = {"Real", "Integer", "Boolean", "String"};

/* ------------------------------------------------------------------ states */

/* ------------------------------------------------------------------ the pythonfmu binary */

static struct {
    fmi2InstantiateTYPE *Instantiate;
    fmi2FreeInstanceTYPE *FreeInstance;
    fmi2SetupExperimentTYPE *SetupExperiment;
    fmi2EnterInitializationModeTYPE *EnterInitializationMode;
    fmi2ExitInitializationModeTYPE *ExitInitializationMode;
    fmi2TerminateTYPE *Terminate;
    fmi2ResetTYPE *Reset;
    fmi2GetRealTYPE *GetReal;
    fmi2GetIntegerTYPE *GetInteger;
    fmi2GetBooleanTYPE *GetBoolean;
    fmi2GetStringTYPE *GetString;
    fmi2SetRealTYPE *SetReal;
    fmi2SetIntegerTYPE *SetInteger;
    fmi2SetBooleanTYPE *SetBoolean;
    fmi2SetStringTYPE *SetString;
    fmi2DoStepTYPE *DoStep;
    fmi2GetRealStatusTYPE *GetRealStatus;
} inner;

static char load_error[PATH_MAX + 1024];

extern int __cxa_atexit(void (*func)(void *), void *arg, void *dso_handle);   /* glibc, C++ ABI */

#define RESOLVE(field)                                                                       \
    do {                                                                                     \
        *(void **)(&inner.field) = dlsym(handle, "fmi2" #field);                             \
        if (!inner.field) {                                                                  \
            snprintf(load_error, sizeof load_error, "%s has no symbol fmi2" #field, path);   \
            return;                                                                          \
        }                                                                                    \
    } while (0)

__attribute__((constructor)) static void guard_load(void) {
    /* A failure here shows again, with the reason, as the dlopen error of the pythonfmu binary. */
    (void)dlopen(MRCOSIM_LIBPYTHON, RTLD_NOW | RTLD_GLOBAL);
    Dl_info info;
    char self[PATH_MAX], path[PATH_MAX + sizeof MRCOSIM_INNER + 1];
    if (!dladdr((void *)load_error, &info) || !info.dli_fname || !realpath(info.dli_fname, self)) {
        snprintf(load_error, sizeof load_error, "cannot find the path of the FMU binary itself (dladdr)");
        return;
    }
    char *slash = strrchr(self, '/');
    if (slash) *slash = '\0';
    snprintf(path, sizeof path, "%s/%s", self, MRCOSIM_INNER);
    int first_load = dlopen(path, RTLD_NOW | RTLD_NOLOAD) == NULL;
    void *handle = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!handle) {
        const char *why = dlerror();
        snprintf(load_error, sizeof load_error, "%s", why ? why : path);
        return;
    }
    if (first_load) {
        /* file comment: finalizePythonInterpreter(void) as an exit handler, before pythonfmu's static
         * destructor. Called with one ignored argument (in a register on every ABI this is built for). */
        void (*finalize)(void);
        *(void **)(&finalize) = dlsym(handle, "finalizePythonInterpreter");
        if (finalize) __cxa_atexit((void (*)(void *))(void (*)(void))finalize, NULL, NULL);
    }
    RESOLVE(Instantiate);
    RESOLVE(FreeInstance);
    RESOLVE(SetupExperiment);
    RESOLVE(EnterInitializationMode);
    RESOLVE(ExitInitializationMode);
    RESOLVE(Terminate);
    RESOLVE(Reset);
    RESOLVE(GetReal);
    RESOLVE(GetInteger);
    RESOLVE(GetBoolean);
    RESOLVE(GetString);
    RESOLVE(SetReal);
    RESOLVE(SetInteger);
    RESOLVE(SetBoolean);
    RESOLVE(SetString);
    RESOLVE(DoStep);
    RESOLVE(GetRealStatus);
}

/* ------------------------------------------------------------------ instances and logging */

typedef struct {
    fmi2_core core;                  /* names, the host's callbacks, state, debug logging (fmi2/fmi2_common.h) */
    fmi2CallbackFunctions to_inner;  /* what the pythonfmu instance gets: our logger, env = this */
    fmi2Component inner;
    int refused;                     /* the slave logged a refusal (REFUSAL_CATEGORY) in this call */
} Guard;

#define GUARD(c, fn, mask) FMI2_GUARD(Guard, c, fn, mask)
#define fail(g, ...) fmi2_core_fail(&(g)->core, __VA_ARGS__)
#define glog(g, ...) fmi2_core_log(&(g)->core, __VA_ARGS__)

/* The logger the pythonfmu instance calls. pythonfmu 0.7.0 passes finished text (no arguments). */
static void inner_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                         fmi2String message, ...) {
    Guard *g = (Guard *)env;
    (void)name;
    if (!g || !message) return;
    if (category && strcmp(category, REFUSAL_CATEGORY) == 0) {
        g->refused = 1;
        category = fmi2_status_category(status);
    } else if (status == fmi2Fatal && g->refused) {
        return;   /* pythonfmu's "Fatal py exception encountered" for the refusal: the guard reports it */
    }
    if (fmi2_core_wanted(&g->core, status, category && *category ? category : NULL))
        fmi2_emit(&g->core.host, g->core.name, status, category && *category ? category : NULL, message);
}

/* The status of a forwarded call, mapped (file comment); next: the state after success, 0 = unchanged. */
static fmi2Status after_inner(Guard *g, const char *fn, fmi2Status s, int next) {
    int refused = g->refused;
    g->refused = 0;
    switch (s) {
    case fmi2OK:
    case fmi2Warning:
        if (next) g->core.state = next;
        return s;
    case fmi2Fatal:
        if (!refused) {
            g->core.state = ST_FATAL;
            return fmi2Fatal;
        }
        return fail(g, fn, "refused by the model (reason above)");
    case fmi2Discard:
        return fail(g, fn, "step refused by the model (reason above)");
    default:
        if (g->core.state != ST_ERROR) glog(g, fmi2Error, "%s: returned fmi2Error%s", fn, ERROR_STATE_NOTE);
        g->core.state = ST_ERROR;
        return fmi2Error;
    }
}

#define FORWARD(fn, next, call)              \
    do {                                     \
        g->refused = 0;                      \
        fmi2Status s_ = (call);              \
        return after_inner(g, fn, s_, next); \
    } while (0)

/* ------------------------------------------------------------------ value references */

/* Why variable var cannot be set in state, or NULL if it can (FMI 2.0 section 4.2.4). */
static const char *set_refusal(const mrcosim_variable *var, int state) {
    if (var->causality == C_OUTPUT && var->initial == I_EXACT)   /* a start value (file comment) */
        return state & (ST_INSTANTIATED | ST_INIT) ? NULL :
               "is an output: its start value can only be set before fmi2ExitInitializationMode";
    if (var->causality == C_OUTPUT || var->causality == C_CALCULATED_PARAMETER || var->causality == C_LOCAL ||
        var->causality == C_INDEPENDENT)
        return "is computed by the FMU and cannot be set";
    if (var->variability == V_CONSTANT) return "is a constant";
    if (var->causality == C_INPUT) return NULL;
    /* a parameter */
    if (state == ST_INSTANTIATED) return var->initial == I_EXACT || var->initial == I_APPROX ? NULL :
                                         "has no start value to set";
    if (state == ST_INIT) return var->initial == I_EXACT ? NULL : "cannot be set in initializationMode";
    if (var->variability == V_TUNABLE) return NULL;
    return "is a fixed parameter: it can only be set before fmi2ExitInitializationMode";
}

static fmi2Status check_references(Guard *g, const char *fn, const fmi2ValueReference vr[], size_t nvr,
                                   const void *values, int type, int setting) {
    if (nvr > 0 && (!vr || !values)) return fail(g, fn, "a null pointer for %s", !vr ? "vr[]" : "value[]");
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= (fmi2ValueReference)MRCOSIM_N_VARIABLES)
            return fail(g, fn, "value reference %u is not a variable of %s; valid value references: 0..%d",
                        (unsigned)vr[i], MRCOSIM_MODEL_NAME, MRCOSIM_N_VARIABLES - 1);
        const mrcosim_variable *var = &MRCOSIM_VARIABLES[vr[i]];
        if (var->type != type)
            return fail(g, fn, "value reference %u ('%s') is a %s variable, not %s", (unsigned)vr[i], var->name,
                        TYPE_NAMES[var->type], TYPE_NAMES[type]);
        if (setting) {
            const char *why = set_refusal(var, g->core.state);
            if (why) return fail(g, fn, "value reference %u ('%s') %s", (unsigned)vr[i], var->name, why);
            if (type == T_STRING && !((const fmi2String *)values)[i])
                return fail(g, fn, "a null pointer as the value of '%s'", var->name);
            if (type == T_STRING && !fmi2_valid_utf8((const unsigned char *)((const fmi2String *)values)[i]))
                return fail(g, fn, "the value of '%s' is not valid UTF-8", var->name);
        }
    }
    return fmi2OK;
}

/* ------------------------------------------------------------------ FMI 2.0: common functions */

FMI2_SHARED_FUNCTIONS(Guard)

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    const char *name = instanceName ? instanceName : "";
    if (!functions) return NULL;   /* nowhere to say why */
    if (fmi2_blank(name)) {
        fmi2_log_host(functions, MRCOSIM_MODEL_NAME, name, fmi2Error, "fmi2Instantiate: instanceName must be a non-empty string");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        fmi2_log_host(functions, MRCOSIM_MODEL_NAME, name, fmi2Error, "fmi2Instantiate: fmuType %d is not supported: this FMU is for "
                 "co-simulation only (fmi2CoSimulation = %d)", (int)fmuType, (int)fmi2CoSimulation);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, MRCOSIM_GUID) != 0) {
        fmi2_log_host(functions, MRCOSIM_MODEL_NAME, name, fmi2Error, "fmi2Instantiate: GUID %s is not this FMU's GUID %s: the "
                 "modelDescription.xml used and this binary are from different builds", fmuGUID ? fmuGUID : "(null)",
                 MRCOSIM_GUID);
        return NULL;
    }
    if (!fmuResourceLocation) {
        fmi2_log_host(functions, MRCOSIM_MODEL_NAME, name, fmi2Error, "fmi2Instantiate: fmuResourceLocation is a null pointer; the FMU "
                 "needs its resources/ folder (the Python code)");
        return NULL;
    }
    if (load_error[0] || !inner.Instantiate) {
        fmi2_log_host(functions, MRCOSIM_MODEL_NAME, name, fmi2Error, "fmi2Instantiate: cannot load the pythonfmu runtime %s: %s (the FMU "
                 "needs CPython's %s findable by the dynamic loader, e.g. its folder on LD_LIBRARY_PATH)",
                 MRCOSIM_INNER, load_error[0] ? load_error : "not loaded", MRCOSIM_LIBPYTHON);
        return NULL;
    }
    Guard *g = calloc(1, sizeof *g);
    if (!g || !(g->core.name = strdup(name))) {
        free(g);
        fmi2_log_host(functions, MRCOSIM_MODEL_NAME, name, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    g->core.host = *functions;
    g->core.model_name = MRCOSIM_MODEL_NAME;
    g->to_inner = *functions;
    g->to_inner.logger = inner_logger;
    g->to_inner.componentEnvironment = g;
    if (!g->to_inner.allocateMemory) g->to_inner.allocateMemory = calloc;
    if (!g->to_inner.freeMemory) g->to_inner.freeMemory = free;
    g->core.logging_on = loggingOn == fmi2True;
    g->core.state = ST_INSTANTIATED;
    /* pythonfmu keeps the pointer to to_inner (it lives as long as g) and always logs: we filter */
    g->inner = inner.Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, &g->to_inner, visible, fmi2True);
    if (!g->inner) {
        glog(g, fmi2Error, "fmi2Instantiate: the pythonfmu runtime could not create the instance (reason above)");
        free(g->core.name);
        free(g);
        return NULL;
    }
    return g;
}

void fmi2FreeInstance(fmi2Component c) {
    Guard *g = (Guard *)c;
    if (!g) return;
    if (g->core.state == ST_FATAL)
        glog(g, fmi2Warning, "fmi2FreeInstance: the pythonfmu instance is left allocated after fmi2Fatal: "
                             "pythonfmu 0.7.0 released its Python objects when the error occurred, and releasing "
                             "them again would crash the process");
    else
        inner.FreeInstance(g->inner);
    fmi2_core_free_categories(&g->core);
    free(g->core.name);
    free(g);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    GUARD(c, "fmi2SetupExperiment", ST_INSTANTIATED);
    if (!isfinite(startTime) || (stopTimeDefined && !isfinite(stopTime)))
        return fail(g, "fmi2SetupExperiment", "start time %g s and stop time %g s must be finite", startTime,
                    stopTimeDefined ? stopTime : 0.0);
    FORWARD("fmi2SetupExperiment", 0,
            inner.SetupExperiment(g->inner, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    GUARD(c, "fmi2EnterInitializationMode", ST_INSTANTIATED);
    FORWARD("fmi2EnterInitializationMode", ST_INIT, inner.EnterInitializationMode(g->inner));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    GUARD(c, "fmi2ExitInitializationMode", ST_INIT);
    FORWARD("fmi2ExitInitializationMode", ST_STEP, inner.ExitInitializationMode(g->inner));
}

fmi2Status fmi2Terminate(fmi2Component c) {
    GUARD(c, "fmi2Terminate", ST_STEP);
    FORWARD("fmi2Terminate", ST_TERMINATED, inner.Terminate(g->inner));
}

fmi2Status fmi2Reset(fmi2Component c) {
    GUARD(c, "fmi2Reset", ALL_BUT_FATAL);
    /* pythonfmu re-creates the Python slave; safe after a refusal (file comment) */
    FORWARD("fmi2Reset", ST_INSTANTIATED, inner.Reset(g->inner));
}

/* ------------------------------------------------------------------ getters and setters */

#define GETTER(Type, ctype, type_id)                                                                    \
    fmi2Status fmi2Get##Type(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, ctype value[]) { \
        GUARD(c, "fmi2Get" #Type, GETTER_STATES);                                                       \
        if (check_references(g, "fmi2Get" #Type, vr, nvr, value, type_id, 0) != fmi2OK) return fmi2Error; \
        if (nvr == 0) return fmi2OK;                                                                    \
        FORWARD("fmi2Get" #Type, 0, inner.Get##Type(g->inner, vr, nvr, value));                        \
    }

#define SETTER(Type, ctype, type_id)                                                                          \
    fmi2Status fmi2Set##Type(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const ctype value[]) { \
        GUARD(c, "fmi2Set" #Type, SETTER_STATES);                                                             \
        if (check_references(g, "fmi2Set" #Type, vr, nvr, value, type_id, 1) != fmi2OK) return fmi2Error;     \
        if (nvr == 0) return fmi2OK;                                                                          \
        FORWARD("fmi2Set" #Type, 0, inner.Set##Type(g->inner, vr, nvr, value));                              \
    }

GETTER(Real, fmi2Real, T_REAL)
GETTER(Integer, fmi2Integer, T_INTEGER)
GETTER(Boolean, fmi2Boolean, T_BOOLEAN)
GETTER(String, fmi2String, T_STRING)
SETTER(Real, fmi2Real, T_REAL)
SETTER(Integer, fmi2Integer, T_INTEGER)
SETTER(Boolean, fmi2Boolean, T_BOOLEAN)
SETTER(String, fmi2String, T_STRING)

/* ------------------------------------------------------------------ not supported (modelDescription.xml) */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    GUARD(c, "fmi2GetFMUstate", ALL_BUT_FATAL);
    (void)FMUstate;
    return fail(g, "fmi2GetFMUstate", "not supported: canGetAndSetFMUstate is false");
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    GUARD(c, "fmi2SetFMUstate", ALL_BUT_FATAL);
    (void)FMUstate;
    return fail(g, "fmi2SetFMUstate", "not supported: canGetAndSetFMUstate is false");
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    GUARD(c, "fmi2FreeFMUstate", ALL_BUT_FATAL);
    (void)FMUstate;
    return fail(g, "fmi2FreeFMUstate", "not supported: canGetAndSetFMUstate is false");
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    GUARD(c, "fmi2SerializedFMUstateSize", ALL_BUT_FATAL);
    (void)FMUstate;
    (void)size;
    return fail(g, "fmi2SerializedFMUstateSize", "not supported: canSerializeFMUstate is false");
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    GUARD(c, "fmi2SerializeFMUstate", ALL_BUT_FATAL);
    (void)FMUstate;
    (void)serializedState;
    (void)size;
    return fail(g, "fmi2SerializeFMUstate", "not supported: canSerializeFMUstate is false");
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    GUARD(c, "fmi2DeSerializeFMUstate", ALL_BUT_FATAL);
    (void)serializedState;
    (void)size;
    (void)FMUstate;
    return fail(g, "fmi2DeSerializeFMUstate", "not supported: canSerializeFMUstate is false");
}

/* ------------------------------------------------------------------ co-simulation */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    GUARD(c, "fmi2DoStep", ST_STEP);
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize) || !isfinite(currentCommunicationPoint))
        return fail(g, "fmi2DoStep", "communication point %.9g s and step size %g s must be finite, the step size > 0",
                    currentCommunicationPoint, communicationStepSize);
    FORWARD("fmi2DoStep", 0,
            inner.DoStep(g->inner, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint));
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    GUARD(c, "fmi2GetRealStatus", STATUS_STATES);
    if (!value) return fail(g, "fmi2GetRealStatus", "a null pointer for value");
    if (s != fmi2LastSuccessfulTime) return fmi2_core_no_status(&g->core, "fmi2GetRealStatus", (int)s);
    FORWARD("fmi2GetRealStatus", 0, inner.GetRealStatus(g->inner, s, value));
}
