/* Mamdani engine, C flavour of src/mrcosim/physics/fuzzy.py (see fuzzy.h). */
#include "fuzzy.h"

#include <math.h>
#include <stdio.h>

int fuzzy_evenly_spaced_triangles(fuzzy_variable *variable, const char *name, int n_sets, double lo, double hi,
                                  char *message, size_t size)
{
    double peaks[FUZZY_MAX_SETS], step;
    int k;
    if (n_sets < 2 || n_sets > FUZZY_MAX_SETS) {
        snprintf(message, size, "variable '%s': evenly spaced triangles need at least 2 sets, got %d", name, n_sets);
        return -1;
    }
    if (!(isfinite(lo) && isfinite(hi) && lo < hi)) {
        snprintf(message, size, "variable '%s': universe must be finite with lo < hi, got [%.17g, %.17g]", name, lo,
                 hi);
        return -1;
    }
    step = (hi - lo) / (double)(n_sets - 1);
    for (k = 0; k < n_sets; ++k) peaks[k] = lo + (double)k * step;
    peaks[n_sets - 1] = hi;
    variable->name = name;
    variable->lo = lo;
    variable->hi = hi;
    variable->n_sets = n_sets;
    for (k = 0; k < n_sets; ++k) {
        fuzzy_set *s = &variable->sets[k];
        s->a = k > 0 ? peaks[k - 1] : lo;
        s->b = s->c = peaks[k];
        s->d = k < n_sets - 1 ? peaks[k + 1] : hi;
    }
    return 0;
}

/* (slope, intercept) of the set on an open interval (p, q) free of vertices; 0 if the set is zero there. */
static int line_on(const fuzzy_set *s, double p, double q, double *slope, double *intercept)
{
    double m = 0.5 * (p + q);
    if (m <= s->a || m >= s->d) return 0;
    if (s->b <= m && m <= s->c) {
        *slope = 0.0;
        *intercept = 1.0;
    } else if (m < s->b) {
        double k = 1.0 / (s->b - s->a);
        *slope = k;
        *intercept = -s->a * k;
    } else {
        *slope = -1.0 / (s->d - s->c);
        *intercept = s->d / (s->d - s->c);
    }
    return 1;
}

/* Stable insertion sort (Python's sort is stable too, so equal values keep their order). */
static void sort_values(double *v, int n)
{
    int i, j;
    for (i = 1; i < n; ++i) {
        double x = v[i];
        for (j = i; j > 0 && v[j - 1] > x; --j) v[j] = v[j - 1];
        v[j] = x;
    }
}

void fuzzy_system_init(fuzzy_system *system, const fuzzy_variable *input0, const fuzzy_variable *input1,
                       const fuzzy_variable *output, const int table[FUZZY_MAX_SETS][FUZZY_MAX_SETS])
{
    double cuts[2 + 4 * FUZZY_MAX_SETS];
    int n_cuts = 0, i, j, k;
    system->inputs[0] = *input0;
    system->inputs[1] = *input1;
    system->output = *output;
    for (i = 0; i < FUZZY_MAX_SETS; ++i)
        for (j = 0; j < FUZZY_MAX_SETS; ++j)
            system->table[i][j] = (i < input0->n_sets && j < input1->n_sets) ? table[i][j] : -1;
    /* cuts = {lo, hi} | {vertices strictly inside}, sorted; a set keeps the first of equal values */
    cuts[n_cuts++] = output->lo;
    if (output->hi != output->lo) cuts[n_cuts++] = output->hi;
    for (k = 0; k < output->n_sets; ++k) {
        const double vertices[4] = {output->sets[k].a, output->sets[k].b, output->sets[k].c, output->sets[k].d};
        for (i = 0; i < 4; ++i) {
            double v = vertices[i];
            int seen = 0;
            if (!(output->lo < v && v < output->hi)) continue;
            for (j = 0; j < n_cuts; ++j) seen |= cuts[j] == v;
            if (!seen) cuts[n_cuts++] = v;
        }
    }
    sort_values(cuts, n_cuts);
    system->n_pieces = 0;
    for (i = 0; i + 1 < n_cuts; ++i) {
        fuzzy_piece *piece = &system->pieces[system->n_pieces];
        piece->p = cuts[i];
        piece->q = cuts[i + 1];
        piece->n_lines = 0;
        for (k = 0; k < output->n_sets; ++k) {
            fuzzy_line *line = &piece->lines[piece->n_lines];
            if (line_on(&output->sets[k], piece->p, piece->q, &line->slope, &line->intercept)) {
                line->set = k;
                ++piece->n_lines;
            }
        }
        if (piece->n_lines > 0) ++system->n_pieces;
    }
}

double fuzzy_set_degree(const fuzzy_set *s, double x)
{
    if (x < s->a || x > s->d) return 0.0;
    if (s->b <= x && x <= s->c) return 1.0;
    if (x < s->b) return (x - s->a) / (s->b - s->a);
    return (s->d - x) / (s->d - s->c);
}

void fuzzy_memberships(const fuzzy_system *system, double x0, double x1, fuzzy_membership memberships[2])
{
    const double x[2] = {x0, x1};
    int i, k;
    for (i = 0; i < 2; ++i) {
        const fuzzy_variable *var = &system->inputs[i];
        double xi = x[i];
        fuzzy_membership *out = &memberships[i];
        if (xi < var->lo)
            xi = var->lo;
        else if (xi > var->hi)
            xi = var->hi;
        out->n = 0;
        for (k = 0; k < var->n_sets; ++k) {
            double m = fuzzy_set_degree(&var->sets[k], xi);
            if (m > 0.0) {
                out->set[out->n] = k;
                out->degree[out->n] = m;
                ++out->n;
            }
        }
    }
}

