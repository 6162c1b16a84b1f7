/* Road profiles h(s) (m) over travelled distance s (m): the native flavour of
 * src/mrcosim/physics/road.py, which is the specification (its module
 * docstring carries the equations: ISO 8608 filtered noise sampled exactly on
 * a lazily generated grid, ISO 8608 sum of sinusoids, half-cosine bump,
 * sinusoid, CSV playback). Every value is computed with the same operations in
 * the same order as the Python code, and the random numbers are CPython's
 * (rng.h), so one seed gives the same road in both flavours.
 *
 * Functions that can fail return 0 on success and -1 with a one-line message
 * (the Python flavour's ValueError text) in message[0..message_size).
 * An MrcRoad owns its memory (through its MrcAllocator) and no globals.
 *
 * Where this differs from road.py on purpose:
 * - the grid is bounded by ROAD_MAX_POINTS of mrcosim.physics.limits (road.py
 *   has its own _MAX_GRID_POINTS); the message is road.py's at that bound;
 * - the CSV reader is Python's csv module (excel dialect) over a file opened
 *   with newline="" and read as strict UTF-8, with the same rows, values and
 *   messages, except that a message never quotes the file's text (road.py
 *   quotes the header and the cell; here the row and the column are named),
 *   that the file is bounded by CSV_MAX_BYTES and each line by CSV_MAX_LINE,
 *   that an undecodable file is named by line (Python names a byte offset in
 *   its decoder's buffer), and that non-ASCII decimal digits (which Python's
 *   float() accepts) are not numbers here.
 */
#ifndef MRCOSIM_ROAD_H
#define MRCOSIM_ROAD_H

#include <stddef.h>
#include <stdint.h>

#include "rng.h"
#include "support.h"

typedef enum {
    MRC_ROAD_ISO8608 = 0,
    MRC_ROAD_ISO8608_SINES = 1,
    MRC_ROAD_BUMP = 2,
    MRC_ROAD_SINE = 3,
    MRC_ROAD_CSV = 4
} MrcRoadProfile;

/* The Road FMU's parameters (road.PARAMETERS), SI units. Strings are borrowed
 * for the duration of mrc_road_init only. */
typedef struct {
    const char *profile;
    const char *roughness_class;
    double speed;
    double start_distance;
    int64_t seed;
    double iso_spatial_step;
    double iso_cutoff;
    int64_t sines_count;
    double sines_n_min;
    double sines_n_max;
    double bump_height;
    double bump_length;
    double bump_position;
    double sine_amplitude;
    double sine_wavelength;
    const char *csv_file;
} MrcRoadParameters;

typedef struct {
    MrcRoadProfile profile;
    MrcAllocator allocator;
    double speed;              /* m/s */
    double start_distance;     /* m */
    /* iso8608 and iso8608_sines */
    double gd_n0;              /* Gq(n0), m^3 */
    int64_t seed;
    /* iso8608: h_{j+1} = phi*h_j + sigma*N(0,1) on s_j = j*ds; grid[0] = 0 */
    double spatial_step, cutoff, variance, phi, sigma;
    MrcRandom rng;             /* the generator after the last grid point drawn */
    double *grid;
    size_t grid_length, grid_capacity;
    /* iso8608_sines: h = fsum(a_i*sin(k_i*s + p_i)), k_i = 2*pi*n_i */
    size_t count;
    double *edges;             /* count + 1 bin edges, cycle/m */
    double *frequencies;       /* n_i, cycle/m */
    double *wavenumbers;       /* k_i = 2*pi*n_i, rad/m */
    double *amplitudes;        /* m */
    double *phases;            /* rad */
    /* bump */
    double bump_height, bump_length, bump_position;
    /* sine */
    double sine_amplitude, sine_wavelength, sine_k;
    /* csv */
    size_t samples;
    double *distances, *heights;
} MrcRoad;

/* road.PARAMETERS defaults. */
void mrc_road_default_parameters(MrcRoadParameters *params);

/* make_road(None, params): validate every parameter in the Python order and
 * build the road (a CSV file is read and validated here). On failure the road
 * holds nothing and needs no mrc_road_free. */
int mrc_road_init(MrcRoad *road, const MrcRoadParameters *params, const MrcAllocator *allocator,
                  char *message, size_t message_size);
void mrc_road_free(MrcRoad *road);

/* height(s) (m) and slope(s) = dh/ds; fail on a non-finite s or a grid that
 * would pass ROAD_MAX_POINTS (the message names the distance). */
int mrc_road_height(MrcRoad *road, double s, double *height, char *message, size_t message_size);
int mrc_road_slope(MrcRoad *road, double s, double *slope, char *message, size_t message_size);

/* host_time(t) of road.py: t on the Road's clock of whole nanoseconds, floor(t*1e9 + 0.5)/1e9 (t
 * itself when not finite or past 2**52 ns); what the Road FMU converts to a distance, whatever way the host counted t. */
double mrc_road_host_time(double t);

/* distance(t) = start_distance + speed*t; height_at / velocity_at as in road.py. */
double mrc_road_distance(const MrcRoad *road, double t);
/* The first distance after s (m) where the profile has a corner: a kink of the height (road_velocity
 * jumps: every grid node of the filtered ISO 8608 road, every point of a CSV profile) or of its slope
 * (the two ends of the half-cosine bump); 1 and *corner, or 0 when none follows (sine and sum of
 * sines are smooth). For Model Exchange's time events. */
int mrc_road_next_corner(const MrcRoad *road, double s, double *corner);
int mrc_road_height_at(MrcRoad *road, double t, double *height, char *message, size_t message_size);
int mrc_road_velocity_at(MrcRoad *road, double t, double *velocity, char *message, size_t message_size);

/* iso8608: the first count grid heights (grid_heights of road.py). */
int mrc_road_grid_heights(MrcRoad *road, size_t count, double *out, char *message, size_t message_size);

/* Deep copy (FMU state get/set): dst must be uninitialised or freed. */
int mrc_road_copy(MrcRoad *dst, const MrcRoad *src, char *message, size_t message_size);

/* Serialized form of the road's whole state (parameters, generator, grid,
 * tables) in host byte order; mrc_road_deserialize re-creates a road from it
 * and checks its length and layout. */
size_t mrc_road_serialized_size(const MrcRoad *road);
int mrc_road_serialize(const MrcRoad *road, unsigned char *buffer, size_t size);
int mrc_road_deserialize(MrcRoad *road, const unsigned char *buffer, size_t size,
                         const MrcAllocator *allocator, char *message, size_t message_size);

/* math.fsum of n doubles with CPython's algorithm (correctly rounded;
 * nan/inf handled as CPython, an intermediate overflow reported as -1). */
int mrc_fsum(const double *values, size_t n, double *sum);

#endif
