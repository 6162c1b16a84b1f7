/* What the native physics modules share: the host's allocator, the bounds of
 * mrcosim.physics.limits, and Python-compatible formatting of values in error
 * messages (so both flavours print the same text).
 *
 * C99, standard library and libm only, no globals.
 */
#ifndef MRCOSIM_SUPPORT_H
#define MRCOSIM_SUPPORT_H

#include <stddef.h>
#include <stdint.h>

/* The bounds of src/mrcosim/physics/limits.py. The FMU build's generated
 * header defines them from that module; these fall-backs keep the physics
 * compilable alone (the ctypes tests compare them with limits.py). */
#ifndef MAX_SUBSTEPS_PER_STEP
#define MAX_SUBSTEPS_PER_STEP 1000000
#endif
#ifndef ROAD_MAX_POINTS
#define ROAD_MAX_POINTS 20000000
#endif
#ifndef CSV_MAX_BYTES
#define CSV_MAX_BYTES (64L * 1048576L)
#endif
#ifndef CSV_MAX_LINE
#define CSV_MAX_LINE 4096
#endif

/* Every allocation of the physics goes through this (FMI: the host's
 * allocateMemory/freeMemory). allocate returns zeroed memory or NULL. */
typedef struct {
    void *(*allocate)(void *context, size_t count, size_t size);
    void (*release)(void *context, void *pointer);
    void *context;
} MrcAllocator;

/* Size of the message buffers the physics writes its one-line errors into. */
#define MRC_MESSAGE_SIZE 1024

/* Python's repr(float): shortest round-trip digits, '1e+16', '0.0001',
 * '1.5e-05', '-0.0', 'inf', 'nan'. Writes at most size bytes (NUL included). */
void mrc_repr_double(char *buf, size_t size, double value);

/* Python's repr(str) for a NUL-terminated UTF-8 string: single quotes unless
 * the text holds a single quote and no double quote; backslash, quotes and
 * control characters escaped as Python does (\n, \r, \t, \xNN). */
void mrc_repr_string(char *buf, size_t size, const char *text);

/* snprintf into message, never overflowing; returns message. */
char *mrc_format(char *message, size_t size, const char *format, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

#endif
