/* fmi3_check_host.c: a fixed FMI 3.0 co-simulation call sequence, linked statically with an FMU's
 * sources (tests/test_fmi3_native.py compiles both with -fsanitize=address,undefined, so every
 * frame of the FMU is checked and LeakSanitizer sees what an instance leaves behind).
 *
 *   fmi3_check_host TOKEN [p:VR:KIND:VALUE]... [i:VR:VALUE]... [o:VR]...
 *
 * p: a parameter set before initialization (KIND r Float64, i Int32, s String); i: an input (set
 * before every step); o: an output (read after every step). Sequence: a wrong token is refused;
 * a run of 60 steps with an FMU state taken, restored and passed through its serialized form;
 * a bad value reference and a NaN input refused (fmi3Error), fmi3Reset, a second run, fmi3Terminate;
 * an instance freed without fmi3Terminate. Exit 0 when every status was the expected one.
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

static void steps(fmi3Instance inst, double *t, int n) {
    for (int s = 0; s < n; s++) {
        set_inputs(inst, 1.0 + 0.01 * s);
        fmi3Boolean event, terminate, early;
        fmi3Float64 last;
        expect("fmi3DoStep", fmi3DoStep(inst, *t, 1e-3, fmi3True, &event, &terminate, &early, &last), fmi3OK);
        *t += 1e-3;
        for (size_t k = 0; k < n_outputs; k++) {
            double v;
            expect("get output", fmi3GetFloat64(inst, &outputs[k].vr, 1, &v, 1), fmi3OK);
            if (!isfinite(v)) {
                fprintf(stderr, "FAIL output %u is not finite\n", (unsigned)outputs[k].vr);
                failures++;
            }
        }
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

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: %s TOKEN [p:VR:KIND:VALUE]... [i:VR:VALUE]... [o:VR]...\n", argv[0]);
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

    if (instantiate("{not-this-token}") != NULL) {
        fprintf(stderr, "FAIL a wrong instantiation token was accepted\n");
        failures++;
    }

    fmi3Instance inst = instantiate(token);
    if (!inst) {
        fprintf(stderr, "FAIL fmi3InstantiateCoSimulation returned NULL\n");
        return 1;
    }
    expect("fmi3SetDebugLogging", fmi3SetDebugLogging(inst, fmi3True, 0, NULL), fmi3OK);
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
