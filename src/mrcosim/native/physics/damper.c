/* MR damper models, C flavour of src/mrcosim/physics/damper.py (see damper.h). */
#include "damper.h"

#include "pyrepr.h"

#include <float.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ------------------------------------------------------------------ names and validation tables */

static const char *const VARIANT_NAMES[] = {"tanh", "bouc_wen", "bingham", "linear"};

const char *damper_variant_name(damper_variant variant)
{
    return (variant >= DAMPER_TANH && variant <= DAMPER_LINEAR) ? VARIANT_NAMES[variant] : "?";
}

int damper_variant_from_name(const char *name, damper_variant *variant, char *message, size_t size)
{
    char text[128];
    int k;
    for (k = 0; k < 4; ++k)
        if (name != NULL && strcmp(name, VARIANT_NAMES[k]) == 0) {
            *variant = (damper_variant)k;
            return 0;
        }
    snprintf(message, size, "unknown damper variant %s; known variants: tanh, bouc_wen, bingham, linear",
             name ? pyrepr_string(name, text, sizeof text) : "None");
    return -1;
}

typedef struct {
    const char *key;
    size_t offset; /* of the double in damper_params */
} parameter_entry;

#define TANH(field, index) offsetof(damper_params, tanh) + offsetof(damper_tanh_params, field) + (index) * sizeof(double)
#define BINGHAM(field, index) \
    offsetof(damper_params, bingham) + offsetof(damper_bingham_params, field) + (index) * sizeof(double)
#define BW(field) offsetof(damper_params, bouc_wen) + offsetof(damper_bouc_wen_params, field)

/* The Python KEYS of each variant, in their order (finiteness is checked in this order). */
static const parameter_entry TANH_KEYS[] = {
    {"tanh.c0_0", TANH(c0, 0)}, {"tanh.c0_1", TANH(c0, 1)}, {"tanh.c0_2", TANH(c0, 2)},
    {"tanh.k0_0", TANH(k0, 0)}, {"tanh.k0_1", TANH(k0, 1)}, {"tanh.k0_2", TANH(k0, 2)},
    {"tanh.alpha_0", TANH(alpha, 0)}, {"tanh.alpha_1", TANH(alpha, 1)}, {"tanh.alpha_2", TANH(alpha, 2)},
    {"tanh.nu_0", TANH(nu, 0)}, {"tanh.nu_1", TANH(nu, 1)}, {"tanh.nu_2", TANH(nu, 2)},
    {"tanh.beta", TANH(beta, 0)}, {"tanh.f0", TANH(f0, 0)}, {"tanh.sign_smoothing", TANH(sign_smoothing, 0)},
};
static const parameter_entry BINGHAM_KEYS[] = {
    {"bingham.c0_0", BINGHAM(c0, 0)}, {"bingham.c0_1", BINGHAM(c0, 1)}, {"bingham.c0_2", BINGHAM(c0, 2)},
    {"bingham.fc_0", BINGHAM(fc, 0)}, {"bingham.fc_1", BINGHAM(fc, 1)}, {"bingham.fc_2", BINGHAM(fc, 2)},
    {"bingham.f0", BINGHAM(f0, 0)}, {"bingham.sign_smoothing", BINGHAM(sign_smoothing, 0)},
};
static const parameter_entry LINEAR_KEYS[] = {
    {"linear.c", offsetof(damper_params, linear) + offsetof(damper_linear_params, c)},
};
static const parameter_entry BOUC_WEN_KEYS[] = {
    {"bouc_wen.c0a", BW(c0a)}, {"bouc_wen.c0b", BW(c0b)}, {"bouc_wen.k0", BW(k0)},
    {"bouc_wen.c1a", BW(c1a)}, {"bouc_wen.c1b", BW(c1b)}, {"bouc_wen.k1", BW(k1)},
    {"bouc_wen.x0", BW(x0)}, {"bouc_wen.alpha_a", BW(alpha_a)}, {"bouc_wen.alpha_b", BW(alpha_b)},
    {"bouc_wen.gamma", BW(gamma)}, {"bouc_wen.beta", BW(beta)}, {"bouc_wen.A", BW(A)},
    {"bouc_wen.n", BW(n)}, {"bouc_wen.eta", BW(eta)}, {"bouc_wen.volts_per_amp", BW(volts_per_amp)},
};

typedef enum { AT_LEAST_0, ABOVE_0, AT_LEAST_1 } bound;

