/* Semi-active control laws, C flavour of src/mrcosim/physics/control.py (see control.h). */
#include "control.h"

#include "pyrepr.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

static const char *const VARIANT_NAMES[CONTROL_N_VARIANTS] = {
    "passive", "fuzzy", "improved_fuzzy", "skyhook_onoff", "skyhook_continuous",
    "groundhook", "hybrid", "add", "sh_add",
};

const char *control_variant_name(control_variant variant)
{
    return ((int)variant >= 0 && variant < CONTROL_N_VARIANTS) ? VARIANT_NAMES[variant] : "?";
}

int control_variant_from_name(const char *name, control_variant *variant, char *message, size_t size)
{
    char text[128];
    int k;
    for (k = 0; k < CONTROL_N_VARIANTS; ++k)
        if (name != NULL && strcmp(name, VARIANT_NAMES[k]) == 0) {
            *variant = (control_variant)k;
            return 0;
        }
    snprintf(message, size,
             "unknown controller variant %s (known: passive, fuzzy, improved_fuzzy, skyhook_onoff, "
             "skyhook_continuous, groundhook, hybrid, add, sh_add)",
             name ? pyrepr_string(name, text, sizeof text) : "None");
    return -1;
}

/* ------------------------------------------------------------------ parameter checks (control.py's) */

/* _number: "controller parameter 'key' must be a finite number, got nan". */
static int number(const char *key, double value, char *message, size_t size)
{
    char text[PYREPR_DOUBLE_SIZE];
    if (isfinite(value)) return 0;
    snprintf(message, size, "controller parameter '%s' must be a finite number, got %s", key,
             pyrepr_double(value, text));
    return -1;
}

/* _require: "controller parameter 'key' must be <what>, got <value>". */
static int require(const char *key, double value, int ok, const char *what, char *message, size_t size)
{
    char text[PYREPR_DOUBLE_SIZE];
    if (ok) return 0;
    snprintf(message, size, "controller parameter '%s' must be %s, got %s", key, what,
             pyrepr_double(value, text));
    return -1;
}

static int quantisation(const char *key, double value, char *message, size_t size)
{
    if (number(key, value, message, size)) return -1;
    return require(key, value, value != 0.0, "non-zero", message, size);
}

/* Paper Table 2 (rows: body acceleration NB..PB, columns: suspension velocity NB..PB), S M H = 0 1 2;
 * the last cell (printed "L") is fuzzy.rule_pb_pb. Table 3, ZE PS PM PB = 0 1 2 3 ("ZR" read as ZE). */
enum { S = 0, M = 1, H = 2 };
enum { ZE = 0, PS = 1, PM = 2, PB = 3 };
static const int TABLE_2[5][5] = {
    {S, S, H, H, H}, {S, S, M, M, M}, {M, S, S, S, S}, {M, M, S, S, S}, {H, H, H, S, H},
};
static const int TABLE_3[5][5] = {
    {PB, PM, PS, ZE, ZE}, {PM, PS, ZE, ZE, ZE}, {PS, ZE, ZE, ZE, PS}, {ZE, ZE, ZE, PS, PM}, {ZE, ZE, PS, PM, PB},
};

static int two_input_system(fuzzy_system *system, const int table[5][5], const char *output_name, int n_out,
                            double lo, double hi, char *message, size_t size)
{
    fuzzy_variable acc, vel, out;
    int rules[FUZZY_MAX_SETS][FUZZY_MAX_SETS], i, j;
    if (fuzzy_evenly_spaced_triangles(&acc, "body_acceleration", 5, -1.0, 1.0, message, size) ||
        fuzzy_evenly_spaced_triangles(&vel, "suspension_velocity", 5, -1.0, 1.0, message, size) ||
        fuzzy_evenly_spaced_triangles(&out, output_name, n_out, lo, hi, message, size))
        return -1;
    for (i = 0; i < 5; ++i)
        for (j = 0; j < 5; ++j) rules[i][j] = table[i][j];
    fuzzy_system_init(system, &acc, &vel, &out, (const int(*)[FUZZY_MAX_SETS])rules);
    return 0;
}

