/* fmu_script_host.c: an FMI 2.0 co-simulation host that runs a call sequence given on its command line.
 *
 * Used where the sequence matters more than the results: the sanitizer tests (every FMU and variant
 * through a normal run and the bad-input sequences, tests/test_native_sanitize.py) and the win64 DLLs
 * under wine (make wine-test). Three ways to reach the FMU's functions:
 *
 *   -DFMU_HOST_STATIC  linked into one executable with the FMU's sources (what AddressSanitizer and
 *                      LeakSanitizer handle best: no dlopen, every frame symbolized);
 *   Windows            LoadLibraryA / GetProcAddress on the DLL (cross-compiled with zig for wine);
 *   otherwise          dlopen / dlsym.
 *
 * usage: fmu_script_host [--library BINARY] GUID RESOURCE_URI COMMAND...
 *
 * Commands run in order; a trailing '!' means the call must be refused (status fmi2Error or worse, or
 * NULL from fmi2Instantiate), a trailing '?' that either outcome is fine (fuzzing: only a crash or
 * a sanitizer report fails); without either the call must succeed (fmi2OK or fmi2Warning).
 *
 *   inst | inst=GUID        fmi2Instantiate ("host", logging on) with the GUID argument or another one
 *   log=0|1                 fmi2SetDebugLogging for all categories
 *   setup=T0 | setup=T0,TE  fmi2SetupExperiment (no tolerance; stop time TE if given)
 *   enter exit term reset free
 *   r:VR=X i:VR=N b:VR=0|1 s:VR=TEXT   set one Real/Integer/Boolean/String (X may be nan, inf)
 *   o:VR                    add a Real output to the printed row
 *   steps=N,H               N calls of fmi2DoStep(t, H, fmi2True); a row "t,out1,..." after each
 *                           (with '!': the first step must be refused, then the command ends)
 *   row                     print a row now
 *   gr:VR gi:VR gb:VR gs:VR get one value, printed as "g<VR>=<value>"
 *   sget sset sfree         fmi2GetFMUstate (into the one held state, reused) / Set / Free
 *   ser deser               serialize the held state into a buffer (size query, then serialize) /
 *                           deserialize the buffer into the held state (freed first)
 *   trunc=N flip=OFFSET     damage the buffer for deser: drop its last N bytes / invert one byte
 *   save=PATH load=PATH     write the buffer to a file / replace it by a file's bytes (crafted states)
 *
 * Model Exchange (the FMU's ME functions; a binary without them refuses these commands as usage):
 *   instme                  fmi2Instantiate as fmi2ModelExchange ("host", logging on)
 *   event cont              fmi2EnterEventMode / fmi2EnterContinuousTimeMode
 *   newds                   fmi2NewDiscreteStates, repeated while newDiscreteStatesNeeded (keeps
 *                           nextEventTime for euler=)
 *   time=T                  fmi2SetTime
 *   nx=N                    the number of continuous states the next commands pass
 *   euler=N,H               N explicit Euler steps of H (shortened to a time event, which is then
 *                           handled: event, newds, cont), each with fmi2CompletedIntegratorStep and
 *                           a row after it (with '!': the first refused call ends the command)
 *   ders states nominals    fmi2GetDerivatives / fmi2GetContinuousStates /
 *                           fmi2GetNominalsOfContinuousStates, printed "d=v1,v2,..."
 *   inds                    fmi2GetEventIndicators for 0 indicators
 *
 * The host tracks the communication point: setup sets it, each accepted step advances it, sset and
 * deser restore the value saved with the state (Model Exchange: with the next time event known then). Rows use %.17g: bit-exact comparisons are possible.
 * Log messages go to stderr as "[instance|status|category] message".
 * At the end it reports on stderr how many blocks the FMU still holds from allocateMemory.
 * Exit code: 0 ok, 2 usage, 3 load error, 4 a call's status was not the expected one, 5 memory
 * from allocateMemory not freed after every instance was freed.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#if !defined(FMU_HOST_STATIC)
#if defined(_WIN32)
#include <windows.h>
#else
#include <dlfcn.h>
#endif
#endif

typedef struct {
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetDebugLoggingTYPE *set_debug_logging;
    fmi2SetupExperimentTYPE *setup_experiment;
    fmi2EnterInitializationModeTYPE *enter_initialization;
    fmi2ExitInitializationModeTYPE *exit_initialization;
    fmi2TerminateTYPE *terminate;
    fmi2ResetTYPE *reset;
    fmi2SetRealTYPE *set_real;
    fmi2SetIntegerTYPE *set_integer;
    fmi2SetBooleanTYPE *set_boolean;
    fmi2SetStringTYPE *set_string;
    fmi2GetRealTYPE *get_real;
    fmi2GetIntegerTYPE *get_integer;
    fmi2GetBooleanTYPE *get_boolean;
    fmi2GetStringTYPE *get_string;
    fmi2DoStepTYPE *do_step;
    fmi2GetFMUstateTYPE *get_state;
    fmi2SetFMUstateTYPE *set_state;
    fmi2FreeFMUstateTYPE *free_state;
    fmi2SerializedFMUstateSizeTYPE *serialized_size;
    fmi2SerializeFMUstateTYPE *serialize;
    fmi2DeSerializeFMUstateTYPE *deserialize;
    /* Model Exchange: NULL when the binary has none */
    fmi2EnterEventModeTYPE *enter_event_mode;
    fmi2NewDiscreteStatesTYPE *new_discrete_states;
    fmi2EnterContinuousTimeModeTYPE *enter_continuous_time_mode;
    fmi2CompletedIntegratorStepTYPE *completed_integrator_step;
    fmi2SetTimeTYPE *set_time;
    fmi2SetContinuousStatesTYPE *set_continuous_states;
    fmi2GetDerivativesTYPE *get_derivatives;
    fmi2GetEventIndicatorsTYPE *get_event_indicators;
    fmi2GetContinuousStatesTYPE *get_continuous_states;
    fmi2GetNominalsOfContinuousStatesTYPE *get_nominals;
} Api;