typedef struct {
    int key; /* index into the variant's key table */
    bound what;
} parameter_check;

/* The constructors' _require checks, in their order. */
static const parameter_check TANH_CHECKS[] = {{0, AT_LEAST_0}, {6, AT_LEAST_0}, {12, AT_LEAST_0}, {14, AT_LEAST_0}};
static const parameter_check BINGHAM_CHECKS[] = {{0, AT_LEAST_0}, {3, AT_LEAST_0}, {7, AT_LEAST_0}};
static const parameter_check LINEAR_CHECKS[] = {{0, AT_LEAST_0}};
static const parameter_check BOUC_WEN_CHECKS[] = {
    {0, ABOVE_0}, {3, ABOVE_0}, {1, AT_LEAST_0}, {4, AT_LEAST_0}, {7, AT_LEAST_0}, {8, AT_LEAST_0},
    {2, AT_LEAST_0}, {5, AT_LEAST_0}, {12, AT_LEAST_1}, {13, ABOVE_0}, {14, AT_LEAST_0},
};

#define COUNT(array) (sizeof(array) / sizeof((array)[0]))

static double parameter_value(const damper_params *p, const parameter_entry *entry)
{
    double value;
    memcpy(&value, (const char *)p + entry->offset, sizeof value);
    return value;
}

int damper_init(damper_model *model, const damper_params *p, char *message, size_t size)
{
    const parameter_entry *keys;
    const parameter_check *checks;
    size_t n_keys, n_checks, k;
    int inner_states;
    char text[PYREPR_DOUBLE_SIZE];
    const char *variant = damper_variant_name(p->variant);
    switch (p->variant) {
    case DAMPER_TANH:
        keys = TANH_KEYS, n_keys = COUNT(TANH_KEYS), checks = TANH_CHECKS, n_checks = COUNT(TANH_CHECKS);
        inner_states = 0;
        break;
    case DAMPER_BOUC_WEN:
        keys = BOUC_WEN_KEYS, n_keys = COUNT(BOUC_WEN_KEYS);
        checks = BOUC_WEN_CHECKS, n_checks = COUNT(BOUC_WEN_CHECKS);
        inner_states = 3;
        break;
    case DAMPER_BINGHAM:
        keys = BINGHAM_KEYS, n_keys = COUNT(BINGHAM_KEYS);
        checks = BINGHAM_CHECKS, n_checks = COUNT(BINGHAM_CHECKS);
        inner_states = 0;
        break;
    case DAMPER_LINEAR:
        keys = LINEAR_KEYS, n_keys = COUNT(LINEAR_KEYS), checks = LINEAR_CHECKS, n_checks = COUNT(LINEAR_CHECKS);
        inner_states = 0;
        break;
    default:
        snprintf(message, size, "unknown damper variant %d; known variants: tanh, bouc_wen, bingham, linear",
                 (int)p->variant);
        return -1;
    }
    for (k = 0; k < n_keys; ++k) {
        double value = parameter_value(p, &keys[k]);
        if (!isfinite(value)) {
            snprintf(message, size, "damper '%s': parameter '%s' must be finite, got %s", variant, keys[k].key,
                     pyrepr_double(value, text));
            return -1;
        }
    }
    for (k = 0; k < n_checks; ++k) {
        const parameter_entry *entry = &keys[checks[k].key];
        double value = parameter_value(p, entry);
        int ok = checks[k].what == AT_LEAST_0 ? value >= 0.0 : checks[k].what == ABOVE_0 ? value > 0.0 : value >= 1.0;
        if (!ok) {
            const char *what = checks[k].what == AT_LEAST_0 ? ">= 0" : checks[k].what == ABOVE_0 ? "> 0" : ">= 1";
            snprintf(message, size, "damper '%s': parameter '%s' = %s must be %s", variant, entry->key,
                     pyrepr_double(value, text), what);
            return -1;
        }
    }
    if (!isfinite(p->lag_time_constant)) {
        snprintf(message, size, "damper '%s': parameter 'lag.time_constant' must be finite, got %s", variant,
                 pyrepr_double(p->lag_time_constant, text));
        return -1;
    }
    if (!(p->lag_time_constant >= 0.0)) {
        snprintf(message, size, "damper '%s': parameter 'lag.time_constant' = %s must be >= 0 (0 = no lag)",
                 variant, pyrepr_double(p->lag_time_constant, text));
        return -1;
    }
    model->p = *p;
    model->inner_states = inner_states;
    model->lagged = p->lag_time_constant > 0.0;
    model->n_states = inner_states + (model->lagged ? 1 : 0);
    return 0;
}