static int setup_fuzzy(control_model *m, const control_params *p, char *message, size_t size)
{
    int table[5][5], i, j, cell = -1;
    if (quantisation("fuzzy.k_acceleration", p->fuzzy_k_acceleration, message, size)) return -1;
    if (quantisation("fuzzy.k_velocity", p->fuzzy_k_velocity, message, size)) return -1;
    if (number("fuzzy.output_gain", p->fuzzy_output_gain, message, size)) return -1;
    if (require("fuzzy.output_gain", p->fuzzy_output_gain, p->fuzzy_output_gain >= 0.0, ">= 0", message, size))
        return -1;
    m->k_acc = p->fuzzy_k_acceleration;
    m->k_vel = p->fuzzy_k_velocity;
    m->gain = p->fuzzy_output_gain;
    if (p->fuzzy_rule_pb_pb != NULL) {
        if (strcmp(p->fuzzy_rule_pb_pb, "S") == 0) cell = S;
        if (strcmp(p->fuzzy_rule_pb_pb, "M") == 0) cell = M;
        if (strcmp(p->fuzzy_rule_pb_pb, "H") == 0) cell = H;
    }
    if (cell < 0) {
        char text[128];
        snprintf(message, size, "controller parameter 'fuzzy.rule_pb_pb' must be one of S, M, H, got %s",
                 p->fuzzy_rule_pb_pb ? pyrepr_string(p->fuzzy_rule_pb_pb, text, sizeof text) : "None");
        return -1;
    }
    for (i = 0; i < 5; ++i)
        for (j = 0; j < 5; ++j) table[i][j] = TABLE_2[i][j];
    table[4][4] = cell;
    if (two_input_system(&m->system, (const int(*)[5])table, "current", 3, -1.0, 1.0, message, size)) return -1;
    if (fuzzy_output_range(&m->system, &m->u_lo, &m->u_hi, message, size)) return -1;
    return 0;
}

static int setup_improved_fuzzy(control_model *m, const control_params *p, char *message, size_t size)
{
    double kc_min = p->improved_fuzzy_kc_min, kc_max = p->improved_fuzzy_kc_max;
    char bound[64], text[PYREPR_DOUBLE_SIZE];
    if (setup_fuzzy(m, p, message, size)) return -1;
    if (quantisation("improved_fuzzy.k_acceleration", p->improved_fuzzy_k_acceleration, message, size)) return -1;
    if (quantisation("improved_fuzzy.k_velocity", p->improved_fuzzy_k_velocity, message, size)) return -1;
    if (number("improved_fuzzy.kc_min", kc_min, message, size)) return -1;
    if (number("improved_fuzzy.kc_max", kc_max, message, size)) return -1;
    if (require("improved_fuzzy.kc_min", kc_min, kc_min >= 0.0, ">= 0", message, size)) return -1;
    snprintf(bound, sizeof bound, ">= improved_fuzzy.kc_min = %s", pyrepr_double(kc_min, text));
    if (require("improved_fuzzy.kc_max", kc_max, kc_max >= kc_min, bound, message, size)) return -1;
    m->kc_k_acc = p->improved_fuzzy_k_acceleration;
    m->kc_k_vel = p->improved_fuzzy_k_velocity;
    m->kc_is_constant = kc_min == kc_max;
    m->kc_constant = kc_min;
    if (!m->kc_is_constant && two_input_system(&m->kc_system, TABLE_3, "kc", 4, kc_min, kc_max, message, size))
        return -1;
    m->shared_inputs = m->kc_k_acc == m->k_acc && m->kc_k_vel == m->k_vel;
    return 0;
}

static int setup_skyhook_continuous(control_model *m, const control_params *p, char *message, size_t size)
{
    char text[PYREPR_DOUBLE_SIZE];
    damper_params inverse = p->inverse;
    double ratio, log_ratio;
    if (number("skyhook.c_sky", p->skyhook_c_sky, message, size)) return -1;
    if (require("skyhook.c_sky", p->skyhook_c_sky, p->skyhook_c_sky >= 0.0, ">= 0 N*s/m", message, size)) return -1;
    if (number("skyhook.tolerance", p->skyhook_tolerance, message, size)) return -1;
    if (require("skyhook.tolerance", p->skyhook_tolerance, p->skyhook_tolerance > 0.0, "> 0 A", message, size))
        return -1;
    m->c_sky = p->skyhook_c_sky;
    m->tolerance = p->skyhook_tolerance;
    if (!(inverse.lag_time_constant == 0.0)) {
        snprintf(message, size,
                 "controller parameter 'skyhook.inverse.lag.time_constant' must be 0: the inversion uses the "
                 "static (lag-free) force map, got %s",
                 pyrepr_double(inverse.lag_time_constant, text));
        return -1;
    }
    inverse.variant = DAMPER_TANH;
    if (damper_init(&m->damper, &inverse, message, size)) return -1;
    ratio = (m->i_max - m->i_min) / m->tolerance;
    log_ratio = ceil(log2(ratio));
    if (!isfinite(log_ratio)) {
        /* Python's math.ceil raises OverflowError here; the native flavour refuses the parameter instead */
        snprintf(message, size,
                 "controller parameter 'skyhook.tolerance' must be large enough for a finite bisection over "
                 "[i_min, i_max], got %s",
                 pyrepr_double(m->tolerance, text));
        return -1;
    }
    m->iterations = log_ratio < 1.0 ? 1 : (long)log_ratio;
    return 0;
}

