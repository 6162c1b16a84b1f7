/* fmi2_common.h: what both FMI 2.0 layers of mrcosim share, the native flavour's (fmi2_cs.c) and the
 * Python flavour's guard in front of pythonfmu (../fmi2_guard.c): the co-simulation states (FMI 2.0
 * section 4.2.4) with the calls each allows, log categories and '%'-safe emission to the host's
 * logger, and the checks of a String value and an instance name. Header-only (static inline), C99.
 */
#ifndef MRCOSIM_FMI2_COMMON_H
#define MRCOSIM_FMI2_COMMON_H

#include <string.h>

#include "fmi2Functions.h"

/* doStep is synchronous: stepInProgress never exists; a refused step is fmi2Error (error state). */
enum { ST_INSTANTIATED = 1, ST_INIT = 2, ST_STEP = 4, ST_TERMINATED = 8, ST_ERROR = 16, ST_FATAL = 32 };
#define ALL_BUT_FATAL (ST_INSTANTIATED | ST_INIT | ST_STEP | ST_TERMINATED | ST_ERROR)
#define GETTER_STATES (ST_INIT | ST_STEP | ST_TERMINATED | ST_ERROR)
#define SETTER_STATES (ST_INSTANTIATED | ST_INIT | ST_STEP)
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
    default: return "fatal";
    }
}

/* "instantiated, initializationMode" for a mask of states, into buffer. */
static inline const char *fmi2_allowed_states(int mask, char *buffer, size_t size) {
    buffer[0] = '\0';
    for (int bit = ST_INSTANTIATED; bit <= ST_ERROR; bit <<= 1) {
        if (!(mask & bit)) continue;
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

#endif
