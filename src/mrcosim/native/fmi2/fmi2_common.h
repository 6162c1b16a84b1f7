/* fmi2_common.h: what both FMI 2.0 layers of mrcosim share, the native flavour's (fmi2_cs.c) and the
 * Python flavour's guard in front of pythonfmu (../fmi2_guard.c): the co-simulation states (FMI 2.0
 * section 4.2.4) with the calls each allows, log categories and '%'-safe emission to the host's
 * logger, and the checks of a String value and an instance name; the instance core both keep
 * (fmi2_core: names, the host's callbacks, state, debug logging) with the error and state-refusal
 * paths over it; and the FMI functions both answer the same way (FMI2_SHARED_FUNCTIONS).
 * Header-only (static inline), C99.
 */
#ifndef MRCOSIM_FMI2_COMMON_H
#define MRCOSIM_FMI2_COMMON_H

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

/* doStep is synchronous: stepInProgress never exists; a refused step is fmi2Error (error state).
 * ST_EVENT and ST_CONT are Model Exchange's eventMode and continuousTimeMode (FMI 2.0 section 3.2.3),
 * which a co-simulation instance never enters (and ST_STEP is co-simulation's only). */
enum {
    ST_INSTANTIATED = 1, ST_INIT = 2, ST_STEP = 4, ST_TERMINATED = 8, ST_ERROR = 16, ST_FATAL = 32,
    ST_EVENT = 64, ST_CONT = 128
};
#define CS_STATES (ST_INSTANTIATED | ST_INIT | ST_STEP | ST_TERMINATED | ST_ERROR)
#define ME_STATES (ST_INSTANTIATED | ST_INIT | ST_EVENT | ST_CONT | ST_TERMINATED | ST_ERROR)
#define ALL_BUT_FATAL (CS_STATES | ME_STATES)
#define GETTER_STATES (ST_INIT | ST_STEP | ST_EVENT | ST_CONT | ST_TERMINATED | ST_ERROR)
#define SETTER_STATES (ST_INSTANTIATED | ST_INIT | ST_STEP | ST_EVENT | ST_CONT)
#define STATUS_STATES (ST_STEP | ST_TERMINATED)

#define ERROR_STATE_NOTE \
    "; the instance is now in the error state: only fmi2Reset, fmi2FreeInstance, fmi2SetDebugLogging " \
    "and the fmi2Get functions are allowed"

static inline const char *fmi2_state_name(int state) {
    switch (state) {
    case ST_INSTANTIATED: return "instantiated";
    case ST_INIT: return "initializationMode";
    case ST_STEP: return "stepComplete";
    case ST_TERMINATED: return "terminated";
    case ST_ERROR: return "error";
    case ST_EVENT: return "eventMode";
    case ST_CONT: return "continuousTimeMode";
    default: return "fatal";
    }
}

/* "instantiated, initializationMode" for a mask of states, into buffer. */
static inline const char *fmi2_allowed_states(int mask, char *buffer, size_t size) {
    buffer[0] = '\0';
    for (int bit = ST_INSTANTIATED; bit <= ST_CONT; bit <<= 1) {
        if (!(mask & bit) || bit == ST_FATAL) continue;
        if (*buffer) strncat(buffer, ", ", size - strlen(buffer) - 1);
        strncat(buffer, fmi2_state_name(bit), size - strlen(buffer) - 1);
    }
    return buffer;
}

/* The category of a message without one: logStatus<Status>, logAll for fmi2OK. */
static inline const char *fmi2_status_category(fmi2Status status) {
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    case fmi2Pending: return "logStatusPending";
    default: return "logAll";
    }
}

/* Send text (not a format) to the host's logger: it is passed as the format string with every '%'
 * doubled, so a '%' in a message is printed, not interpreted. Truncated beyond 4 KiB. */
static inline void fmi2_emit(const fmi2CallbackFunctions *host, const char *name, fmi2Status status,
                             const char *category, const char *text) {
    if (!host || !host->logger) return;
    char escaped[4096];
    size_t k = 0;
    for (const char *p = text; *p && k + 2 < sizeof escaped; p++) {
        escaped[k++] = *p;
        if (*p == '%') escaped[k++] = '%';
    }
    escaped[k] = '\0';
    host->logger(host->componentEnvironment, name, status, category ? category : fmi2_status_category(status),
                 escaped);
}