int control_init(control_model *m, const control_params *p, char *message, size_t size)
{
    char bound[64], text[PYREPR_DOUBLE_SIZE];
    memset(m, 0, sizeof *m);
    if ((int)p->variant < 0 || p->variant >= CONTROL_N_VARIANTS) {
        snprintf(message, size, "unknown controller variant %d", (int)p->variant);
        return -1;
    }
    m->variant = p->variant;
    if (number("i_min", p->i_min, message, size)) return -1;
    if (number("i_max", p->i_max, message, size)) return -1;
    m->i_min = p->i_min;
    m->i_max = p->i_max;
    if (require("i_min", m->i_min, m->i_min >= 0.0, ">= 0 A", message, size)) return -1;
    snprintf(bound, sizeof bound, "> i_min = %s A", pyrepr_double(m->i_min, text));
    if (require("i_max", m->i_max, m->i_max > m->i_min, bound, message, size)) return -1;
    m->span = m->i_max - m->i_min;
    switch (p->variant) {
    case CONTROL_PASSIVE:
        if (number("passive.current", p->passive_current, message, size)) return -1;
        m->passive_level = p->passive_current;
        return 0;
    case CONTROL_FUZZY: return setup_fuzzy(m, p, message, size);
    case CONTROL_IMPROVED_FUZZY: return setup_improved_fuzzy(m, p, message, size);
    case CONTROL_SKYHOOK_CONTINUOUS: return setup_skyhook_continuous(m, p, message, size);
    case CONTROL_HYBRID:
        if (number("hybrid.weight", p->hybrid_weight, message, size)) return -1;
        if (require("hybrid.weight", p->hybrid_weight, 0.0 <= p->hybrid_weight && p->hybrid_weight <= 1.0,
                    "in [0, 1]", message, size))
            return -1;
        m->weight = p->hybrid_weight;
        return 0;
    case CONTROL_SH_ADD:
        if (number("sh_add.alpha", p->sh_add_alpha, message, size)) return -1;
        if (require("sh_add.alpha", p->sh_add_alpha, p->sh_add_alpha >= 0.0, ">= 0 rad/s", message, size))
            return -1;
        m->alpha2 = p->sh_add_alpha * p->sh_add_alpha;
        return 0;
    case CONTROL_SKYHOOK_ONOFF:
    case CONTROL_GROUNDHOOK:
    case CONTROL_ADD:
    case CONTROL_N_VARIANTS: return 0;
    }
    return 0;
}

int control_check_inputs(const control_inputs *u, char *message, size_t size)
{
    static const char *const names[5] = {"body_acceleration", "body_velocity", "wheel_velocity",
                                         "suspension_deflection", "suspension_velocity"};
    const double values[5] = {u->body_acceleration, u->body_velocity, u->wheel_velocity, u->suspension_deflection,
                              u->suspension_velocity};
    char text[PYREPR_DOUBLE_SIZE];
    int k;
    for (k = 0; k < 5; ++k)
        if (!isfinite(values[k])) {
            snprintf(message, size, "controller input '%s' must be a finite number, got %s", names[k],
                     pyrepr_double(values[k], text));
            return -1;
        }
    return 0;
}

/* ------------------------------------------------------------------ the laws */

static int skyhook_on(const control_inputs *u)
{
    return u->body_velocity * u->suspension_velocity > 0.0;
}

static int groundhook_on(const control_inputs *u)
{
    return -u->wheel_velocity * u->suspension_velocity > 0.0;
}

static int add_on(const control_inputs *u)
{
    return u->body_acceleration * u->suspension_velocity > 0.0;
}

int control_fuzzy_level(const control_model *m, const control_inputs *u, double *level, char *message, size_t size)
{
    double c;
    if (fuzzy_evaluate(&m->system, m->k_acc * u->body_acceleration, m->k_vel * u->suspension_velocity, &c, message,
                       size))
        return -1;
    *level = (c - m->u_lo) / (m->u_hi - m->u_lo);
    return 0;
}

int control_kc(const control_model *m, const control_inputs *u, double *kc, char *message, size_t size)
{
    if (m->kc_is_constant) {
        *kc = m->kc_constant;
        return 0;
    }
    return fuzzy_evaluate(&m->kc_system, m->kc_k_acc * u->body_acceleration, m->kc_k_vel * u->suspension_velocity,
                          kc, message, size);
}

