/* CPython's random.Random reproduced bit for bit: MT19937 seeded like
 * random.Random(int), random(), uniform() and gauss() with its cached second
 * normal (Lib/random.py, Modules/_randommodule.c of CPython 3.11).
 *
 * The generator state is a plain value (no pointers): copying the struct
 * saves it, copying it back restores it, so an FMU state snapshot of a road
 * continues the same stream. C99, no globals.
 */
#ifndef MRCOSIM_RNG_H
#define MRCOSIM_RNG_H

#include <stdint.h>

#define MRC_MT_N 624

typedef struct {
    uint32_t mt[MRC_MT_N];
    int index;             /* next word of mt to temper; MRC_MT_N: regenerate first */
    int has_gauss_next;    /* gauss() has a cached second normal (Python: gauss_next is not None) */
    double gauss_next;
} MrcRandom;

/* random.Random(seed): init_by_array over the 32-bit words of |seed|, least
 * significant first, at least one word (seed 0 gives the key {0}). */
void mrc_random_seed(MrcRandom *rng, int64_t seed);

/* genrand_uint32: the next tempered 32-bit output. */
uint32_t mrc_random_uint32(MrcRandom *rng);

/* random(): (a*2^26 + b) / 2^53 with a = u32 >> 5, b = u32 >> 6, in [0, 1). */
double mrc_random_random(MrcRandom *rng);

/* uniform(a, b) = a + (b - a)*random(). */
double mrc_random_uniform(MrcRandom *rng, double a, double b);

/* gauss(mu, sigma): Box-Muller pairs, the second one cached for the next call:
 * x2pi = random()*2*pi, g2rad = sqrt(-2*log(1 - random())),
 * z = cos(x2pi)*g2rad (returned as mu + z*sigma), next = sin(x2pi)*g2rad. */
double mrc_random_gauss(MrcRandom *rng, double mu, double sigma);

#endif