int damper_n_states(const damper_model *model)
{
    return model->n_states;
}

/* ------------------------------------------------------------------ helpers (damper.py's) */

static double sgn(double value)
{
    return value > 0.0 ? 1.0 : (value < 0.0 ? -1.0 : 0.0);
}

/* sgn(value) (exact if eps == 0, else tanh(value/eps)) and its derivative (0 for the exact sign). */
static double sign_and_slope(double value, double eps, double *slope)
{
    if (eps > 0.0) {
        double s = tanh(value / eps);
        *slope = (1.0 - s * s) / eps;
        return s;
    }
    *slope = 0.0;
    return sgn(value);
}

static double quadratic(const double p[3], double current)
{
    return p[0] + current * (p[1] + current * p[2]);
}

/* ------------------------------------------------------------------ the variants at a given current */

static double tanh_force(const damper_tanh_params *p, double x, double v, double current)
{
    double c0 = quadratic(p->c0, current);
    double k0 = quadratic(p->k0, current);
    double alpha = quadratic(p->alpha, current);
    double nu = quadratic(p->nu, current);
    double ds;
    double s = sign_and_slope(x, p->sign_smoothing, &ds);
    return c0 * v + k0 * x + alpha * tanh(p->beta * (v + nu * s)) + p->f0;
}

static double tanh_velocity_gradient(const damper_tanh_params *p, double x, double v, double current)
{
    double nu = quadratic(p->nu, current);
    double ds;
    double s = sign_and_slope(x, p->sign_smoothing, &ds);
    double th = tanh(p->beta * (v + nu * s));
    return quadratic(p->c0, current) + quadratic(p->alpha, current) * p->beta * (1.0 - th * th);
}

static double tanh_displacement_gradient(const damper_tanh_params *p, double x, double v, double current)
{
    double nu = quadratic(p->nu, current);
    double ds;
    double s = sign_and_slope(x, p->sign_smoothing, &ds);
    double th = tanh(p->beta * (v + nu * s));
    return quadratic(p->k0, current) + quadratic(p->alpha, current) * p->beta * (1.0 - th * th) * nu * ds;
}

static double bingham_force(const damper_bingham_params *p, double v, double current)
{
    double ds;
    double s = sign_and_slope(v, p->sign_smoothing, &ds);
    return quadratic(p->c0, current) * v + quadratic(p->fc, current) * s + p->f0;
}

static double bingham_velocity_gradient(const damper_bingham_params *p, double v, double current)
{
    double ds;
    (void)sign_and_slope(v, p->sign_smoothing, &ds);
    return quadratic(p->c0, current) + quadratic(p->fc, current) * ds;
}

/* yd = (alpha*z + c0*v + k0*(x - y)) / (c0 + c1), alpha, c0, c1 at the filtered voltage u. */
static double bouc_wen_ydot(const damper_bouc_wen_params *p, const double *s, double x, double v)
{
    double z = s[0], y = s[1], u = s[2];
    double c0 = p->c0a + p->c0b * u;
    double c1 = p->c1a + p->c1b * u;
    double alpha = p->alpha_a + p->alpha_b * u;
    return (alpha * z + c0 * v + p->k0 * (x - y)) / (c0 + c1);
}

static double bouc_wen_force(const damper_bouc_wen_params *p, const double *s, double x, double v)
{
    double c1 = p->c1a + p->c1b * s[2];
    return c1 * bouc_wen_ydot(p, s, x, v) + p->k1 * (x - p->x0);
}

static void bouc_wen_derivative(const damper_bouc_wen_params *p, const double *s, double x, double v,
                                double current, double *ds)
{
    double z = s[0], u = s[2];
    double yd = bouc_wen_ydot(p, s, x, v);
    double w = v - yd;
    double az = fabs(z);
    ds[0] = -p->gamma * fabs(w) * z * pow(az, p->n - 1.0) - p->beta * w * pow(az, p->n) + p->A * w;
    ds[1] = yd;
    ds[2] = -p->eta * (u - p->volts_per_amp * current);
}

