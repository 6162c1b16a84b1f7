/* actuator.h: the displacement actuator of a damper test machine (mrcosim.physics.actuator in C).
 *
 *   x(t) = amplitude*sin(2*pi*frequency*t),  v(t) = amplitude*w*cos(w*t),  w = 2*pi*frequency
 *   current(t) = levels[min(int(t/level_duration + 1e-9), n - 1)],  level_duration = cycles/frequency
 *
 * Same operations in the same order as the Python specification, so the results are the same bits
 * (compile with -ffp-contract=off). Pure functions; the caller owns the memory of the levels.
 */
#ifndef MRCOSIM_PHYSICS_ACTUATOR_H
#define MRCOSIM_PHYSICS_ACTUATOR_H

#include <stddef.h>

typedef struct {
    double amplitude;        /* m */
    double frequency;        /* Hz */
    double level_duration;   /* s */
    size_t n_levels;
    const double *levels;    /* A, n_levels of them */
} actuator;

/* Count the numbers in the 'currents' text (separated by spaces or commas). */
size_t actuator_count_levels(const char *currents);

/* Validate the parameters as mrcosim.physics.actuator.Actuator does and fill a (levels: room for
 * actuator_count_levels(currents) values, at least 1). Returns 0, or -1 with the Python flavour's
 * ValueError text in error. */
int actuator_init(actuator *a, double amplitude, double frequency, long cycles_per_level, const char *currents,
                  double *levels, char *error, size_t error_size);

double actuator_displacement(const actuator *a, double t);
double actuator_velocity(const actuator *a, double t);
double actuator_current(const actuator *a, double t);

#endif