#if defined(FMU_HOST_STATIC)
static int load_api(const char *library, Api *api) {
    (void)library;
    api->instantiate = fmi2Instantiate;
    api->free_instance = fmi2FreeInstance;
    api->set_debug_logging = fmi2SetDebugLogging;
    api->setup_experiment = fmi2SetupExperiment;
    api->enter_initialization = fmi2EnterInitializationMode;
    api->exit_initialization = fmi2ExitInitializationMode;
    api->terminate = fmi2Terminate;
    api->reset = fmi2Reset;
    api->set_real = fmi2SetReal;
    api->set_integer = fmi2SetInteger;
    api->set_boolean = fmi2SetBoolean;
    api->set_string = fmi2SetString;
    api->get_real = fmi2GetReal;
    api->get_integer = fmi2GetInteger;
    api->get_boolean = fmi2GetBoolean;
    api->get_string = fmi2GetString;
    api->do_step = fmi2DoStep;
    api->get_state = fmi2GetFMUstate;
    api->set_state = fmi2SetFMUstate;
    api->free_state = fmi2FreeFMUstate;
    api->serialized_size = fmi2SerializedFMUstateSize;
    api->serialize = fmi2SerializeFMUstate;
    api->deserialize = fmi2DeSerializeFMUstate;
    api->enter_event_mode = fmi2EnterEventMode;
    api->new_discrete_states = fmi2NewDiscreteStates;
    api->enter_continuous_time_mode = fmi2EnterContinuousTimeMode;
    api->completed_integrator_step = fmi2CompletedIntegratorStep;
    api->set_time = fmi2SetTime;
    api->set_continuous_states = fmi2SetContinuousStates;
    api->get_derivatives = fmi2GetDerivatives;
    api->get_event_indicators = fmi2GetEventIndicators;
    api->get_continuous_states = fmi2GetContinuousStates;
    api->get_nominals = fmi2GetNominalsOfContinuousStates;
    return 0;
}
#else
typedef void (*any_function)(void);

static any_function find(void *library, const char *name) {
#if defined(_WIN32)
    /* FARPROC -> void (*)(void) -> the real type: the generic function pointer keeps -Wcast-function-type quiet */
    return (any_function)GetProcAddress((HMODULE)library, name);
#else
    any_function f;
    void *symbol = dlsym(library, name);
    memcpy(&f, &symbol, sizeof f);   /* POSIX: a data pointer from dlsym holds a function pointer */
    return f;
#endif
}

