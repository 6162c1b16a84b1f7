/* fmi3_check_host.c: a fixed FMI 3.0 co-simulation or Model Exchange call sequence, linked statically
 * with an FMU's sources (tests/test_fmi3_native.py and tests/test_fmi3_me.py compile both with
 * -fsanitize=address,undefined, so every frame of the FMU is checked and LeakSanitizer sees what an
 * instance leaves behind).
 *
 *   fmi3_check_host [--me] TOKEN [p:VR:KIND:VALUE]... [i:VR:VALUE]... [o:VR]...
 *
 * p: a parameter set before initialization (KIND r Float64, i Int32, s String); i: an input (set
 * before every step); o: an output (read after every step). Sequence: a wrong token is refused;
 * a run of 60 steps with an FMU state taken, restored and passed through its serialized form;
 * a bad value reference and a NaN input refused (fmi3Error), fmi3Reset, a second run, fmi3Terminate;
 * an instance freed without fmi3Terminate.
 *
 * --me (Model Exchange): a wrong token refused; the initial event iteration, then explicit Euler
 * steps of 0.1 ms in continuousTimeMode with each time event the FMU announces (nextEventTime) met
 * exactly and handled in eventMode; an FMU state taken in continuousTimeMode, 50 steps, the state
 * restored and the same 50 steps again (their outputs must be the same bits), and restored once more
 * from its serialized form into a reset instance; illegal calls refused (fmi3EnterContinuousTimeMode
 * in continuousTimeMode, fmi3DoStep and a NaN time, the Model Exchange counts on a co-simulation
 * instance), each followed by fmi3Reset; fmi3Terminate; an instance freed without fmi3Terminate.
 * Exit 0 when every status was the expected one.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3_api.h"

#define MAX_ITEMS 256

typedef struct {
    fmi3ValueReference vr;
    char kind;
    const char *text;
} Item;

static Item params[MAX_ITEMS], inputs[MAX_ITEMS], outputs[MAX_ITEMS];
static size_t n_params, n_inputs, n_outputs;
static int failures;

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message) {
    (void)env;
    fprintf(stderr, "[%d %s] %s\n", (int)status, category ? category : "", message ? message : "");
}

static void expect(const char *what, fmi3Status got, fmi3Status want) {
    if (got != want) {
        fprintf(stderr, "FAIL %s: status %d, expected %d\n", what, (int)got, (int)want);
        failures++;
    }
}

static void set_params(fmi3Instance inst) {
    for (size_t k = 0; k < n_params; k++) {
        const Item *p = &params[k];
        if (p->kind == 'r') {
            double v = strtod(p->text, NULL);
            expect("set Float64 parameter", fmi3SetFloat64(inst, &p->vr, 1, &v, 1), fmi3OK);
        } else if (p->kind == 'i') {
            fmi3Int32 v = (fmi3Int32)strtol(p->text, NULL, 10);
            expect("set Int32 parameter", fmi3SetInt32(inst, &p->vr, 1, &v, 1), fmi3OK);
        } else {
            expect("set String parameter", fmi3SetString(inst, &p->vr, 1, &p->text, 1), fmi3OK);
        }
    }
}

static void set_inputs(fmi3Instance inst, double scale) {
    for (size_t k = 0; k < n_inputs; k++) {
        double v = strtod(inputs[k].text, NULL) * scale;
        expect("set input", fmi3SetFloat64(inst, &inputs[k].vr, 1, &v, 1), fmi3OK);
    }
}

/* Every output finite at t; the values into row (n_outputs of them) unless row is NULL. */
static void read_outputs(fmi3Instance inst, double t, double *row) {
    for (size_t k = 0; k < n_outputs; k++) {
        double v = NAN;
        expect("get output", fmi3GetFloat64(inst, &outputs[k].vr, 1, &v, 1), fmi3OK);
        if (!isfinite(v)) {
            fprintf(stderr, "FAIL output %u is not finite at t = %g\n", (unsigned)outputs[k].vr, t);
            failures++;
        }
        if (row) row[k] = v;
    }
}

static void steps(fmi3Instance inst, double *t, int n) {
    for (int s = 0; s < n; s++) {
        set_inputs(inst, 1.0 + 0.01 * s);
        fmi3Boolean event, terminate, early;
        fmi3Float64 last;
        expect("fmi3DoStep", fmi3DoStep(inst, *t, 1e-3, fmi3True, &event, &terminate, &early, &last), fmi3OK);
        *t += 1e-3;
        read_outputs(inst, *t, NULL);
    }
}

