/* See rng.h. The constants and the order of every operation are those of
 * CPython's _randommodule.c (the MT19937 reference code of Matsumoto and
 * Nishimura) and Lib/random.py, so both flavours draw the same doubles. */
#include "rng.h"

#include <math.h>

#define MT_M 397
#define MATRIX_A 0x9908b0dfU
#define UPPER_MASK 0x80000000U
#define LOWER_MASK 0x7fffffffU

/* Lib/random.py: TWOPI = 2.0 * _pi */
static const double TWOPI = 2.0 * 3.141592653589793;

static void init_genrand(MrcRandom *rng, uint32_t s)
{
    uint32_t *mt = rng->mt;
    int i;
    mt[0] = s;
    for (i = 1; i < MRC_MT_N; i++)
        mt[i] = 1812433253U * (mt[i - 1] ^ (mt[i - 1] >> 30)) + (uint32_t)i;
    rng->index = MRC_MT_N;
}

static void init_by_array(MrcRandom *rng, const uint32_t *key, int key_length)
{
    uint32_t *mt = rng->mt;
    int i = 1, j = 0, k;
    init_genrand(rng, 19650218U);
    for (k = (MRC_MT_N > key_length ? MRC_MT_N : key_length); k; k--) {
        mt[i] = (mt[i] ^ ((mt[i - 1] ^ (mt[i - 1] >> 30)) * 1664525U)) + key[j] + (uint32_t)j;
        i++;
        j++;
        if (i >= MRC_MT_N) {
            mt[0] = mt[MRC_MT_N - 1];
            i = 1;
        }
        if (j >= key_length)
            j = 0;
    }
    for (k = MRC_MT_N - 1; k; k--) {
        mt[i] = (mt[i] ^ ((mt[i - 1] ^ (mt[i - 1] >> 30)) * 1566083941U)) - (uint32_t)i;
        i++;
        if (i >= MRC_MT_N) {
            mt[0] = mt[MRC_MT_N - 1];
            i = 1;
        }
    }
    mt[0] = 0x80000000U;
}

void mrc_random_seed(MrcRandom *rng, int64_t seed)
{
    /* |seed| without overflow for INT64_MIN: negate in unsigned arithmetic */
    uint64_t magnitude = seed < 0 ? 0U - (uint64_t)seed : (uint64_t)seed;
    uint32_t key[2];
    int key_length = 1;
    key[0] = (uint32_t)(magnitude & 0xffffffffU);
    key[1] = (uint32_t)(magnitude >> 32);
    if (key[1] != 0U)
        key_length = 2;
    init_by_array(rng, key, key_length);
    rng->has_gauss_next = 0;
    rng->gauss_next = 0.0;
}

uint32_t mrc_random_uint32(MrcRandom *rng)
{
    static const uint32_t mag01[2] = {0x0U, MATRIX_A};   /* constant table, not shared state */
    uint32_t *mt = rng->mt;
    uint32_t y;
    if (rng->index >= MRC_MT_N) {
        int kk;
        for (kk = 0; kk < MRC_MT_N - MT_M; kk++) {
            y = (mt[kk] & UPPER_MASK) | (mt[kk + 1] & LOWER_MASK);
            mt[kk] = mt[kk + MT_M] ^ (y >> 1) ^ mag01[y & 0x1U];
        }
        for (; kk < MRC_MT_N - 1; kk++) {
            y = (mt[kk] & UPPER_MASK) | (mt[kk + 1] & LOWER_MASK);
            mt[kk] = mt[kk + (MT_M - MRC_MT_N)] ^ (y >> 1) ^ mag01[y & 0x1U];
        }
        y = (mt[MRC_MT_N - 1] & UPPER_MASK) | (mt[0] & LOWER_MASK);
        mt[MRC_MT_N - 1] = mt[MT_M - 1] ^ (y >> 1) ^ mag01[y & 0x1U];
        rng->index = 0;
    }
    y = mt[rng->index++];
    y ^= (y >> 11);
    y ^= (y << 7) & 0x9d2c5680U;
    y ^= (y << 15) & 0xefc60000U;
    y ^= (y >> 18);
    return y;
}

double mrc_random_random(MrcRandom *rng)
{
    uint32_t a = mrc_random_uint32(rng) >> 5, b = mrc_random_uint32(rng) >> 6;
    return ((double)a * 67108864.0 + (double)b) * (1.0 / 9007199254740992.0);
}

double mrc_random_uniform(MrcRandom *rng, double a, double b)
{
    return a + (b - a) * mrc_random_random(rng);
}

double mrc_random_gauss(MrcRandom *rng, double mu, double sigma)
{
    double z;
    if (rng->has_gauss_next) {
        z = rng->gauss_next;
        rng->has_gauss_next = 0;
    } else {
        double x2pi = mrc_random_random(rng) * TWOPI;
        double g2rad = sqrt(-2.0 * log(1.0 - mrc_random_random(rng)));
        z = cos(x2pi) * g2rad;
        rng->gauss_next = sin(x2pi) * g2rad;
        rng->has_gauss_next = 1;
    }
    return mu + z * sigma;
}