#define LOAD_OPTIONAL(field, name) (api->field = (name##TYPE *)find(library, #name))

#define LOAD(field, name)                                                                  \
    do {                                                                                   \
        any_function f_ = find(library, #name);                                            \
        if (!f_) { fprintf(stderr, "missing symbol %s\n", #name); return 1; }              \
        api->field = (name##TYPE *)f_;                                                     \
    } while (0)

static int load_api(const char *path, Api *api) {
#if defined(_WIN32)
    void *library = (void *)LoadLibraryA(path);
    if (!library) { fprintf(stderr, "LoadLibrary(%s) failed: error %lu\n", path, (unsigned long)GetLastError()); return 1; }
#else
    void *library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!library) { fprintf(stderr, "dlopen failed: %s\n", dlerror()); return 1; }
#endif
    LOAD(instantiate, fmi2Instantiate);
    LOAD(free_instance, fmi2FreeInstance);
    LOAD(set_debug_logging, fmi2SetDebugLogging);
    LOAD(setup_experiment, fmi2SetupExperiment);
    LOAD(enter_initialization, fmi2EnterInitializationMode);
    LOAD(exit_initialization, fmi2ExitInitializationMode);
    LOAD(terminate, fmi2Terminate);
    LOAD(reset, fmi2Reset);
    LOAD(set_real, fmi2SetReal);
    LOAD(set_integer, fmi2SetInteger);
    LOAD(set_boolean, fmi2SetBoolean);
    LOAD(set_string, fmi2SetString);
    LOAD(get_real, fmi2GetReal);
    LOAD(get_integer, fmi2GetInteger);
    LOAD(get_boolean, fmi2GetBoolean);
    LOAD(get_string, fmi2GetString);
    LOAD(do_step, fmi2DoStep);
    LOAD(get_state, fmi2GetFMUstate);
    LOAD(set_state, fmi2SetFMUstate);
    LOAD(free_state, fmi2FreeFMUstate);
    LOAD(serialized_size, fmi2SerializedFMUstateSize);
    LOAD(serialize, fmi2SerializeFMUstate);
    LOAD(deserialize, fmi2DeSerializeFMUstate);
    LOAD_OPTIONAL(enter_event_mode, fmi2EnterEventMode);
    LOAD_OPTIONAL(new_discrete_states, fmi2NewDiscreteStates);
    LOAD_OPTIONAL(enter_continuous_time_mode, fmi2EnterContinuousTimeMode);
    LOAD_OPTIONAL(completed_integrator_step, fmi2CompletedIntegratorStep);
    LOAD_OPTIONAL(set_time, fmi2SetTime);
    LOAD_OPTIONAL(set_continuous_states, fmi2SetContinuousStates);
    LOAD_OPTIONAL(get_derivatives, fmi2GetDerivatives);
    LOAD_OPTIONAL(get_event_indicators, fmi2GetEventIndicators);
    LOAD_OPTIONAL(get_continuous_states, fmi2GetContinuousStates);
    LOAD_OPTIONAL(get_nominals, fmi2GetNominalsOfContinuousStates);
    return 0;
}
#endif

/* allocateMemory / freeMemory that count the blocks the FMU holds: after its last fmi2FreeInstance an
 * FMU holds none (memory it took from malloc directly the sanitizers' leak check sees instead) */
static long outstanding_blocks = 0;

static void *count_calloc(size_t n, size_t size) {
    void *p = calloc(n ? n : 1, size ? size : 1);
    if (p) outstanding_blocks++;
    return p;
}

static void count_free(void *p) {
    if (p) outstanding_blocks--;
    free(p);
}

static void log_message(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                        fmi2String message, ...) {
    va_list args;
    (void)env;
    va_start(args, message);
    fprintf(stderr, "[%s|%d|%s] ", name ? name : "?", (int)status, category ? category : "");
    vfprintf(stderr, message, args);
    fputc('\n', stderr);
    va_end(args);
}

typedef struct {
    Api api;
    const char *guid, *resources;
    fmi2Component c;
    fmi2FMUstate state;
    double state_time;
    char *buffer;
    size_t buffer_size;
    double buffer_time;
    double t;
    fmi2ValueReference outs[256];
    size_t n_out;
    size_t nx;                /* ME: continuous states passed */
    int next_event_defined;   /* ME: from the last newds */
    double next_event;
    int state_event_defined, buffer_event_defined;   /* ME: the host's next event, saved with the states */
    double state_event, buffer_event;
} Host;

#define MAX_STATES 64

static int row(Host *h);

static void print_vector(const char *label, const double *v, size_t n) {
    printf("%s=", label);
    for (size_t i = 0; i < n; i++) printf("%s%.17g", i ? "," : "", v[i]);
    printf("\n");
}

/* fmi2NewDiscreteStates until the FMU needs no further iteration (at most 100). */
static fmi2Status new_discrete_states(Host *h) {
    fmi2EventInfo info;
    fmi2Status st;
    int k = 0;
    do {
        memset(&info, 0, sizeof info);
        st = h->api.new_discrete_states(h->c, &info);
        if (st > fmi2Warning) return st;
    } while (info.newDiscreteStatesNeeded == fmi2True && ++k < 100);
    h->next_event_defined = info.nextEventTimeDefined == fmi2True;
    h->next_event = info.nextEventTime;
    return st;
}

/* N explicit Euler steps of H in continuous-time mode, time events handled (euler= in the comment). */
static fmi2Status euler(Host *h, long n, double step, int *host_error) {
    double x[MAX_STATES], dx[MAX_STATES];
    for (long k = 0; k < n; k++) {
        fmi2Boolean enter = fmi2False, stop = fmi2False;
        double t_next = h->t + step;
        int at_event = h->next_event_defined && h->next_event <= t_next;
        fmi2Status st;
        if (at_event) t_next = h->next_event;
        if ((st = h->api.get_continuous_states(h->c, x, h->nx)) > fmi2Warning) return st;
        if ((st = h->api.get_derivatives(h->c, dx, h->nx)) > fmi2Warning) return st;
        for (size_t i = 0; i < h->nx; i++) x[i] += (t_next - h->t) * dx[i];
        if ((st = h->api.set_time(h->c, t_next)) > fmi2Warning) return st;
        h->t = t_next;
        if ((st = h->api.set_continuous_states(h->c, x, h->nx)) > fmi2Warning) return st;
        if ((st = h->api.completed_integrator_step(h->c, fmi2True, &enter, &stop)) > fmi2Warning) return st;
        if (at_event || enter == fmi2True) {
            if ((st = h->api.enter_event_mode(h->c)) > fmi2Warning) return st;
            if ((st = new_discrete_states(h)) > fmi2Warning) return st;
            if ((st = h->api.enter_continuous_time_mode(h->c)) > fmi2Warning) return st;
        }
        if ((*host_error = row(h)) != 0) return fmi2OK;
    }
    return fmi2OK;
}

static int row(Host *h) {
    fmi2Real values[256];
    fmi2Status st = h->api.get_real(h->c, h->outs, h->n_out, values);
    if (st > fmi2Warning) { fprintf(stderr, "row: fmi2GetReal failed: status %d\n", (int)st); return 4; }
    printf("%.17g", h->t);
    for (size_t i = 0; i < h->n_out; i++) printf(",%.17g", values[i]);
    printf("\n");
    return 0;
}

static fmi2ValueReference parse_vr(const char *text, const char **rest) {
    char *end;
    unsigned long vr = strtoul(text, &end, 10);
    *rest = end;
    return (fmi2ValueReference)vr;
}

/* Runs one command; returns the FMI status (or fmi2Error for NULL from fmi2Instantiate), or -1 for usage. */
static int run(Host *h, char *cmd, int *host_error) {
    fmi2CallbackFunctions callbacks = {log_message, count_calloc, count_free, NULL, NULL};
    const char *rest;
    int me = strcmp(cmd, "instme") == 0;
    if (me || (strncmp(cmd, "inst", 4) == 0 && (cmd[4] == '\0' || cmd[4] == '='))) {
        const char *guid = cmd[4] == '=' ? cmd + 5 : h->guid;
        fmi2Component c;
        if (me && !h->api.new_discrete_states) { fprintf(stderr, "instme: the binary has no Model Exchange\n"); return -1; }
        c = h->api.instantiate("host", me ? fmi2ModelExchange : fmi2CoSimulation, guid, h->resources, &callbacks,
                               fmi2False, fmi2True);
        if (!c) return fmi2Error;
        if (h->c) { fprintf(stderr, "inst: an instance exists (free it first)\n"); return -1; }
        h->c = c;
        return fmi2OK;
    }
    if (cmd[0] == 'o' && cmd[1] == ':') {
        if (h->n_out == sizeof h->outs / sizeof h->outs[0]) return -1;
        h->outs[h->n_out++] = parse_vr(cmd + 2, &rest);
        return fmi2OK;
    }
    if (!h->c) { fprintf(stderr, "%s: no instance\n", cmd); return -1; }
    if (strncmp(cmd, "log=", 4) == 0) return h->api.set_debug_logging(h->c, atoi(cmd + 4) ? fmi2True : fmi2False, 0, NULL);
    if (strncmp(cmd, "setup=", 6) == 0) {
        char *end;
        double t0 = strtod(cmd + 6, &end), stop = 0.0;
        int defined = *end == ',';
        if (defined) stop = strtod(end + 1, NULL);
        h->t = t0;
        return h->api.setup_experiment(h->c, fmi2False, 0.0, t0, defined ? fmi2True : fmi2False, stop);
    }
    if (strcmp(cmd, "enter") == 0) return h->api.enter_initialization(h->c);
    if (strcmp(cmd, "exit") == 0) return h->api.exit_initialization(h->c);
    if (strcmp(cmd, "term") == 0) return h->api.terminate(h->c);
    if (strcmp(cmd, "reset") == 0) return h->api.reset(h->c);
    if (strcmp(cmd, "free") == 0) {
        if (h->state) { fprintf(stderr, "free: free the held FMU state first (sfree)\n"); return -1; }
        h->api.free_instance(h->c);
        h->c = NULL;
        return fmi2OK;
    }
    if (strcmp(cmd, "row") == 0) { *host_error = row(h); return fmi2OK; }
    if (strncmp(cmd, "nx=", 3) == 0) {
        h->nx = (size_t)strtoul(cmd + 3, NULL, 10);
        return h->nx <= MAX_STATES ? fmi2OK : -1;
    }
    if (!h->api.new_discrete_states &&
        (strcmp(cmd, "event") == 0 || strcmp(cmd, "cont") == 0 || strcmp(cmd, "newds") == 0 ||
         strncmp(cmd, "time=", 5) == 0 || strncmp(cmd, "euler=", 6) == 0 || strcmp(cmd, "ders") == 0 ||
         strcmp(cmd, "states") == 0 || strcmp(cmd, "nominals") == 0 || strcmp(cmd, "inds") == 0)) {
        fprintf(stderr, "%s: the binary has no Model Exchange\n", cmd);
        return -1;
    }
    if (strcmp(cmd, "event") == 0) return h->api.enter_event_mode(h->c);
    if (strcmp(cmd, "cont") == 0) return h->api.enter_continuous_time_mode(h->c);
    if (strcmp(cmd, "newds") == 0) return new_discrete_states(h);
    if (strncmp(cmd, "time=", 5) == 0) {
        fmi2Status st = h->api.set_time(h->c, strtod(cmd + 5, NULL));
        if (st <= fmi2Warning) h->t = strtod(cmd + 5, NULL);
        return st;
    }
    if (strncmp(cmd, "euler=", 6) == 0) {
        char *end;
        long n = strtol(cmd + 6, &end, 10);
        if (*end != ',') return -1;
        return euler(h, n, strtod(end + 1, NULL), host_error);
    }
    if (strcmp(cmd, "ders") == 0 || strcmp(cmd, "states") == 0 || strcmp(cmd, "nominals") == 0) {
        double v[MAX_STATES];
        fmi2Status st = cmd[0] == 'd' ? h->api.get_derivatives(h->c, v, h->nx)
                        : cmd[0] == 's' ? h->api.get_continuous_states(h->c, v, h->nx)
                                        : h->api.get_nominals(h->c, v, h->nx);
        if (st <= fmi2Warning) print_vector(cmd, v, h->nx);
        return st;
    }
    if (strcmp(cmd, "inds") == 0) {
        double z[1];
        return h->api.get_event_indicators(h->c, z, 0);
    }
    if (cmd[0] && cmd[1] == ':' && strchr("ribs", cmd[0])) {
        fmi2ValueReference vr = parse_vr(cmd + 2, &rest);
        if (*rest != '=') return -1;
        rest++;
        if (cmd[0] == 'r') { fmi2Real v = strtod(rest, NULL); return h->api.set_real(h->c, &vr, 1, &v); }
        if (cmd[0] == 'i') { fmi2Integer v = atoi(rest); return h->api.set_integer(h->c, &vr, 1, &v); }
        if (cmd[0] == 'b') { fmi2Boolean v = atoi(rest) ? fmi2True : fmi2False; return h->api.set_boolean(h->c, &vr, 1, &v); }
        return h->api.set_string(h->c, &vr, 1, &rest);
    }
    if (cmd[0] == 'g' && cmd[1] && cmd[2] == ':' && strchr("ribs", cmd[1])) {
        fmi2ValueReference vr = parse_vr(cmd + 3, &rest);
        fmi2Status st;
        if (cmd[1] == 'r') { fmi2Real v = 0; st = h->api.get_real(h->c, &vr, 1, &v); if (st <= fmi2Warning) printf("g%u=%.17g\n", (unsigned)vr, v); }
        else if (cmd[1] == 'i') { fmi2Integer v = 0; st = h->api.get_integer(h->c, &vr, 1, &v); if (st <= fmi2Warning) printf("g%u=%d\n", (unsigned)vr, (int)v); }
        else if (cmd[1] == 'b') { fmi2Boolean v = 0; st = h->api.get_boolean(h->c, &vr, 1, &v); if (st <= fmi2Warning) printf("g%u=%d\n", (unsigned)vr, (int)v); }
        else { fmi2String v = NULL; st = h->api.get_string(h->c, &vr, 1, &v); if (st <= fmi2Warning) printf("g%u=%s\n", (unsigned)vr, v ? v : "(null)"); }
        return st;
    }
    if (strncmp(cmd, "steps=", 6) == 0) {
        char *end;
        long n = strtol(cmd + 6, &end, 10);
        double step;
        if (*end != ',') return -1;
        step = strtod(end + 1, NULL);
        for (long k = 0; k < n; k++) {
            fmi2Status st = h->api.do_step(h->c, h->t, step, fmi2True);
            if (st > fmi2Warning) return st;
            h->t += step;
            if ((*host_error = row(h)) != 0) return fmi2OK;
        }
        return fmi2OK;
    }
    if (strcmp(cmd, "sget") == 0) {
        h->state_time = h->t;
        h->state_event_defined = h->next_event_defined;
        h->state_event = h->next_event;
        return h->api.get_state(h->c, &h->state);
    }
    if (strcmp(cmd, "sset") == 0) {
        fmi2Status st = h->api.set_state(h->c, h->state);
        if (st <= fmi2Warning) {
            h->t = h->state_time;
            h->next_event_defined = h->state_event_defined;
            h->next_event = h->state_event;
        }
        return st;
    }
    if (strcmp(cmd, "sfree") == 0) {
        fmi2Status st = h->api.free_state(h->c, &h->state);
        h->state = NULL;
        return st;
    }
    if (strcmp(cmd, "ser") == 0) {
        size_t size = 0;
        fmi2Status st = h->api.serialized_size(h->c, h->state, &size);
        if (st > fmi2Warning) return st;
        free(h->buffer);
        h->buffer = (char *)calloc(size ? size : 1, 1);
        h->buffer_size = size;
        h->buffer_time = h->state_time;
        h->buffer_event_defined = h->state_event_defined;
        h->buffer_event = h->state_event;
        return h->api.serialize(h->c, h->state, h->buffer, size);
    }
    if (strcmp(cmd, "deser") == 0) {
        fmi2Status st;
        if (h->state) {
            st = h->api.free_state(h->c, &h->state);
            h->state = NULL;
            if (st > fmi2Warning) return st;
        }
        st = h->api.deserialize(h->c, h->buffer, h->buffer_size, &h->state);
        if (st <= fmi2Warning) {
            h->state_time = h->buffer_time;
            h->state_event_defined = h->buffer_event_defined;
            h->state_event = h->buffer_event;
        }
        return st;
    }
    if (strncmp(cmd, "trunc=", 6) == 0) {
        size_t n = (size_t)strtoul(cmd + 6, NULL, 10);
        h->buffer_size = n < h->buffer_size ? h->buffer_size - n : 0;
        return fmi2OK;
    }
    if (strncmp(cmd, "save=", 5) == 0 || strncmp(cmd, "load=", 5) == 0) {
        int saving = cmd[0] == 's';
        FILE *f = fopen(cmd + 5, saving ? "wb" : "rb");
        long n = 0;
        if (!f) { fprintf(stderr, "%s: cannot open\n", cmd); return -1; }
        if (saving) n = (long)fwrite(h->buffer, 1, h->buffer_size, f) == (long)h->buffer_size ? 0 : -1;
        else if (fseek(f, 0, SEEK_END) != 0 || (n = ftell(f)) < 0 || fseek(f, 0, SEEK_SET) != 0) n = -1;
        else {
            free(h->buffer);
            h->buffer = (char *)calloc(n ? (size_t)n : 1, 1);
            h->buffer_size = (size_t)n;
            n = h->buffer && fread(h->buffer, 1, h->buffer_size, f) == h->buffer_size ? 0 : -1;
        }
        fclose(f);
        return n < 0 ? -1 : fmi2OK;
    }
    if (strncmp(cmd, "flip=", 5) == 0) {
        size_t at = (size_t)strtoul(cmd + 5, NULL, 10);
        if (at >= h->buffer_size) return -1;
        h->buffer[at] = (char)~h->buffer[at];
        return fmi2OK;
    }
    return -1;
}

static void cleanup(Host *h) {
    if (h->c && h->state) h->api.free_state(h->c, &h->state);
    if (h->c) h->api.free_instance(h->c);
    h->c = NULL;
    free(h->buffer);
    h->buffer = NULL;
}

int main(int argc, char **argv) {
    Host h;
    int first = 1;
    memset(&h, 0, sizeof h);
    if (argc > 2 && strcmp(argv[1], "--library") == 0) first = 3;
    if (argc < first + 2) { fprintf(stderr, "usage: see the comment of fmu_script_host.c\n"); return 2; }
    if (load_api(first == 3 ? argv[2] : NULL, &h.api)) return 3;
    h.guid = argv[first];
    h.resources = argv[first + 1];
    for (int a = first + 2; a < argc; a++) {
        size_t len = strlen(argv[a]);
        int refused = len > 0 && argv[a][len - 1] == '!', either = len > 0 && argv[a][len - 1] == '?';
        int host_error = 0, st;
        if (refused || either) argv[a][len - 1] = '\0';
        st = run(&h, argv[a], &host_error);
        if (st < 0) { fprintf(stderr, "command %d '%s': not understood here\n", a - first - 1, argv[a]); cleanup(&h); return 2; }
        if (host_error) { cleanup(&h); return host_error; }
        if (!either && (refused ? st < fmi2Error : st > fmi2Warning)) {
            fprintf(stderr, "command %d '%s%s': status %d, expected %s\n", a - first - 1, argv[a], refused ? "!" : "",
                    st, refused ? "a refusal (fmi2Error or worse)" : "fmi2OK or fmi2Warning");
            cleanup(&h);   /* so a leak report does not bury this message */
            return 4;
        }
        fflush(stdout);
    }
    free(h.buffer);
    if (h.c) { fprintf(stderr, "the script ends without 'free'\n"); return 2; }
    fprintf(stderr, "allocateMemory blocks not freed: %ld\n", outstanding_blocks);
    return outstanding_blocks ? 5 : 0;
}