static int improved_fuzzy_raw(const control_model *m, const control_inputs *u, double *raw, char *message,
                              size_t size)
{
    fuzzy_membership mem[2];
    double h[FUZZY_MAX_SETS], c, level, kc;
    fuzzy_memberships(&m->system, m->k_acc * u->body_acceleration, m->k_vel * u->suspension_velocity, mem);
    fuzzy_strengths(&m->system, mem, h);
    if (fuzzy_defuzzify(&m->system, h, &c, message, size)) return -1;
    level = (c - m->u_lo) / (m->u_hi - m->u_lo);
    if (m->kc_is_constant) {
        kc = m->kc_constant;
    } else if (m->shared_inputs) { /* same sets and factors: reuse the fuzzification */
        double hk[FUZZY_MAX_SETS];
        fuzzy_strengths(&m->kc_system, mem, hk);
        if (fuzzy_defuzzify(&m->kc_system, hk, &kc, message, size)) return -1;
    } else if (control_kc(m, u, &kc, message, size)) {
        return -1;
    }
    *raw = m->i_min + m->span * m->gain * kc * level;
    return 0;
}

/* Force of the inversion's damper model minus the demand, with damper.py's finiteness check. */
static int force_gap(const control_model *m, const control_inputs *u, double current, double target, double *gap,
                     char *message, size_t size)
{
    double f = damper_force(&m->damper, NULL, u->suspension_deflection, u->suspension_velocity, current);
    if (damper_check_force(&m->damper, f, u->suspension_deflection, u->suspension_velocity, current, message, size))
        return -1;
    *gap = f - target;
    return 0;
}

static int skyhook_continuous_raw(const control_model *m, const control_inputs *u, double *raw, char *message,
                                  size_t size)
{
    double target, lo, hi, g_lo, g_hi;
    long k;
    if (!skyhook_on(u)) {
        *raw = m->i_min;
        return 0;
    }
    target = m->c_sky * u->body_velocity;
    lo = m->i_min;
    hi = m->i_max;
    if (force_gap(m, u, lo, target, &g_lo, message, size) || force_gap(m, u, hi, target, &g_hi, message, size))
        return -1;
    if (g_lo == 0.0) {
        *raw = lo;
        return 0;
    }
    if (g_hi == 0.0) {
        *raw = hi;
        return 0;
    }
    if ((g_lo > 0.0) == (g_hi > 0.0)) { /* unreachable demand: saturate */
        *raw = fabs(g_lo) <= fabs(g_hi) ? lo : hi;
        return 0;
    }
    for (k = 0; k < m->iterations; ++k) {
        double mid = 0.5 * (lo + hi), g_mid;
        if (force_gap(m, u, mid, target, &g_mid, message, size)) return -1;
        if (g_mid == 0.0) {
            *raw = mid;
            return 0;
        }
        if ((g_mid > 0.0) == (g_lo > 0.0)) {
            lo = mid;
            g_lo = g_mid;
        } else {
            hi = mid;
        }
    }
    *raw = 0.5 * (lo + hi);
    return 0;
}

int control_current(const control_model *m, const control_inputs *u, double *current, char *message, size_t size)
{
    double raw = 0.0, level;
    switch (m->variant) {
    case CONTROL_PASSIVE: raw = m->passive_level; break;
    case CONTROL_FUZZY:
        if (control_fuzzy_level(m, u, &level, message, size)) return -1;
        raw = m->i_min + m->span * m->gain * level;
        break;
    case CONTROL_IMPROVED_FUZZY:
        if (improved_fuzzy_raw(m, u, &raw, message, size)) return -1;
        break;
    case CONTROL_SKYHOOK_ONOFF: raw = skyhook_on(u) ? m->i_max : m->i_min; break;
    case CONTROL_SKYHOOK_CONTINUOUS:
        if (skyhook_continuous_raw(m, u, &raw, message, size)) return -1;
        break;
    case CONTROL_GROUNDHOOK: raw = groundhook_on(u) ? m->i_max : m->i_min; break;
    case CONTROL_HYBRID:
        level = (skyhook_on(u) ? m->weight : 0.0) + (groundhook_on(u) ? (1.0 - m->weight) : 0.0);
        raw = m->i_min + (m->i_max - m->i_min) * level;
        break;
    case CONTROL_ADD: raw = add_on(u) ? m->i_max : m->i_min; break;
    case CONTROL_SH_ADD: {
        double acc = u->body_acceleration, vel = u->body_velocity;
        int on = (acc * acc - m->alpha2 * vel * vel > 0.0) ? add_on(u) : skyhook_on(u);
        raw = on ? m->i_max : m->i_min;
        break;
    }
    case CONTROL_N_VARIANTS: break;
    }
    if (raw < m->i_min)
        *current = m->i_min;
    else if (raw > m->i_max)
        *current = m->i_max;
    else
        *current = raw;
    return 0;
}