static double inner_force(const damper_model *m, const double *s, double x, double v, double current)
{
    switch (m->p.variant) {
    case DAMPER_TANH: return tanh_force(&m->p.tanh, x, v, current);
    case DAMPER_BOUC_WEN: return bouc_wen_force(&m->p.bouc_wen, s, x, v);
    case DAMPER_BINGHAM: return bingham_force(&m->p.bingham, v, current);
    case DAMPER_LINEAR: return m->p.linear.c * v;
    }
    return NAN;
}

static double inner_velocity_gradient(const damper_model *m, const double *s, double x, double v, double current)
{
    switch (m->p.variant) {
    case DAMPER_TANH: return tanh_velocity_gradient(&m->p.tanh, x, v, current);
    case DAMPER_BOUC_WEN: {
        const damper_bouc_wen_params *p = &m->p.bouc_wen;
        double c0 = p->c0a + p->c0b * s[2];
        double c1 = p->c1a + p->c1b * s[2];
        return c0 * c1 / (c0 + c1);
    }
    case DAMPER_BINGHAM: return bingham_velocity_gradient(&m->p.bingham, v, current);
    case DAMPER_LINEAR: return m->p.linear.c;
    }
    return NAN;
}

static double inner_displacement_gradient(const damper_model *m, const double *s, double x, double v,
                                          double current)
{
    switch (m->p.variant) {
    case DAMPER_TANH: return tanh_displacement_gradient(&m->p.tanh, x, v, current);
    case DAMPER_BOUC_WEN: {
        const damper_bouc_wen_params *p = &m->p.bouc_wen;
        double c0 = p->c0a + p->c0b * s[2];
        double c1 = p->c1a + p->c1b * s[2];
        return p->k1 + c1 * p->k0 / (c0 + c1);
    }
    case DAMPER_BINGHAM:
    case DAMPER_LINEAR: return 0.0;
    }
    return NAN;
}

/* ------------------------------------------------------------------ public interface (lag wrapper inside) */

/* The current the wrapped model sees: the lag's state i_eff (last) if lagged, else the command. */
static double model_current(const damper_model *m, const double *state, double current)
{
    return m->lagged ? state[m->n_states - 1] : current;
}

void damper_initial_state(const damper_model *model, double x, double current, double *state)
{
    if (model->p.variant == DAMPER_BOUC_WEN) {
        state[0] = 0.0;
        state[1] = x;
        state[2] = model->p.bouc_wen.volts_per_amp * current;
    }
    if (model->lagged) state[model->n_states - 1] = current;
}

double damper_force(const damper_model *model, const double *state, double x, double v, double current)
{
    return inner_force(model, state, x, v, model_current(model, state, current));
}

void damper_derivative(const damper_model *model, const double *state, double x, double v, double current,
                       double *ds)
{
    double i = model_current(model, state, current);
    if (model->p.variant == DAMPER_BOUC_WEN) bouc_wen_derivative(&model->p.bouc_wen, state, x, v, i, ds);
    if (model->lagged) ds[model->n_states - 1] = (current - i) / model->p.lag_time_constant;
}

double damper_force_velocity_gradient(const damper_model *model, const double *state, double x, double v,
                                      double current)
{
    return inner_velocity_gradient(model, state, x, v, model_current(model, state, current));
}

double damper_force_displacement_gradient(const damper_model *model, const double *state, double x, double v,
                                          double current)
{
    return inner_displacement_gradient(model, state, x, v, model_current(model, state, current));
}

double damper_effective_current(const damper_model *model, const double *state, double current)
{
    return model_current(model, state, current);
}

double damper_command_voltage(const damper_model *model, double current)
{
    return model->p.variant == DAMPER_BOUC_WEN ? model->p.bouc_wen.volts_per_amp * current : 0.0;
}

/* ------------------------------------------------------------------ Jacobian and the sub-step hint */

