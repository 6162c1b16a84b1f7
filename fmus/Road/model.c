/* Road model: the road profiles of native/physics/road.h behind the generated ROAD variables (the C twin
 * of fmus/Road/slave.py; contract: native/fmi2/model.h).
 *
 * State: the time t the outputs are for (the Python slave's self.t) and the road itself: an ISO 8608
 * filtered-noise road generates its grid lazily, so the grid and the generator after its last point
 * are state; a restored state continues bit for bit. (The other profiles' tables are serialized too:
 * simpler than telling them apart, and small.)
 *
 * Distances a step reaches are evaluated in model_step, so a grid that would pass ROAD_MAX_POINTS, or
 * a distance that overflows, refuses the step (the layer names the time; the message names the
 * distance) and keeps the state; model_outputs then only reads what exists.
 *
 * Model Exchange: a function of time without continuous states. fmi2SetTime evaluates the road there
 * (as model_step does at the step's end, on the same nanosecond clock), refusing as a step does;
 * time events at the profile's corners (mrc_road_next_corner: the ISO 8608 grid nodes, the CSV
 * points, the bump's two ends), so a host integrating what the road drives restarts there.
 */
#include "model.h"

#include <math.h>
#include <string.h>

#include "road.h"

/* the bounds of support.h are those of mrcosim.physics.limits (generated into model_vars.h) */
typedef char road_max_points_is_limits_py[(ROAD_MAX_POINTS == MC_LIMIT_ROAD_MAX_POINTS) ? 1 : -1];
typedef char csv_max_bytes_is_limits_py[(CSV_MAX_BYTES == MC_LIMIT_CSV_MAX_BYTES) ? 1 : -1];
typedef char csv_max_line_is_limits_py[(CSV_MAX_LINE == MC_LIMIT_CSV_MAX_LINE) ? 1 : -1];
/* road.c refuses sines.count above ROAD_MAX_POINTS: the bound the spec declares for it */
typedef char sines_count_max_is_the_specs[(ROAD_MAX_POINTS == MC_MAX_sines_count) ? 1 : -1];

typedef struct {
    MrcRoad road;
    double t;   /* s: time of the outputs */
    /* height and velocity at t as the step computed them (a sum of sinusoids costs 2*sines.count
     * libm calls); a pure function of t, so dropping it on a state restore changes no bit */
    int cached;
    double height, velocity;
} road_model;

static void *road_allocate(void *context, size_t count, size_t size) {
    return mc_alloc((const mc_instance *)context, count, size);
}

static void road_release(void *context, void *pointer) {
    mc_free((const mc_instance *)context, pointer);
}

static MrcAllocator allocator_of(mc_instance *inst) {
    MrcAllocator a;
    a.allocate = road_allocate;
    a.release = road_release;
    a.context = inst;
    return a;
}

/* Evaluates height and velocity at t, generating the grid up to there. */
static int evaluate(road_model *m, double t, double *height, double *velocity, char *error, size_t size) {
    if (mrc_road_height_at(&m->road, t, height, error, size) != 0) return -1;
    return mrc_road_velocity_at(&m->road, t, velocity, error, size);
}

int model_setup(mc_instance *inst) {
    char error[MRC_MESSAGE_SIZE];
    MrcRoadParameters p;
    MrcAllocator a = allocator_of(inst);
    double height, velocity;
    road_model *m = mc_alloc(inst, 1, sizeof *m);
    if (!m) return mc_fail(inst, "out of memory");
    p.profile = mc_choice(inst, VR_profile);
    p.roughness_class = mc_choice(inst, VR_roughness_class);
    p.speed = mc_real(inst, VR_speed);
    p.start_distance = mc_real(inst, VR_start_distance);
    p.seed = (int64_t)mc_integer(inst, VR_seed);
    p.iso_spatial_step = mc_real(inst, VR_iso_spatial_step);
    p.iso_cutoff = mc_real(inst, VR_iso_cutoff);
    p.sines_count = (int64_t)mc_integer(inst, VR_sines_count);
    p.sines_n_min = mc_real(inst, VR_sines_n_min);
    p.sines_n_max = mc_real(inst, VR_sines_n_max);
    p.bump_height = mc_real(inst, VR_bump_height);
    p.bump_length = mc_real(inst, VR_bump_length);
    p.bump_position = mc_real(inst, VR_bump_position);
    p.sine_amplitude = mc_real(inst, VR_sine_amplitude);
    p.sine_wavelength = mc_real(inst, VR_sine_wavelength);
    p.csv_file = mc_string(inst, VR_csv_file);
    if (mrc_road_init(&m->road, &p, &a, error, sizeof error) != 0) {
        mc_free(inst, m);
        return mc_fail(inst, "%s", error);
    }
    inst->model = m;
    m->t = mrc_road_host_time(mc_time(inst));   /* the host's time on the Road's nanosecond clock (road.h) */
    /* the Python slave computes the first outputs inside its setup's error handling: same refusal */
    if (evaluate(m, m->t, &height, &velocity, error, sizeof error) != 0) return mc_fail(inst, "%s", error);
    m->cached = 1;
    m->height = height;
    m->velocity = velocity;
    return MC_OK;
}

