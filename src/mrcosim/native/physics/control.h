/* Semi-active control laws: C flavour of src/mrcosim/physics/control.py (the specification).
 *
 * Every law is a stateless map of the measured suspension states (SI) to a coil
 * current clamped to [i_min, i_max]; the module docstring of control.py records
 * the choices (membership breakpoints, quantisation, Kc combination, signs,
 * the damper inversion of the continuous skyhook). The arithmetic follows the
 * Python code operation by operation. All tables live inside control_model
 * (fixed-size arrays, no allocation, no shared state). */
#ifndef MRCOSIM_PHYSICS_CONTROL_H
#define MRCOSIM_PHYSICS_CONTROL_H

#include <stddef.h>

#include "damper.h"
#include "fuzzy.h"

#define CONTROL_MESSAGE_SIZE 512

typedef enum {
    CONTROL_PASSIVE = 0,
    CONTROL_FUZZY,
    CONTROL_IMPROVED_FUZZY,
    CONTROL_SKYHOOK_ONOFF,
    CONTROL_SKYHOOK_CONTINUOUS,
    CONTROL_GROUNDHOOK,
    CONTROL_HYBRID,
    CONTROL_ADD,
    CONTROL_SH_ADD,
    CONTROL_N_VARIANTS
} control_variant;

/* The parameters of every law (dotted keys of models/controller-defaults.toml, '.' -> '_'); only those
 * the chosen variant reads are validated, as in Python. */
typedef struct {
    control_variant variant;
    double i_min, i_max;
    double passive_current;
    double fuzzy_k_velocity, fuzzy_k_acceleration;
    const char *fuzzy_rule_pb_pb; /* "S", "M" or "H"; read during control_init only */
    double fuzzy_output_gain;
    double improved_fuzzy_k_velocity, improved_fuzzy_k_acceleration;
    double improved_fuzzy_kc_min, improved_fuzzy_kc_max;
    double skyhook_c_sky, skyhook_tolerance;
    double hybrid_weight;
    double sh_add_alpha;
    /* Damper model the continuous skyhook inverts: the 'tanh' defaults (damper-tanh-reading-a) with
     * any skyhook.inverse.* overrides applied; its lag must be 0. */
    damper_params inverse;
} control_params;

typedef struct {
    double body_acceleration;     /* zs_dd, m/s^2 */
    double body_velocity;         /* zs_d, m/s */
    double wheel_velocity;        /* zu_d, m/s */
    double suspension_deflection; /* zs - zu, m */
    double suspension_velocity;   /* zs_d - zu_d, m/s */
} control_inputs;

typedef struct {
    control_variant variant;
    double i_min, i_max, span;
    double passive_level;
    /* fuzzy and improved fuzzy */
    double k_acc, k_vel, gain, u_lo, u_hi;
    fuzzy_system system;
    double kc_k_acc, kc_k_vel;
    int kc_is_constant, shared_inputs;
    double kc_constant;
    fuzzy_system kc_system;
    /* skyhook continuous */
    double c_sky, tolerance;
    long iterations;
    damper_model damper;
    /* hybrid, SH-ADD */
    double weight, alpha2;
} control_model;

/* Variant from its name; 0 on success, else -1 and Python's "unknown controller variant ..." message. */
int control_variant_from_name(const char *name, control_variant *variant, char *message, size_t size);
const char *control_variant_name(control_variant variant);

/* Validate (Python's checks in their order, same messages) and build; 0 on success, -1 with message. */
int control_init(control_model *model, const control_params *params, char *message, size_t size);

/* Python's ControllerInputs check: 0 if every input is finite, else -1 naming the first that is not. */
int control_check_inputs(const control_inputs *u, char *message, size_t size);

/* Coil current (A) in [i_min, i_max]; 0 on success, -1 with a message when the damper inversion meets a
 * non-finite force (Python raises ValueError there). */
int control_current(const control_model *model, const control_inputs *u, double *current, char *message,
                    size_t size);

/* Parts exposed for the tests: normalised Table 2 level s, correction factor Kc, skyhook demand. */
int control_fuzzy_level(const control_model *model, const control_inputs *u, double *level, char *message,
                        size_t size);
int control_kc(const control_model *model, const control_inputs *u, double *kc, char *message, size_t size);

#endif