static void bouc_wen_jacobian(const damper_bouc_wen_params *p, const double *s, double x, double v, double *j,
                              int stride)
{
    double z = s[0], y = s[1], u = s[2];
    double c0 = p->c0a + p->c0b * u;
    double c1 = p->c1a + p->c1b * u;
    double alpha = p->alpha_a + p->alpha_b * u;
    double total = c0 + c1;
    double yd = (alpha * z + c0 * v + p->k0 * (x - y)) / total;
    double w = v - yd;
    double n = p->n;
    double az = fabs(z);
    double sz = sgn(z);
    double sw = sgn(w);
    double azn1 = pow(az, n - 1.0);
    double dyd_dz = alpha / total;
    double dyd_dy = -p->k0 / total;
    double dyd_du = (p->alpha_b * z + p->c0b * v - yd * (p->c0b + p->c1b)) / total;
    /* zd = f(z, w) with w = v - yd(z, y, u): chain rule through w */
    double dzd_dw = -p->gamma * sw * z * azn1 - p->beta * pow(az, n) + p->A;
    double dzd_dz_w = -p->gamma * fabs(w) * n * azn1 - p->beta * w * n * azn1 * sz;
    j[0] = dzd_dz_w - dzd_dw * dyd_dz;
    j[1] = -dzd_dw * dyd_dy;
    j[2] = -dzd_dw * dyd_du;
    j[stride] = dyd_dz;
    j[stride + 1] = dyd_dy;
    j[stride + 2] = dyd_du;
    j[2 * stride] = 0.0;
    j[2 * stride + 1] = 0.0;
    j[2 * stride + 2] = -p->eta;
}

void damper_state_jacobian(const damper_model *model, const double *state, double x, double v, double current,
                           double *jac)
{
    int n = model->n_states, inner = model->inner_states, k;
    (void)current; /* no variant's Jacobian depends on the current (Bouc-Wen's enters through u) */
    if (n == 0) return;
    for (k = 0; k < n * n; ++k) jac[k] = 0.0;
    if (model->p.variant == DAMPER_BOUC_WEN) bouc_wen_jacobian(&model->p.bouc_wen, state, x, v, jac, n);
    if (model->lagged) {
        /* the inner derivative's current gradient is the column of i_eff; the last row is the lag's */
        if (model->p.variant == DAMPER_BOUC_WEN)
            jac[2 * n + inner] = model->p.bouc_wen.eta * model->p.bouc_wen.volts_per_amp;
        jac[inner * n + inner] = -1.0 / model->p.lag_time_constant;
    }
}

void damper_derivative_current_gradient(const damper_model *model, const double *state, double x, double v,
                                        double current, double *out)
{
    (void)state, (void)x, (void)v, (void)current;
    if (model->lagged) {
        int k;
        for (k = 0; k < model->inner_states; ++k) out[k] = 0.0;
        out[model->inner_states] = 1.0 / model->p.lag_time_constant;
    } else if (model->p.variant == DAMPER_BOUC_WEN) {
        out[0] = 0.0;
        out[1] = 0.0;
        out[2] = model->p.bouc_wen.eta * model->p.bouc_wen.volts_per_amp;
    }
}

/* cmath.sqrt of the real number value (CPython's cmath_sqrt_impl with a zero imaginary part). */
static void cpython_sqrt_of_real(double value, double *re, double *im)
{
    double ax, s;
    if (isnan(value)) {
        *re = *im = NAN;
        return;
    }
    if (isinf(value)) {
        *re = value > 0.0 ? INFINITY : 0.0;
        *im = value > 0.0 ? 0.0 : INFINITY;
        return;
    }
    if (value == 0.0) {
        *re = 0.0;
        *im = 0.0;
        return;
    }
    ax = fabs(value);
    if (ax < DBL_MIN) {
        ax = ldexp(ax, 53);
        s = ldexp(sqrt(ax + hypot(ax, 0.0)), -27);
    } else {
        ax /= 8.0;
        s = 2.0 * sqrt(ax + hypot(ax, 0.0 / 8.0));
    }
    if (value >= 0.0) {
        *re = s;
        *im = 0.0 / (2.0 * s);
    } else {
        *re = 0.0 / (2.0 * s);
        *im = s;
    }
}

/* _euler_half_limit over one eigenvalue: min(h, -re/|lambda|^2) for a damped mode. */
static double euler_half_limit(double h, double re, double im)
{
    double mag2 = re * re + im * im;
    if (re < 0.0 && mag2 > 0.0) {
        double candidate = -re / mag2;
        if (candidate < h) h = candidate;
    }
    return h;
}

