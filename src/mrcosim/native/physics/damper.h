/* MR damper models: the C flavour of src/mrcosim/physics/damper.py (the specification).
 *
 * Pure functions of (state, inputs, parameters), no FMI: the FMU adapter
 * (fmus/Damper/model.c) and the controller's damper inversion (control.c) call
 * them. SI at every argument: x relative displacement (m), v relative velocity
 * (m/s), current coil current (A, >= 0: the caller clamps), force N (resists
 * v > 0). The state is a double array of damper_n_states() entries, at most
 * DAMPER_MAX_STATES (Bouc-Wen [z, y, u] plus the lag's i_eff).
 *
 * Every expression follows the Python arithmetic operation by operation (same
 * order of additions and multiplications; compile with -ffp-contract=off), so
 * the two flavours agree bit for bit where libm's tanh/pow agree.
 *
 * Variants, equations and parameter meanings: see the Python module docstring;
 * the parameters here are the same dotted keys with '.' -> '_'. Validation
 * (damper_init) makes the Python constructors' checks in their order, with
 * their one-line messages. */
#ifndef MRCOSIM_PHYSICS_DAMPER_H
#define MRCOSIM_PHYSICS_DAMPER_H

#include <stddef.h>

#define DAMPER_MAX_STATES 4
#define DAMPER_MESSAGE_SIZE 512

typedef enum {
    DAMPER_TANH = 0,
    DAMPER_BOUC_WEN = 1,
    DAMPER_BINGHAM = 2,
    DAMPER_LINEAR = 3
} damper_variant;

typedef struct {
    double c0[3], k0[3], alpha[3], nu[3]; /* p(I) = p[0] + p[1]*I + p[2]*I^2 */
    double beta, f0, sign_smoothing;
} damper_tanh_params;

typedef struct {
    double c0a, c0b, k0, c1a, c1b, k1, x0, alpha_a, alpha_b, gamma, beta, A, n, eta, volts_per_amp;
} damper_bouc_wen_params;

typedef struct {
    double c0[3], fc[3];
    double f0, sign_smoothing;
} damper_bingham_params;

typedef struct {
    double c;
} damper_linear_params;

/* All parameters of every variant (an FMU passes all at once); only the chosen variant's are read. */
typedef struct {
    damper_variant variant;
    damper_tanh_params tanh;
    damper_bouc_wen_params bouc_wen;
    damper_bingham_params bingham;
    damper_linear_params linear;
    double lag_time_constant; /* s; 0 = no lag, > 0 wraps the model in the current lag */
} damper_params;

typedef struct {
    damper_params p;
    int inner_states; /* states of the variant itself */
    int n_states;     /* plus one (i_eff, last) with the lag */
    int lagged;
} damper_model;

/* Variant from its name ("tanh", "bouc_wen", "bingham", "linear"); 0 on success, else -1 and the
 * Python message ("unknown damper variant 'x'; known variants: ...") in message. */
int damper_variant_from_name(const char *name, damper_variant *variant, char *message, size_t size);
const char *damper_variant_name(damper_variant variant);

/* Validate p (the Python constructors' checks, in order) and build the model; 0 on success, else -1
 * with the Python ValueError text in message. */
int damper_init(damper_model *model, const damper_params *p, char *message, size_t size);

int damper_n_states(const damper_model *model);
/* At rest at x with current applied long enough to settle (fills damper_n_states() entries). */
void damper_initial_state(const damper_model *model, double x, double current, double *state);
double damper_force(const damper_model *model, const double *state, double x, double v, double current);
/* d(state)/dt into ds (nothing for algebraic models). */
void damper_derivative(const damper_model *model, const double *state, double x, double v, double current,
                       double *ds);
double damper_force_velocity_gradient(const damper_model *model, const double *state, double x, double v,
                                      double current);
double damper_force_displacement_gradient(const damper_model *model, const double *state, double x, double v,
                                          double current);
double damper_effective_current(const damper_model *model, const double *state, double current);
/* Bouc-Wen command voltage v_cmd = volts_per_amp*current (V); 0 for the other variants. */
double damper_command_voltage(const damper_model *model, double current);

/* d(derivative)/d(state), row-major n_states x n_states into jac (row i = d(ds_i/dt)/d(s_j)); nothing if
 * algebraic. Analytic, as DamperModel.state_jacobian. */
void damper_state_jacobian(const damper_model *model, const double *state, double x, double v, double current,
                           double *jac);
/* d(derivative)/d(current) per state into out (nothing if algebraic). */
void damper_derivative_current_gradient(const damper_model *model, const double *state, double x, double v,
                                        double current, double *out);
/* DamperModel.max_stable_step: half the explicit-Euler limit of the model ODE (exact eigenvalues) and, if
 * mass is not NULL, of mass/(dF/dv); INFINITY when nothing limits. -1 with Python's message for a mass
 * that is not a positive finite number. */
int damper_max_stable_step(const damper_model *model, const double *state, double x, double v, double current,
                           const double *mass, double *step, char *message, size_t size);

/* The Python check of a computed force: 0 if finite, else -1 and "damper 'tanh': force is not finite
 * (nan) for x=... m, v=... m/s, current=... A". */
int damper_check_force(const damper_model *model, double force, double x, double v, double current,
                       char *message, size_t size);

/* min(max(current, 0), current_max) with Python's min/max semantics (NaN passes through). */
double damper_clamp_current(double current, double current_max);

/* Number of RK4 sub-steps fmus/Damper/slave.py takes over h: max(1, ceil(h/max_internal_step - 1e-9)).
 * 0 on success; -1 if it is above max_substeps (the adapter passes MAX_SUBSTEPS_PER_STEP of
 * physics/limits.py, MC_LIMIT_MAX_SUBSTEPS_PER_STEP; the message names the bound). */
int damper_substeps(double h, double max_internal_step, long max_substeps, long *count, char *message,
                    size_t size);

/* Advance state over a communication step of length h with x(t) = x0 + v*t and current held, by
 * `count` RK4 sub-steps (damper_substeps), exactly as fmus/Damper/slave.py with
 * physics.vehicle.rk4_step. No-op for algebraic models. */
void damper_advance(const damper_model *model, double *state, double x0, double v, double current, double h,
                    long count);

#endif