static void initialize(fmi3Instance inst) {
    set_params(inst);
    expect("fmi3EnterInitializationMode", fmi3EnterInitializationMode(inst, fmi3False, 0.0, 0.0, fmi3False, 0.0),
           fmi3OK);
    set_inputs(inst, 1.0);
    expect("fmi3ExitInitializationMode", fmi3ExitInitializationMode(inst), fmi3OK);
}

static fmi3Instance instantiate(const char *token) {
    return fmi3InstantiateCoSimulation("check", token, "", fmi3False, fmi3True, fmi3False, fmi3False, NULL, 0, NULL,
                                       logger, NULL);
}

/* A wrong token refused, then an instance with debug logging on (NULL: the run cannot go on). */
static fmi3Instance first_instance(fmi3Instance (*make)(const char *), const char *token) {
    if (make("{not-this-token}") != NULL) {
        fprintf(stderr, "FAIL a wrong instantiation token was accepted\n");
        failures++;
    }
    fmi3Instance inst = make(token);
    if (!inst) {
        fprintf(stderr, "FAIL the instantiation with the right token returned NULL\n");
        return NULL;
    }
    expect("fmi3SetDebugLogging", fmi3SetDebugLogging(inst, fmi3True, 0, NULL), fmi3OK);
    return inst;
}

/* ------------------------------------------------------------------ Model Exchange */

#define MAX_STATES 64
#define MAX_RECORD (64 * MAX_ITEMS)

static fmi3Instance instantiate_me(const char *token) {
    return fmi3InstantiateModelExchange("check_me", token, "", fmi3False, fmi3True, NULL, logger);
}

/* The event iteration at the current time; the next time event (INFINITY: none). */
static double update_discrete(fmi3Instance inst) {
    fmi3Boolean need = fmi3True, terminate = fmi3False, nominals = fmi3False, values = fmi3False, defined = fmi3False;
    fmi3Float64 next = 0.0;
    for (int k = 0; need && k < 100; k++) {
        expect("fmi3UpdateDiscreteStates",
               fmi3UpdateDiscreteStates(inst, &need, &terminate, &nominals, &values, &defined, &next), fmi3OK);
        if (terminate) {
            fprintf(stderr, "FAIL the FMU asked to terminate at an event\n");
            failures++;
            break;
        }
    }
    return defined ? next : INFINITY;
}

static void initialize_me(fmi3Instance inst, double *next_event) {
    initialize(inst);
    *next_event = update_discrete(inst);
    expect("fmi3EnterContinuousTimeMode", fmi3EnterContinuousTimeMode(inst), fmi3OK);
}

/* n Euler steps of 0.1 ms from *t (a time event is met exactly); the outputs after each into record. */
static void me_steps(fmi3Instance inst, double *t, double *next_event, int n, double *record) {
    size_t nx = 0, nz = 0;
    expect("fmi3GetNumberOfContinuousStates", fmi3GetNumberOfContinuousStates(inst, &nx), fmi3OK);
    expect("fmi3GetNumberOfEventIndicators", fmi3GetNumberOfEventIndicators(inst, &nz), fmi3OK);
    if (nx > MAX_STATES || nz > MAX_STATES) {
        fprintf(stderr, "FAIL %zu states, %zu event indicators: more than this host holds\n", nx, nz);
        failures++;
        return;
    }
    double x[MAX_STATES], dx[MAX_STATES], z[MAX_STATES], nominal[MAX_STATES];
    expect("fmi3GetNominalsOfContinuousStates", fmi3GetNominalsOfContinuousStates(inst, nominal, nx), fmi3OK);
    for (size_t i = 0; i < nx; i++)
        if (!(nominal[i] > 0.0)) {
            fprintf(stderr, "FAIL nominal %zu is %g, not > 0\n", i, nominal[i]);
            failures++;
        }
    for (int s = 0; s < n; s++) {
        double t_new = *t + 1e-4;
        int event = t_new >= *next_event;
        if (event) t_new = *next_event;
        expect("fmi3GetContinuousStates", fmi3GetContinuousStates(inst, x, nx), fmi3OK);
        expect("fmi3GetContinuousStateDerivatives", fmi3GetContinuousStateDerivatives(inst, dx, nx), fmi3OK);
        for (size_t i = 0; i < nx; i++) x[i] += (t_new - *t) * dx[i];
        expect("fmi3SetTime", fmi3SetTime(inst, t_new), fmi3OK);
        expect("fmi3SetContinuousStates", fmi3SetContinuousStates(inst, x, nx), fmi3OK);
        set_inputs(inst, 1.0 + 0.01 * s);
        fmi3Boolean enter = fmi3False, terminate = fmi3False;
        expect("fmi3CompletedIntegratorStep", fmi3CompletedIntegratorStep(inst, fmi3True, &enter, &terminate), fmi3OK);
        expect("fmi3GetEventIndicators", fmi3GetEventIndicators(inst, z, nz), fmi3OK);
        *t = t_new;
        if (event || enter) {
            expect("fmi3EnterEventMode", fmi3EnterEventMode(inst), fmi3OK);
            *next_event = update_discrete(inst);
            expect("fmi3EnterContinuousTimeMode", fmi3EnterContinuousTimeMode(inst), fmi3OK);
        }
        read_outputs(inst, *t, record && ((size_t)s + 1) * n_outputs <= MAX_RECORD ? record + (size_t)s * n_outputs
                                                                                : NULL);
    }
}

