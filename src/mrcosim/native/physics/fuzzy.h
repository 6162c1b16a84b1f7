/* Two-input Mamdani fuzzy inference with an exact centroid: C flavour of src/mrcosim/physics/fuzzy.py.
 *
 * Same scheme and the same arithmetic as the Python engine (read its module
 * docstring): inputs saturated to their universes, trapezoidal sets, AND = min,
 * min implication, max aggregation, centroid integrated exactly over the
 * piecewise-linear aggregate. Everything lives in fixed-size arrays inside the
 * system (no allocation): the controllers' systems have at most five sets per
 * variable. Dimensionless; callers scale physical inputs onto the universes. */
#ifndef MRCOSIM_PHYSICS_FUZZY_H
#define MRCOSIM_PHYSICS_FUZZY_H

#include <stddef.h>

#define FUZZY_MAX_SETS 5
#define FUZZY_MAX_PIECES (1 + 4 * FUZZY_MAX_SETS)

typedef struct {
    double a, b, c, d; /* a <= b <= c <= d; a triangle when b == c */
} fuzzy_set;

typedef struct {
    const char *name; /* a string literal, for messages */
    double lo, hi;
    int n_sets;
    fuzzy_set sets[FUZZY_MAX_SETS];
} fuzzy_variable;

typedef struct {
    int set;             /* output set index */
    double slope, intercept;
} fuzzy_line;

typedef struct {
    double p, q; /* elementary interval of the output universe */
    int n_lines;
    fuzzy_line lines[FUZZY_MAX_SETS];
} fuzzy_piece;

typedef struct {
    fuzzy_variable inputs[2];
    fuzzy_variable output;
    int table[FUZZY_MAX_SETS][FUZZY_MAX_SETS]; /* input set indices -> output set index, -1 = no rule */
    int n_pieces;
    fuzzy_piece pieces[FUZZY_MAX_PIECES];
} fuzzy_system;

/* The non-zero memberships of one input: set indices and degrees, in set order. */
typedef struct {
    int n;
    int set[FUZZY_MAX_SETS];
    double degree[FUZZY_MAX_SETS];
} fuzzy_membership;

/* Triangles with evenly spaced peaks from lo to hi, shoulders at the ends (evenly_spaced_triangles).
 * 0 on success; -1 (with the Python message) if n_sets is outside [2, FUZZY_MAX_SETS] or [lo, hi] is
 * not a finite interval with lo < hi. */
int fuzzy_evenly_spaced_triangles(fuzzy_variable *variable, const char *name, int n_sets, double lo, double hi,
                                  char *message, size_t size);

/* Build the rule table and the elementary intervals (MamdaniSystem.__init__ for two inputs). */
void fuzzy_system_init(fuzzy_system *system, const fuzzy_variable *input0, const fuzzy_variable *input1,
                       const fuzzy_variable *output, const int table[FUZZY_MAX_SETS][FUZZY_MAX_SETS]);

double fuzzy_set_degree(const fuzzy_set *set, double x);
void fuzzy_memberships(const fuzzy_system *system, double x0, double x1, fuzzy_membership memberships[2]);
/* Clip level of each output set (system->output.n_sets entries into h). */
void fuzzy_strengths(const fuzzy_system *system, const fuzzy_membership memberships[2], double *h);
void fuzzy_area_and_moment(const fuzzy_system *system, const double *h, double *area, double *moment);
/* Centroid for clip levels h; -1 with the Python message when no rule fired (zero area). */
int fuzzy_defuzzify(const fuzzy_system *system, const double *h, double *centroid, char *message, size_t size);
int fuzzy_evaluate(const fuzzy_system *system, double x0, double x1, double *out, char *message, size_t size);
/* Smallest and largest single-set centroid; -1 if no set has area. */
int fuzzy_output_range(const fuzzy_system *system, double *lo, double *hi, char *message, size_t size);

#endif