/* Whether a message of status (and category) reaches the host: warnings, errors and fatal always,
 * the rest only with debug logging on and, if categories were given, in one of them (or logAll). */
static inline int fmi2_wanted(int logging_on, size_t n_categories, char *const categories[], fmi2Status status,
                              const char *category) {
    if (status == fmi2Warning || status == fmi2Error || status == fmi2Fatal) return 1;
    if (!logging_on) return 0;
    if (n_categories == 0) return 1;
    const char *cat = category ? category : fmi2_status_category(status);
    for (size_t i = 0; i < n_categories; i++)
        if (strcmp(categories[i], cat) == 0 || strcmp(categories[i], "logAll") == 0) return 1;
    return 0;
}

/* A String value must be UTF-8 (the Python flavour could not take anything else; both refuse it). */
static inline int fmi2_valid_utf8(const unsigned char *p) {
    while (*p) {
        int n = *p < 0x80 ? 0 : (*p >> 5) == 0x6 ? 1 : (*p >> 4) == 0xE ? 2 : (*p >> 3) == 0x1E ? 3 : -1;
        if (n < 0 || (n == 1 && *p < 0xC2) || (n == 3 && *p > 0xF4)) return 0;
        unsigned cp = n == 0 ? *p : *p & (0x3Fu >> n);
        for (int k = 1; k <= n; k++) {
            if ((p[k] & 0xC0) != 0x80) return 0;
            cp = (cp << 6) | (p[k] & 0x3Fu);
        }
        if ((n == 2 && (cp < 0x800 || (cp >= 0xD800 && cp <= 0xDFFF))) || (n == 3 && (cp < 0x10000 || cp > 0x10FFFF)))
            return 0;
        p += n + 1;
    }
    return 1;
}

static inline int fmi2_blank(const char *s) {
    for (; *s; s++)
        if (*s != ' ' && *s != '\t' && *s != '\n' && *s != '\r') return 0;
    return 1;
}

/* ------------------------------------------------------------------ the instance core */

typedef struct {
    const char *model_name;         /* MODEL_NAME: the first word of every message */
    char *name;                     /* the instance name (allocated by the layer) */
    fmi2CallbackFunctions host;     /* the host's callbacks, copied */
    int state;                      /* ST_* */
    int model_exchange;             /* instantiated as fmi2ModelExchange (0: co-simulation) */
    int logging_on;
    size_t n_categories;
    char **categories;
} fmi2_core;

/* The host's allocateMemory / freeMemory (the native layer requires them; the guard falls back to
 * calloc / free for hosts without them, which FMI 2.0 does not allow but some hosts do). */
static inline void *fmi2_core_alloc(const fmi2_core *c, size_t nmemb, size_t size) {
    if (nmemb == 0 || size == 0) nmemb = size = 1;
    if (nmemb > (size_t)-1 / size) return NULL;
    return c->host.allocateMemory ? c->host.allocateMemory(nmemb, size) : calloc(nmemb, size);
}

static inline void fmi2_core_free(const fmi2_core *c, void *pointer) {
    if (!pointer) return;
    if (c->host.freeMemory) c->host.freeMemory(pointer);
    else free(pointer);
}

/* "<Model> '<instance>': <message>" to a host logger (category NULL: logStatus<Status>). */
static inline void fmi2_vlog_host(const fmi2CallbackFunctions *host, const char *model, const char *name,
                                  fmi2Status status, const char *fmt, va_list args) {
    char text[2048];
    int k = snprintf(text, sizeof text, "%s '%s': ", model, name);
    if (k < 0) return;
    if ((size_t)k < sizeof text) vsnprintf(text + k, sizeof text - (size_t)k, fmt, args);
    fmi2_emit(host, name, status, NULL, text);
}

static inline void fmi2_log_host(const fmi2CallbackFunctions *host, const char *model, const char *name,
                                 fmi2Status status, const char *fmt, ...) {
    va_list args;
    va_start(args, fmt);
    fmi2_vlog_host(host, model, name, status, fmt, args);
    va_end(args);
}

static inline int fmi2_core_wanted(const fmi2_core *c, fmi2Status status, const char *category) {
    return fmi2_wanted(c->logging_on, c->n_categories, c->categories, status, category);
}

/* A message of the instance, if wanted (fmi2_wanted). */
static inline void fmi2_core_vlog(const fmi2_core *c, fmi2Status status, const char *fmt, va_list args) {
    if (fmi2_core_wanted(c, status, NULL)) fmi2_vlog_host(&c->host, c->model_name, c->name, status, fmt, args);
}