/* From an FMU state set at (t, next event): the same 50 steps as those recorded in first, bit for bit. */
static void same_steps_after(fmi3Instance inst, double t, double next, const double *first, const char *what) {
    static double again[MAX_RECORD];
    me_steps(inst, &t, &next, 50, again);
    if (memcmp(first, again, sizeof again) != 0) {
        fprintf(stderr, "FAIL the 50 steps after the %s FMU state differ from the first ones\n", what);
        failures++;
    }
}

static int model_exchange(const char *token) {
    fmi3Instance inst = first_instance(instantiate_me, token);
    if (!inst) return 1;
    double t = 0.0, next = INFINITY;
    initialize_me(inst, &next);
    me_steps(inst, &t, &next, 300, NULL);

    static double first[MAX_RECORD];
    fmi3FMUState state = NULL, copy = NULL;
    expect("fmi3GetFMUState", fmi3GetFMUState(inst, &state), fmi3OK);
    double t_state = t, next_state = next;
    me_steps(inst, &t, &next, 50, first);
    expect("fmi3SetFMUState", fmi3SetFMUState(inst, state), fmi3OK);
    same_steps_after(inst, t_state, next_state, first, "restored");
    size_t size = 0;
    expect("fmi3SerializedFMUStateSize", fmi3SerializedFMUStateSize(inst, state, &size), fmi3OK);
    fmi3Byte *bytes = malloc(size ? size : 1);
    expect("fmi3SerializeFMUState", fmi3SerializeFMUState(inst, state, bytes, size), fmi3OK);
    expect("fmi3DeserializeFMUState", fmi3DeserializeFMUState(inst, bytes, size, &copy), fmi3OK);
    expect("fmi3Reset", fmi3Reset(inst), fmi3OK);
    initialize_me(inst, &next);
    expect("fmi3SetFMUState (deserialized)", fmi3SetFMUState(inst, copy), fmi3OK);
    same_steps_after(inst, t_state, next_state, first, "deserialized");
    free(bytes);
    expect("fmi3FreeFMUState", fmi3FreeFMUState(inst, &state), fmi3OK);
    expect("fmi3FreeFMUState (copy)", fmi3FreeFMUState(inst, &copy), fmi3OK);

    expect("fmi3EnterContinuousTimeMode (in continuousTimeMode)", fmi3EnterContinuousTimeMode(inst), fmi3Error);
    expect("fmi3Reset after the illegal call", fmi3Reset(inst), fmi3OK);
    t = 0.0;
    initialize_me(inst, &next);
    fmi3Boolean event, terminate, early;
    fmi3Float64 last;
    expect("fmi3DoStep (Model Exchange)", fmi3DoStep(inst, 0.0, 1e-3, fmi3True, &event, &terminate, &early, &last),
           fmi3Error);
    expect("fmi3Reset after fmi3DoStep", fmi3Reset(inst), fmi3OK);
    initialize_me(inst, &next);
    expect("fmi3SetTime (NaN)", fmi3SetTime(inst, NAN), fmi3Error);
    expect("fmi3Reset after the NaN time", fmi3Reset(inst), fmi3OK);
    initialize_me(inst, &next);
    me_steps(inst, &t, &next, 20, NULL);
    expect("fmi3Terminate", fmi3Terminate(inst), fmi3OK);
    fmi3FreeInstance(inst);

    fmi3Instance cs = instantiate(token);
    size_t n = 0;
    if (cs) {
        expect("fmi3GetNumberOfContinuousStates (co-simulation)", fmi3GetNumberOfContinuousStates(cs, &n), fmi3Error);
        fmi3FreeInstance(cs);
    }
    inst = instantiate_me(token);
    if (inst) {
        t = 0.0;
        initialize_me(inst, &next);
        me_steps(inst, &t, &next, 3, NULL);
        fmi3FreeInstance(inst);   /* without fmi3Terminate */
    }
    if (failures) fprintf(stderr, "%d unexpected status(es)\n", failures);
    return failures ? 1 : 0;
}