void fuzzy_strengths(const fuzzy_system *system, const fuzzy_membership memberships[2], double *h)
{
    int a, b, k;
    for (k = 0; k < system->output.n_sets; ++k) h[k] = 0.0;
    for (a = 0; a < memberships[0].n; ++a) {
        const int *row = system->table[memberships[0].set[a]];
        double mi = memberships[0].degree[a];
        for (b = 0; b < memberships[1].n; ++b) {
            double mj = memberships[1].degree[b];
            k = row[memberships[1].set[b]];
            if (k >= 0) {
                double w = mi < mj ? mi : mj;
                if (w > h[k]) h[k] = w;
            }
        }
    }
}

typedef struct {
    double s, t, h;
} active_line;

static double aggregate_at(const active_line *act, int n, double y)
{
    double f = 0.0;
    int k;
    for (k = 0; k < n; ++k) {
        double v = act[k].s * y + act[k].t;
        if (v > act[k].h) v = act[k].h;
        if (v > f) f = v;
    }
    return f;
}

void fuzzy_area_and_moment(const fuzzy_system *system, const double *h, double *area_out, double *moment_out)
{
    double area = 0.0, moment = 0.0;
    int piece_index;
    for (piece_index = 0; piece_index < system->n_pieces; ++piece_index) {
        const fuzzy_piece *piece = &system->pieces[piece_index];
        active_line act[FUZZY_MAX_SETS];
        double pts[2 + FUZZY_MAX_SETS + 3 * FUZZY_MAX_SETS * (FUZZY_MAX_SETS - 1) / 2];
        double p = piece->p, q = piece->q, y0, f0;
        int n = 0, n_pts = 0, i, j, k;
        for (k = 0; k < piece->n_lines; ++k) {
            double hk = h[piece->lines[k].set];
            if (hk > 0.0) {
                act[n].s = piece->lines[k].slope;
                act[n].t = piece->lines[k].intercept;
                act[n].h = hk;
                ++n;
            }
        }
        if (n == 0) continue;
        pts[n_pts++] = p;
        pts[n_pts++] = q;
        for (i = 0; i < n; ++i) {
            double s1 = act[i].s, t1 = act[i].t, h1 = act[i].h, y;
            if (s1 != 0.0) {
                y = (h1 - t1) / s1;
                if (p < y && y < q) pts[n_pts++] = y;
            }
            for (j = i + 1; j < n; ++j) {
                double s2 = act[j].s, t2 = act[j].t, h2 = act[j].h;
                if (s1 != s2) {
                    y = (t2 - t1) / (s1 - s2);
                    if (p < y && y < q) pts[n_pts++] = y;
                }
                if (s1 != 0.0) {
                    y = (h2 - t1) / s1;
                    if (p < y && y < q) pts[n_pts++] = y;
                }
                if (s2 != 0.0) {
                    y = (h1 - t2) / s2;
                    if (p < y && y < q) pts[n_pts++] = y;
                }
            }
        }
        sort_values(pts, n_pts);
        y0 = pts[0];
        f0 = aggregate_at(act, n, y0);
        for (k = 1; k < n_pts; ++k) {
            double y1 = pts[k];
            double f1 = aggregate_at(act, n, y1);
            double dy = y1 - y0;
            if (dy > 0.0) {
                area += 0.5 * dy * (f0 + f1);
                moment += dy * (f0 * (2.0 * y0 + y1) + f1 * (y0 + 2.0 * y1)) / 6.0;
            }
            y0 = y1;
            f0 = f1;
        }
    }
    *area_out = area;
    *moment_out = moment;
}

int fuzzy_defuzzify(const fuzzy_system *system, const double *h, double *centroid, char *message, size_t size)
{
    double area, moment;
    fuzzy_area_and_moment(system, h, &area, &moment);
    if (area <= 0.0) {
        snprintf(message, size, "fuzzy system with output '%s': no rule fired (aggregated area is zero)",
                 system->output.name);
        return -1;
    }
    *centroid = moment / area;
    return 0;
}

int fuzzy_evaluate(const fuzzy_system *system, double x0, double x1, double *out, char *message, size_t size)
{
    fuzzy_membership m[2];
    double h[FUZZY_MAX_SETS];
    fuzzy_memberships(system, x0, x1, m);
    fuzzy_strengths(system, m, h);
    return fuzzy_defuzzify(system, h, out, message, size);
}

int fuzzy_output_range(const fuzzy_system *system, double *lo, double *hi, char *message, size_t size)
{
    int k, j, found = 0;
    for (k = 0; k < system->output.n_sets; ++k) {
        double h[FUZZY_MAX_SETS], area, moment;
        for (j = 0; j < system->output.n_sets; ++j) h[j] = 0.0;
        h[k] = 1.0;
        fuzzy_area_and_moment(system, h, &area, &moment);
        if (area > 0.0) {
            double c = moment / area;
            if (!found || c < *lo) *lo = c;
            if (!found || c > *hi) *hi = c;
            found = 1;
        }
    }
    if (!found) {
        snprintf(message, size, "output '%s': no set has area inside the universe", system->output.name);
        return -1;
    }
    return 0;
}