static double ode_half_limit(const damper_model *m, const double *state, double x, double v, double current)
{
    double h = INFINITY;
    if (m->p.variant == DAMPER_BOUC_WEN) {
        /* u evolves on its own (row 3 is [0, 0, -eta]): eigenvalues are -eta and those of the z-y block */
        double j[9], tr, det, root_re, root_im, half;
        bouc_wen_jacobian(&m->p.bouc_wen, state, x, v, j, 3);
        tr = j[0] + j[4];
        det = j[0] * j[4] - j[1] * j[3];
        cpython_sqrt_of_real(tr * tr / 4.0 - det, &root_re, &root_im);
        half = tr / 2.0;
        h = euler_half_limit(h, half + root_re, 0.0 + root_im);
        h = euler_half_limit(h, half - root_re, 0.0 - root_im);
        h = euler_half_limit(h, j[8], 0.0);
    }
    (void)current;
    if (m->lagged && m->p.lag_time_constant < h) h = m->p.lag_time_constant;
    return h;
}

int damper_max_stable_step(const damper_model *model, const double *state, double x, double v, double current,
                           const double *mass, double *step, char *message, size_t size)
{
    double h = ode_half_limit(model, state, x, v, model_current(model, state, current));
    if (mass != NULL) {
        double c;
        if (!(isfinite(*mass) && *mass > 0.0)) {
            char text[PYREPR_DOUBLE_SIZE];
            snprintf(message, size, "max_stable_step: mass must be a positive finite number of kg, got %s",
                     pyrepr_double(*mass, text));
            return -1;
        }
        c = damper_force_velocity_gradient(model, state, x, v, current);
        if (c > 0.0 && *mass / c < h) h = *mass / c;
    }
    *step = h;
    return 0;
}

int damper_check_force(const damper_model *model, double force, double x, double v, double current,
                       char *message, size_t size)
{
    char f[PYREPR_DOUBLE_SIZE], xs[PYREPR_DOUBLE_SIZE], vs[PYREPR_DOUBLE_SIZE], is[PYREPR_DOUBLE_SIZE];
    if (isfinite(force)) return 0;
    snprintf(message, size, "damper '%s': force is not finite (%s) for x=%s m, v=%s m/s, current=%s A",
             damper_variant_name(model->p.variant), pyrepr_double(force, f), pyrepr_double(x, xs),
             pyrepr_double(v, vs), pyrepr_double(current, is));
    return -1;
}

double damper_clamp_current(double current, double current_max)
{
    double clamped = current;
    if (0.0 > clamped) clamped = 0.0;         /* max(current, 0.0) */
    if (current_max < clamped) clamped = current_max; /* min(., current_max) */
    return clamped;
}

int damper_substeps(double h, double max_internal_step, long max_substeps, long *count, char *message,
                    size_t size)
{
    double n = ceil(h / max_internal_step - 1e-9);
    char hs[PYREPR_DOUBLE_SIZE], ms[PYREPR_DOUBLE_SIZE];
    if (!(n <= (double)max_substeps)) {
        snprintf(message, size,
                 "communication step h = %s s needs more than MAX_SUBSTEPS_PER_STEP = %ld RK4 sub-steps of "
                 "max_internal_step = %s s",
                 pyrepr_double(h, hs), max_substeps,
                 pyrepr_double(max_internal_step, ms));
        return -1;
    }
    *count = n < 1.0 ? 1 : (long)n;
    return 0;
}

/* ------------------------------------------------------------------ RK4 (physics.vehicle.rk4_step) */

void damper_advance(const damper_model *model, double *state, double x0, double v, double current, double h,
                    long count)
{
    int n = model->n_states, j;
    long i;
    double sub, half;
    if (n == 0) return;
    sub = h / (double)count;
    half = 0.5 * sub;
    for (i = 0; i < count; ++i) {
        double k1[DAMPER_MAX_STATES], k2[DAMPER_MAX_STATES], k3[DAMPER_MAX_STATES], k4[DAMPER_MAX_STATES];
        double tmp[DAMPER_MAX_STATES];
        double base = x0 + v * (double)i * sub;
        double sixth = sub / 6.0;
        damper_derivative(model, state, base + v * 0.0, v, current, k1);
        for (j = 0; j < n; ++j) tmp[j] = state[j] + half * k1[j];
        damper_derivative(model, tmp, base + v * half, v, current, k2);
        for (j = 0; j < n; ++j) tmp[j] = state[j] + half * k2[j];
        damper_derivative(model, tmp, base + v * half, v, current, k3);
        for (j = 0; j < n; ++j) tmp[j] = state[j] + sub * k3[j];
        damper_derivative(model, tmp, base + v * sub, v, current, k4);
        for (j = 0; j < n; ++j) state[j] = state[j] + sixth * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
    }
}