int model_outputs(mc_instance *inst) {
    road_model *m = inst->model;
    char error[MRC_MESSAGE_SIZE];
    if (!m->cached) {
        if (evaluate(m, m->t, &m->height, &m->velocity, error, sizeof error) != 0) return mc_fail(inst, "%s", error);
        m->cached = 1;
    }
    mc_set_real(inst, VR_road_height, m->height);
    mc_set_real(inst, VR_road_velocity, m->velocity);
    mc_set_real(inst, VR_distance, mrc_road_distance(&m->road, m->t));
    return MC_OK;
}

int model_step(mc_instance *inst, double t, double h) {
    road_model *m = inst->model;
    char error[MRC_MESSAGE_SIZE];
    double height, velocity, t_next = mrc_road_host_time(t + h);
    if (evaluate(m, t_next, &height, &velocity, error, sizeof error) != 0) return mc_fail(inst, "%s", error);
    m->t = t_next;
    m->cached = 1;
    m->height = height;
    m->velocity = velocity;
    return MC_OK;
}

void model_free(mc_instance *inst) {
    road_model *m = inst->model;
    if (!m) return;
    mrc_road_free(&m->road);
    mc_free(inst, m);
    inst->model = NULL;
}

size_t model_state_size(const mc_instance *inst) {
    const road_model *m = inst->model;
    return sizeof m->t + mrc_road_serialized_size(&m->road);
}

void model_state_save(const mc_instance *inst, void *buffer) {
    const road_model *m = inst->model;
    unsigned char *bytes = buffer;
    memcpy(bytes, &m->t, sizeof m->t);
    mrc_road_serialize(&m->road, bytes + sizeof m->t, mrc_road_serialized_size(&m->road));
}

int model_state_load(mc_instance *inst, const void *buffer, size_t size) {
    road_model *m = inst->model;
    const unsigned char *bytes = buffer;
    char error[MRC_MESSAGE_SIZE];
    MrcAllocator a = allocator_of(inst);
    MrcRoad restored;
    double t;
    if (size < sizeof t) return mc_fail(inst, "FMU state of %zu bytes is too short for a Road state", size);
    memcpy(&t, bytes, sizeof t);
    if (mrc_road_deserialize(&restored, bytes + sizeof t, size - sizeof t, &a, error, sizeof error) != 0)
        return mc_fail(inst, "%s", error);
    if (restored.profile != m->road.profile) {
        mrc_road_free(&restored);
        return mc_fail(inst, "road state: saved for another profile");
    }
    mrc_road_free(&m->road);
    memcpy(&m->road, &restored, sizeof restored);
    m->t = t;
    m->cached = 0;
    return MC_OK;
}

int model_set_time(mc_instance *inst) {
    road_model *m = inst->model;
    char error[MRC_MESSAGE_SIZE];
    double height, velocity, t = mrc_road_host_time(mc_time(inst));
    if (evaluate(m, t, &height, &velocity, error, sizeof error) != 0) return mc_fail(inst, "%s", error);
    m->t = t;
    m->cached = 1;
    m->height = height;
    m->velocity = velocity;
    return MC_OK;
}

int model_event_update(mc_instance *inst, int *again) {
    *again = 0;
    (void)inst;   /* the profile is a function of time */
    return MC_OK;
}

/* The corner's time, more than the Road's clock resolution (1 ns, road.h) after the current time: a
 * corner nearer than that (one whose time rounds to now) is passed, as the road cannot tell it from
 * now. */
int model_next_time_event(const mc_instance *inst, double *t_next) {
    const road_model *m = inst->model;
    double now = mc_time(inst), s = mrc_road_distance(&m->road, now), corner;
    int k;
    if (!(m->road.speed > 0.0)) return 0;   /* standing still: the road under the tyre never changes */
    for (k = 0; k < 8 && mrc_road_next_corner(&m->road, s, &corner); k++) {
        double t = (corner - m->road.start_distance) / m->road.speed;
        if (t - now > 1e-9) {
            *t_next = t;
            return 1;
        }
        s = corner;
    }
    return 0;
}