static inline void fmi2_core_log(const fmi2_core *c, fmi2Status status, const char *fmt, ...) {
    va_list args;
    va_start(args, fmt);
    fmi2_core_vlog(c, status, fmt, args);
    va_end(args);
}

/* Log an fmi2Error message for call fn and put the instance in the error state (FMI 2.0 section 2.1.3). */
static inline fmi2Status fmi2_core_fail(fmi2_core *c, const char *fn, const char *fmt, ...) {
    char text[1536];
    va_list args;
    va_start(args, fmt);
    vsnprintf(text, sizeof text, fmt, args);
    va_end(args);
    const char *note = c->state == ST_ERROR ? "" : ERROR_STATE_NOTE;
    c->state = ST_ERROR;
    fmi2_core_log(c, fmi2Error, "%s: %s%s", fn, text, note);
    return fmi2Error;
}

/* The answer to a call that the current state does not allow (mask: the states that do). */
static inline fmi2Status fmi2_core_refuse_state(fmi2_core *c, const char *fn, int mask) {
    if (c->state == ST_FATAL) {
        fmi2_core_log(c, fmi2Fatal, "%s: refused: the instance is in the fatal state after an earlier fmi2Fatal "
                                    "(only fmi2FreeInstance is possible)", fn);
        return fmi2Fatal;
    }
    char allowed[160];
    /* only the states of this instance's interface are named */
    int own = mask & (c->model_exchange ? ME_STATES : CS_STATES);
    if (!own)
        return fmi2_core_fail(c, fn, "illegal call: not a function of %s (this instance was instantiated as %s)",
                              c->model_exchange ? "Model Exchange" : "co-simulation",
                              c->model_exchange ? "fmi2ModelExchange" : "fmi2CoSimulation");
    return fmi2_core_fail(c, fn, "illegal call sequence: not allowed in state %s (allowed in: %s)",
                          fmi2_state_name(c->state), fmi2_allowed_states(own, allowed, sizeof allowed));
}

static inline void fmi2_core_free_categories(fmi2_core *c) {
    for (size_t i = 0; i < c->n_categories; i++) fmi2_core_free(c, c->categories[i]);
    fmi2_core_free(c, c->categories);
    c->categories = NULL;
    c->n_categories = 0;
}

static inline fmi2Status fmi2_core_set_debug_logging(fmi2_core *c, fmi2Boolean loggingOn, size_t nCategories,
                                                     const fmi2String categories[]) {
    static const char fn[] = "fmi2SetDebugLogging";
    if (nCategories > 0 && !categories) return fmi2_core_fail(c, fn, "a null pointer for categories[]");
    char **copy = nCategories ? fmi2_core_alloc(c, nCategories, sizeof *copy) : NULL;
    if (nCategories && !copy) return fmi2_core_fail(c, fn, "out of memory");
    for (size_t i = 0; i < nCategories; i++) {
        const char *text = categories[i] ? categories[i] : "";
        size_t n = strlen(text) + 1;
        copy[i] = fmi2_core_alloc(c, n, 1);
        if (!copy[i]) {
            while (i--) fmi2_core_free(c, copy[i]);
            fmi2_core_free(c, copy);
            return fmi2_core_fail(c, fn, "out of memory");
        }
        memcpy(copy[i], text, n);
    }
    fmi2_core_free_categories(c);
    c->categories = copy;
    c->n_categories = nCategories;
    c->logging_on = loggingOn == fmi2True;
    return fmi2OK;
}

/* fmi2Discard: "the slave is not able to return the required status information" (FMI 2.0 section 4.2.3). */
static inline fmi2Status fmi2_core_no_status(fmi2_core *c, const char *fn, int kind) {
    fmi2_core_log(c, fmi2Discard, "%s: no information for status kind %d: this FMU steps synchronously and "
                                  "never returns fmi2Discard or fmi2Pending from fmi2DoStep", fn, kind);
    return fmi2Discard;
}

/* The start of every FMI function on an instance of type Type (whose first member is fmi2_core
 * core): a null instance is fmi2Error, a call its state does not allow is refused. */
#define FMI2_GUARD(Type, c, fn, mask)                                                      \
    Type *g = (Type *)(c);                                                                 \
    if (!g) return fmi2Error;                                                              \
    if (!(g->core.state & (mask))) return fmi2_core_refuse_state(&g->core, fn, (mask))

