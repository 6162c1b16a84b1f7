/* engine.c: the master's call plan (mrcosim.master.cosim.Schedule) executed in C against the FMUs'
 * own fmi2GetReal/fmi2SetReal/fmi2DoStep function pointers, with the recorder and the plausibility
 * checks in the same loop (mrcosim.master.cengine builds the flat plan and reads the outcome).
 *
 * Every value is computed as the Python master computes it (CoSimulation._execute, Recorder.observe,
 * PlausibleRecorder.observe), operation for operation, so the results are the same bits: a setReal
 * input is source * factor + offset (two rounded operations: built with -ffp-contract=off), and the
 * time points and step sizes are those of mrcosim.master.clock.Clock, operation for operation: t_k is
 * t0 + k*h ("product"), a running sum t_k+1 = t_k + h ("sum": cut to the stop time; "sum-h"), or
 * (t0_ns + k*h_ns)/1e9 ("nanoseconds", libcosim's clock); a doStep gets m*h ("product", "sum-h") or
 * t_k+m - t_k. MrcState.time carries t_k from one call to the next: a running sum has no closed form.
 *
 * mrc_engine_run runs n macro steps (propagate, observe, step) and returns: Python checks Ctrl-C and
 * reports progress between two calls, so no Python runs per step and a stop request is honoured
 * within one call (the caller sizes n to a few milliseconds). No state outside the two structs: any
 * number of runs may go on in one process.
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>

#if defined(_WIN32)
#define MRC_ENGINE_EXPORT __declspec(dllexport)
#else
#define MRC_ENGINE_EXPORT __attribute__((visibility("default")))
#endif

/* the FMI 2.0 prototypes (fmi2FunctionTypes.h), with fmi2Status/fmi2Boolean as int */
typedef int (*GetRealFn)(void *, const unsigned int *, size_t, double *);
typedef int (*SetRealFn)(void *, const unsigned int *, size_t, const double *);
typedef int (*DoStepFn)(void *, double, double, int);

enum { OP_GET = 0, OP_SET = 1, OP_STEP = 2 };
/* MrcPlan.clock: the index in mrcosim.master.clock.CLOCKS */
enum { CLOCK_PRODUCT = 0, CLOCK_SUM = 1, CLOCK_SUM_H = 2, CLOCK_NANOSECONDS = 3 };

/* outcome codes (MrcState.outcome) */
enum { MRC_OK = 0, MRC_FMI_STATUS = 1, MRC_NON_FINITE = 2, MRC_DIVERGED = 3, MRC_FULL = 4 };
/* where an FMI call failed (MrcState.where) */
enum { AT_PLAN = 0, AT_RECORD = 1, AT_CHECK = 2 };

typedef struct {
    /* FMUs */
    int32_t n_fmus;
    void *const *instance;
    const GetRealFn *get_real;
    const SetRealFn *set_real;
    const DoStepFn *do_step;
    const int64_t *log_count;       /* messages each FMU logged so far (kept by the Python logger) */
    /* the plan: ops of phase p, segment s (0 propagate, 1 step, 2 after) are seg[3p+s] .. seg[3p+s+1]-1 */
    int32_t n_phases;
    const int32_t *seg;
    const int32_t *op_kind, *op_fmu, *op_n, *op_vr, *op_val;
    const double *op_dt;            /* doStep: m*h (used by the clocks whose step is that) */
    const uint32_t *vr;             /* value references of every op, at op_vr */
    double *slot;                   /* getReal values, at op_val */
    double *put;                    /* setReal values, at op_val */
    const int32_t *fill_src;        /* per setReal value: the slot it is taken from */
    const int32_t *fill_tr;         /* 1: linear transformation */
    const double *fill_factor, *fill_offset;
    /* time */
    int32_t clock;                  /* CLOCK_* */
    double t0, h;
    double stop;                    /* "sum" ends here if the sum passes it; +inf for the other clocks */
    int64_t t0_ns, h_ns;
    /* observers: recorder reads, then the checks' own reads (getReal ops into sample, at obs_val) */
    int64_t every;
    int32_t n_obs, n_recorded;      /* ops 0..n_rec_ops-1 are the recorder's; sample[0..n_recorded-1] recorded */
    int32_t n_rec_ops;
    const int32_t *obs_fmu, *obs_n, *obs_vr, *obs_val;
    const int32_t *obs_every;       /* recorder op i reads when steps_done % obs_every[i] == 0: a slow FMU at its
                                       communication points only, so samples between hold its values there */
    const uint32_t *obs_vrs;
    double *sample;
    /* bounds: |sample[bound_at]| <= bound_limit, checked after observer op bound_after (-1: after recording) */
    int32_t n_bounds;
    const int32_t *bound_at, *bound_after;
    const double *bound_limit;
    int32_t check;
    /* the recording (preallocated by the caller: capacity rows) */
    int64_t capacity;
    double *rec_time;
    double *rec_data;
} MrcPlan;