int main(int argc, char **argv) {
    int me = argc > 1 && strcmp(argv[1], "--me") == 0;
    if (me) argv++, argc--;
    if (argc < 2) {
        fprintf(stderr, "usage: %s [--me] TOKEN [p:VR:KIND:VALUE]... [i:VR:VALUE]... [o:VR]...\n", argv[0]);
        return 2;
    }
    const char *token = argv[1];
    for (int a = 2; a < argc; a++) {
        char *arg = argv[a], *end;
        Item item = {(fmi3ValueReference)strtoul(arg + 2, &end, 10), 'r', ""};
        if (arg[0] == 'p' && n_params < MAX_ITEMS) {
            item.kind = end[1];
            item.text = end + 3;
            params[n_params++] = item;
        } else if (arg[0] == 'i' && n_inputs < MAX_ITEMS) {
            item.text = end + 1;
            inputs[n_inputs++] = item;
        } else if (arg[0] == 'o' && n_outputs < MAX_ITEMS) {
            outputs[n_outputs++] = item;
        }
    }
    if (me) return model_exchange(token);

    fmi3Instance inst = first_instance(instantiate, token);
    if (!inst) return 1;
    initialize(inst);
    double t = 0.0;
    steps(inst, &t, 30);
    fmi3FMUState state = NULL, copy = NULL;
    expect("fmi3GetFMUState", fmi3GetFMUState(inst, &state), fmi3OK);
    double t_state = t;
    steps(inst, &t, 10);
    expect("fmi3SetFMUState", fmi3SetFMUState(inst, state), fmi3OK);
    t = t_state;
    size_t size = 0;
    expect("fmi3SerializedFMUStateSize", fmi3SerializedFMUStateSize(inst, state, &size), fmi3OK);
    fmi3Byte *bytes = malloc(size ? size : 1);
    expect("fmi3SerializeFMUState", fmi3SerializeFMUState(inst, state, bytes, size), fmi3OK);
    expect("fmi3DeserializeFMUState", fmi3DeserializeFMUState(inst, bytes, size, &copy), fmi3OK);
    expect("fmi3DeserializeFMUState (truncated)", fmi3DeserializeFMUState(inst, bytes, size / 2, &copy), fmi3Error);
    expect("fmi3Reset after the refusal", fmi3Reset(inst), fmi3OK);
    initialize(inst);
    expect("fmi3SetFMUState (deserialized)", fmi3SetFMUState(inst, copy), fmi3OK);
    free(bytes);
    expect("fmi3FreeFMUState", fmi3FreeFMUState(inst, &state), fmi3OK);
    expect("fmi3FreeFMUState (copy)", fmi3FreeFMUState(inst, &copy), fmi3OK);
    steps(inst, &t, 20);

    fmi3ValueReference bad = 99999;
    double value;
    expect("fmi3GetFloat64 (bad value reference)", fmi3GetFloat64(inst, &bad, 1, &value, 1), fmi3Error);
    expect("fmi3Reset", fmi3Reset(inst), fmi3OK);
    initialize(inst);
    t = 0.0;
    if (n_inputs) {
        double nan = NAN;
        expect("set NaN input", fmi3SetFloat64(inst, &inputs[0].vr, 1, &nan, 1), fmi3OK);
        fmi3Boolean event, terminate, early;
        fmi3Float64 last;
        expect("fmi3DoStep (NaN input)", fmi3DoStep(inst, t, 1e-3, fmi3True, &event, &terminate, &early, &last),
               fmi3Error);
        expect("fmi3Reset after NaN", fmi3Reset(inst), fmi3OK);
        initialize(inst);
    }
    steps(inst, &t, 10);
    expect("fmi3Terminate", fmi3Terminate(inst), fmi3OK);
    fmi3FreeInstance(inst);

    inst = instantiate(token);
    if (inst) {
        initialize(inst);
        steps(inst, &t, 3);
        fmi3FreeInstance(inst);   /* without fmi3Terminate */
    }
    if (failures) fprintf(stderr, "%d unexpected status(es)\n", failures);
    return failures ? 1 : 0;
}