/* The FMI 2.0 functions both layers answer alike over an instance type Type: the version queries,
 * the capabilities neither declares (directional derivatives, input/output derivatives,
 * asynchronous steps) and the status queries other than fmi2GetRealStatus. */
#define FMI2_SHARED_FUNCTIONS(Type)                                                                            \
    const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }                                       \
    const char *fmi2GetVersion(void) { return fmi2Version; }                                                   \
    fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,                 \
                                   const fmi2String categories[]) {                                            \
        FMI2_GUARD(Type, c, "fmi2SetDebugLogging", ALL_BUT_FATAL);                                             \
        return fmi2_core_set_debug_logging(&g->core, loggingOn, nCategories, categories);                      \
    }                                                                                                          \
    fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],          \
                                            size_t nUnknown, const fmi2ValueReference vKnown_ref[],            \
                                            size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {   \
        FMI2_GUARD(Type, c, "fmi2GetDirectionalDerivative", GETTER_STATES);                                    \
        (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown, (void)dvUnknown;    \
        return fmi2_core_fail(&g->core, "fmi2GetDirectionalDerivative",                                        \
                              "not supported: providesDirectionalDerivative is false");                        \
    }                                                                                                          \
    fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,         \
                                           const fmi2Integer order[], const fmi2Real value[]) {                \
        FMI2_GUARD(Type, c, "fmi2SetRealInputDerivatives", ST_INSTANTIATED | ST_INIT | ST_STEP);               \
        (void)vr, (void)nvr, (void)order, (void)value;                                                         \
        return fmi2_core_fail(&g->core, "fmi2SetRealInputDerivatives",                                         \
                              "not supported: canInterpolateInputs is false");                                 \
    }                                                                                                          \
    fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,        \
                                            const fmi2Integer order[], fmi2Real value[]) {                     \
        FMI2_GUARD(Type, c, "fmi2GetRealOutputDerivatives", ST_STEP | ST_TERMINATED | ST_ERROR);               \
        (void)vr, (void)nvr, (void)order, (void)value;                                                         \
        return fmi2_core_fail(&g->core, "fmi2GetRealOutputDerivatives",                                        \
                              "not supported: maxOutputDerivativeOrder is 0");                                 \
    }                                                                                                          \
    fmi2Status fmi2CancelStep(fmi2Component c) {                                                               \
        Type *g = (Type *)c;                                                                                   \
        if (!g) return fmi2Error;                                                                              \
        if (g->core.state == ST_FATAL) return fmi2_core_refuse_state(&g->core, "fmi2CancelStep", 0);           \
        return fmi2_core_fail(&g->core, "fmi2CancelStep", "illegal call sequence: only allowed while an "      \
                              "asynchronous fmi2DoStep is pending, and this FMU steps synchronously "          \
                              "(canRunAsynchronuously is false)");                                             \
    }                                                                                                          \
    fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {                     \
        FMI2_GUARD(Type, c, "fmi2GetStatus", STATUS_STATES);                                                   \
        if (!value) return fmi2_core_fail(&g->core, "fmi2GetStatus", "a null pointer for value");              \
        return fmi2_core_no_status(&g->core, "fmi2GetStatus", (int)s);                                         \
    }                                                                                                          \
    fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {             \
        FMI2_GUARD(Type, c, "fmi2GetIntegerStatus", STATUS_STATES);                                            \
        if (!value) return fmi2_core_fail(&g->core, "fmi2GetIntegerStatus", "a null pointer for value");       \
        return fmi2_core_no_status(&g->core, "fmi2GetIntegerStatus", (int)s);                                  \
    }                                                                                                          \
    fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {             \
        FMI2_GUARD(Type, c, "fmi2GetBooleanStatus", STATUS_STATES);                                            \
        if (!value) return fmi2_core_fail(&g->core, "fmi2GetBooleanStatus", "a null pointer for value");       \
        return fmi2_core_no_status(&g->core, "fmi2GetBooleanStatus", (int)s);                                  \
    }                                                                                                          \
    fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {               \
        FMI2_GUARD(Type, c, "fmi2GetStringStatus", STATUS_STATES);                                             \
        if (!value) return fmi2_core_fail(&g->core, "fmi2GetStringStatus", "a null pointer for value");        \
        return fmi2_core_no_status(&g->core, "fmi2GetStringStatus", (int)s);                                  \
    }

#endif
