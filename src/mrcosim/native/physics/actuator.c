/* actuator.c: the test-machine actuator (actuator.h). */
#include "actuator.h"

#include <ctype.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "pyrepr.h"

#define ACTUATOR_PI 3.141592653589793   /* math.pi */

static int separator(char c) { return c == ',' || isspace((unsigned char)c); }

size_t actuator_count_levels(const char *currents) {
    size_t n = 0;
    for (const char *p = currents; *p;) {
        while (*p && separator(*p)) p++;
        if (!*p) break;
        n++;
        while (*p && !separator(*p)) p++;
    }
    return n;
}

/* One token as Python's float() reads it: decimal or inf/nan words; no hexadecimal (float() has none). */
static int parse_token(const char *start, const char *end, double *value) {
    for (const char *p = start; p < end; p++)
        if (*p == 'x' || *p == 'X' || *p == '(') return -1;
    char *stop;
    *value = strtod(start, &stop);
    return stop == end ? 0 : -1;
}

static int positive(double value, const char *key, char *error, size_t error_size) {
    if (isfinite(value) && value > 0) return 0;
    char text[PYREPR_DOUBLE_SIZE];
    snprintf(error, error_size, "actuator parameter '%s' must be a number > 0, got %s", key,
             pyrepr_double(value, text));
    return -1;
}

int actuator_init(actuator *a, double amplitude, double frequency, long cycles_per_level, const char *currents,
                  double *levels, char *error, size_t error_size) {
    if (positive(amplitude, "amplitude", error, error_size) || positive(frequency, "frequency", error, error_size))
        return -1;
    if (cycles_per_level < 1) {
        snprintf(error, error_size, "actuator parameter 'cycles_per_level' must be an integer >= 1, got %ld",
                 cycles_per_level);
        return -1;
    }
    char shown[256];
    size_t n = 0;
    for (const char *p = currents; *p;) {
        while (*p && separator(*p)) p++;
        if (!*p) break;
        const char *start = p;
        while (*p && !separator(*p)) p++;
        if (parse_token(start, p, &levels[n]) != 0) {
            snprintf(error, error_size, "actuator parameter 'currents' must be numbers in A separated by spaces, "
                     "got %s", pyrepr_string(currents, shown, sizeof shown));
            return -1;
        }
        n++;
    }
    int bad = n == 0;
    for (size_t i = 0; i < n; i++) bad |= !isfinite(levels[i]) || levels[i] < 0;
    if (bad) {
        snprintf(error, error_size, "actuator parameter 'currents' must list finite currents >= 0 A, got %s",
                 pyrepr_string(currents, shown, sizeof shown));
        return -1;
    }
    a->amplitude = amplitude;
    a->frequency = frequency;
    a->level_duration = (double)cycles_per_level / frequency;
    a->n_levels = n;
    a->levels = levels;
    return 0;
}

double actuator_displacement(const actuator *a, double t) {
    return a->amplitude * sin(2.0 * ACTUATOR_PI * a->frequency * t);
}

double actuator_velocity(const actuator *a, double t) {
    double w = 2.0 * ACTUATOR_PI * a->frequency;
    return a->amplitude * w * cos(w * t);
}

double actuator_current(const actuator *a, double t) {
    /* k = max(min(int(q), n - 1), 0) with int() truncating towards zero */
    double q = t / a->level_duration + 1e-9;
    size_t last = a->n_levels - 1;
    if (!(q < (double)last)) return a->levels[last];
    if (q < 1.0) return a->levels[0];
    return a->levels[(size_t)q];
}