typedef struct {
    int64_t steps_done;
    int64_t propagated_at;
    int64_t count;        /* samples recorded */
    int32_t outcome;      /* MRC_* */
    int32_t where;        /* AT_*: the plan, the recorder's reads, the checks' reads */
    int32_t index;        /* failing op (plan or observer), bound index, or setReal value index */
    int32_t status;       /* FMI status of a failed call */
    int64_t mark;         /* log_count of the failing FMU before the call */
    double value;         /* non-finite input value, or the value beyond its bound */
    double time;          /* t at steps_done (set by the caller before the first call) */
} MrcState;

static double sum_next(const MrcPlan *p, double t) {
    t = t + p->h;
    return t > p->stop ? p->stop : t;
}

/* t_k+j, k = steps_done (Clock.at) */
static double clock_ahead(const MrcPlan *p, const MrcState *s, int64_t j) {
    const int64_t k = s->steps_done + j;
    double t;
    int64_t i;
    switch (p->clock) {
    case CLOCK_NANOSECONDS:
        return (double)(p->t0_ns + k * p->h_ns) / 1e9;
    case CLOCK_SUM:
    case CLOCK_SUM_H:
        t = s->time;
        for (i = 0; i < j; i++)
            t = sum_next(p, t);
        return t;
    default:
        return p->t0 + (double)k * p->h;
    }
}

/* record why the loop stops; returns 1 (the callers return it at once) */
static int fail(MrcState *s, int32_t outcome, int32_t where, int32_t index, int32_t status, int64_t mark,
                double value) {
    s->outcome = outcome;
    s->where = where;
    s->index = index;
    s->status = status;
    s->mark = mark;
    s->value = value;
    return 1;
}

static int execute(const MrcPlan *p, MrcState *s, int32_t first, int32_t last) {
    const double t = s->time;
    int32_t i;
    for (i = first; i < last; i++) {
        const int32_t f = p->op_fmu[i], n = p->op_n[i], v = p->op_val[i];
        const int64_t mark = p->log_count[f];
        int status;
        if (p->op_kind[i] == OP_GET) {
            status = p->get_real[f](p->instance[f], p->vr + p->op_vr[i], (size_t)n, p->slot + v);
        } else if (p->op_kind[i] == OP_SET) {
            int32_t j;
            for (j = 0; j < n; j++) {
                const int32_t k = v + j;
                double value = p->slot[p->fill_src[k]];
                if (p->fill_tr[k])
                    value = value * p->fill_factor[k] + p->fill_offset[k];
                if (!isfinite(value))   /* status: the index of the value in the setReal */
                    return fail(s, MRC_NON_FINITE, AT_PLAN, i, j, mark, value);
                p->put[k] = value;
            }
            status = p->set_real[f](p->instance[f], p->vr + p->op_vr[i], (size_t)n, p->put + v);
        } else {
            const double dt = (p->clock == CLOCK_PRODUCT || p->clock == CLOCK_SUM_H) ? p->op_dt[i]
                                                                                    : clock_ahead(p, s, n) - t;
            status = p->do_step[f](p->instance[f], t, dt, 1);
        }
        if (status > 1)
            return fail(s, MRC_FMI_STATUS, AT_PLAN, i, status, mark, 0.0);
    }
    return 0;
}

static int observe_op(const MrcPlan *p, MrcState *s, int32_t i, int32_t where) {
    const int32_t f = p->obs_fmu[i];
    const int64_t mark = p->log_count[f];
    const int status = p->get_real[f](p->instance[f], p->obs_vrs + p->obs_vr[i], (size_t)p->obs_n[i],
                                      p->sample + p->obs_val[i]);
    return status > 1 ? fail(s, MRC_FMI_STATUS, where, i, status, mark, 0.0) : 0;
}

static int check_bounds(const MrcPlan *p, MrcState *s, int32_t after) {
    int32_t b;
    for (b = 0; b < p->n_bounds; b++) {
        if (p->bound_after[b] != after)
            continue;
        if (!(fabs(p->sample[p->bound_at[b]]) <= p->bound_limit[b]))   /* NaN fails too */
            return fail(s, MRC_DIVERGED, AT_CHECK, b, 0, 0, p->sample[p->bound_at[b]]);
    }
    return 0;
}

static int observe(const MrcPlan *p, MrcState *s) {
    int32_t i, j;
    double *row;
    if (s->steps_done % p->every) {
        for (i = 0; i < p->n_rec_ops; i++)
            if (p->obs_every[i] > 1 && s->steps_done % p->obs_every[i] == 0 && observe_op(p, s, i, AT_RECORD))
                return 1;
        return 0;
    }
    for (i = 0; i < p->n_rec_ops; i++)
        if (s->steps_done % p->obs_every[i] == 0 && observe_op(p, s, i, AT_RECORD))
            return 1;
    if (s->count >= p->capacity)   /* the caller allocates room for every sample of its steps */
        return fail(s, MRC_FULL, AT_RECORD, 0, 0, 0, 0.0);
    p->rec_time[s->count] = s->time;
    row = p->rec_data + s->count * (int64_t)p->n_recorded;
    for (j = 0; j < p->n_recorded; j++)
        row[j] = p->sample[j];
    s->count++;
    if (!p->check)
        return 0;
    if (check_bounds(p, s, -1))
        return 1;
    for (i = p->n_rec_ops; i < p->n_obs; i++)
        if (observe_op(p, s, i, AT_CHECK) || check_bounds(p, s, i))
            return 1;
    return 0;
}

static int propagate(const MrcPlan *p, MrcState *s) {
    const int32_t *seg = p->seg + 3 * (s->steps_done % p->n_phases);
    if (s->propagated_at == s->steps_done)
        return 0;
    s->propagated_at = s->steps_done;
    return execute(p, s, seg[0], seg[1]);
}

static int step(const MrcPlan *p, MrcState *s) {
    const int32_t *seg = p->seg + 3 * (s->steps_done % p->n_phases);
    if (execute(p, s, seg[1], seg[2]))
        return 1;
    s->time = clock_ahead(p, s, 1);
    s->steps_done++;
    return execute(p, s, seg[2], seg[3]);
}

/* n macro steps (propagate, observe, step); final != 0: then the propagate and observe at the end time.
 * Returns MrcState.outcome (0: done). */
MRC_ENGINE_EXPORT int mrc_engine_run(const MrcPlan *p, MrcState *s, int64_t n, int32_t final) {
    int64_t k;
    s->outcome = MRC_OK;
    for (k = 0; k < n; k++)
        if (propagate(p, s) || observe(p, s) || step(p, s))
            return s->outcome;
    if (final && (propagate(p, s) || observe(p, s)))
        return s->outcome;
    return MRC_OK;
}

/* the layout version of MrcPlan/MrcState, checked by the loader against its ctypes mirror */
MRC_ENGINE_EXPORT int mrc_engine_abi(void) { return (int)(1000 * sizeof(MrcPlan) + sizeof(MrcState)); }
