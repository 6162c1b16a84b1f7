/* fmi2_me.c: the FMI 2.0 Model Exchange functions of the shared layer. Included at the end of
 * fmi2_cs.c, never compiled alone (mrcosim.build.INCLUDED_ONLY): one translation unit, one instance
 * type (Instance), one state machine, value store, FMU state and log path for both interfaces. An
 * instance is one or the other, fixed by fmi2Instantiate's fmuType; a function of the other
 * interface is refused by name (fmi2_core_refuse_state).
 *
 * The state machine (FMI 2.0 section 3.2.3): instantiated -> initializationMode ->
 * (fmi2ExitInitializationMode) eventMode <-> continuousTimeMode -> terminated, with error and fatal
 * as in co-simulation. What the model gives (model.h): its continuous states (model_get_states,
 * model_set_states; MODEL_N_CONTINUOUS_STATES of them, in the spec's order), their derivatives
 * (model_derivatives, the same physics functions its co-simulation step integrates), the time
 * moving (model_set_time: the Road and the Actuator are functions of time), the discrete update at
 * an event (model_event_update: the Controller's sample) and the next time event
 * (model_next_time_event). No event indicators: every event of these models is a time event.
 *
 * Values: after a change of time, state or input the layer recomputes the outputs, the states'
 * variables and the derivatives' variables together before the next get (refresh_outputs ->
 * me_refresh), so fmi2GetReal of der(x) and fmi2GetDerivatives give the same bits. A co-simulation
 * instance updates the states' variables too (the Damper's bouc_wen.z, ...), not the derivatives'
 * (they stay at their start, 0: co-simulation never evaluates them). A non-finite
 * input, time or state is refused with fmi2Error naming it and the time, as fmi2DoStep refuses one.
 */

/* GUARD, and first: a co-simulation instance has no Model Exchange functions. */
#define ME_GUARD(c, fn, mask)                                                                            \
    Instance *g = (Instance *)(c);                                                                       \
    if (!g) return fmi2Error;                                                                            \
    if (!g->core.model_exchange && g->core.state != ST_FATAL)                                            \
        return fail(g, fn, "illegal call: a Model Exchange function, and this instance was instantiated " \
                           "as fmi2CoSimulation");                                                       \
    if (!(g->core.state & (mask))) return fmi2_core_refuse_state(&g->core, fn, (mask))

#if MODEL_N_CONTINUOUS_STATES > 0
static const fmi2ValueReference STATE_VRS[MODEL_N_CONTINUOUS_STATES] = {MODEL_STATE_VRS};
static const fmi2ValueReference DERIVATIVE_VRS[MODEL_N_CONTINUOUS_STATES] = {MODEL_DERIVATIVE_VRS};
static const double STATE_NOMINALS[MODEL_N_CONTINUOUS_STATES] = {MODEL_STATE_NOMINALS};
#define N_STATE_SLOTS MODEL_N_CONTINUOUS_STATES
#else
#define N_STATE_SLOTS 1   /* no zero-length arrays in C99 */
#endif

static int me_refresh(Instance *g, int derivatives) {
#if MODEL_N_CONTINUOUS_STATES > 0
    double x[N_STATE_SLOTS], dx[N_STATE_SLOTS];
    model_get_states(&g->m, x);
    for (int i = 0; i < MODEL_N_CONTINUOUS_STATES; i++) g->m.values[STATE_VRS[i]].real = x[i];
    if (!derivatives) return MC_OK;
    if (model_derivatives(&g->m, dx) != MC_OK) return MC_ERROR;
    for (int i = 0; i < MODEL_N_CONTINUOUS_STATES; i++) g->m.values[DERIVATIVE_VRS[i]].real = dx[i];
#else
    (void)g, (void)derivatives;
#endif
    return MC_OK;
}

/* fmi2Error naming the first non-finite Real input (what for: "derivatives not computed"). */
static fmi2Status me_check_inputs(Instance *g, const char *fn, const char *what) {
    char text[PYREPR_DOUBLE_SIZE];
    for (int vr = 0; vr < MODEL_N_VARIABLES; vr++) {
        const mc_variable *var = &MODEL_VARIABLES[vr];
        if (var->causality == MC_INPUT && var->type == MC_REAL && !isfinite(g->m.values[vr].real)) {
            pyrepr_double(g->m.values[vr].real, text);
            return fail(g, fn, "input '%s' is %s at t = %.9g s; %s", var->name, text, g->m.time, what);
        }
    }
    return fmi2OK;
}

static fmi2Status me_check_count(Instance *g, const char *fn, const void *array, size_t n, size_t expected,
                                 const char *what) {
    if (n != expected)
        return fail(g, fn, "%s = %zu, but this FMU has %zu", what, n, expected);
    if (n > 0 && !array) return fail(g, fn, "a null pointer for the array of %zu values", n);
    return fmi2OK;
}

/* The model is set up from fmi2ExitInitializationMode on; before it there are no states to read. */
static fmi2Status me_need_setup(Instance *g, const char *fn) {
    if (!g->set_up)
        return fail(g, fn, "the continuous states and derivatives exist from fmi2ExitInitializationMode on "
                           "(the model is set up there)");
    return fmi2OK;
}

/* Outputs, states and derivatives up to date (refused on a non-finite input). */
static fmi2Status me_update(Instance *g, const char *fn) {
    if (!g->outputs_stale || g->core.state == ST_ERROR || g->core.state == ST_TERMINATED) return fmi2OK;
    if (me_check_inputs(g, fn, "derivatives not computed") != fmi2OK) return fmi2Error;
    g->m.message[0] = '\0';
    if (refresh_outputs(g) != MC_OK)
        return fail(g, fn, "at t = %.9g s: %s", g->m.time, g->m.message);
    return fmi2OK;
}

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    ME_GUARD(c, "fmi2EnterEventMode", ST_CONT);
    g->core.state = ST_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *fmi2eventInfo) {
    static const char fn[] = "fmi2NewDiscreteStates";
    ME_GUARD(c, fn, ST_EVENT);
    if (!fmi2eventInfo) return fail(g, fn, "a null pointer for fmi2eventInfo");
    if (me_check_inputs(g, fn, "event refused") != fmi2OK) return fmi2Error;
    g->m.message[0] = '\0';
    int again = 0;
    if (model_event_update(&g->m, &again) != MC_OK)
        return fail(g, fn, "event at t = %.9g s failed: %s", g->m.time, g->m.message);
    g->outputs_stale = 1;
    double next = 0.0;
    int defined = model_next_time_event(&g->m, &next);
    fmi2eventInfo->newDiscreteStatesNeeded = again ? fmi2True : fmi2False;
    fmi2eventInfo->terminateSimulation = fmi2False;
    fmi2eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    fmi2eventInfo->valuesOfContinuousStatesChanged = fmi2False;
    fmi2eventInfo->nextEventTimeDefined = defined ? fmi2True : fmi2False;
    fmi2eventInfo->nextEventTime = defined ? next : 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    ME_GUARD(c, "fmi2EnterContinuousTimeMode", ST_EVENT);
    g->core.state = ST_CONT;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    static const char fn[] = "fmi2CompletedIntegratorStep";
    ME_GUARD(c, fn, ST_CONT);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!enterEventMode || !terminateSimulation)
        return fail(g, fn, "a null pointer for %s", !enterEventMode ? "enterEventMode" : "terminateSimulation");
    *enterEventMode = fmi2False;   /* no step events: every event is a time event */
    *terminateSimulation = fmi2False;
    g->last_successful_time = g->m.time;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    static const char fn[] = "fmi2SetTime";
    ME_GUARD(c, fn, ST_EVENT | ST_CONT);
    if (!isfinite(time)) {
        char text[PYREPR_DOUBLE_SIZE];
        return fail(g, fn, "time must be finite, got %s", pyrepr_double(time, text));
    }
    double before = g->m.time;
    g->m.time = time;
    g->m.message[0] = '\0';
    if (model_set_time(&g->m) != MC_OK) {
        g->m.time = before;
        return fail(g, fn, "t = %.9g s refused: %s", time, g->m.message);
    }
    g->outputs_stale = 1;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    static const char fn[] = "fmi2SetContinuousStates";
    ME_GUARD(c, fn, ST_CONT);
    if (me_check_count(g, fn, x, nx, MODEL_N_CONTINUOUS_STATES, "nx") != fmi2OK) return fmi2Error;
#if MODEL_N_CONTINUOUS_STATES > 0
    for (size_t i = 0; i < nx; i++) {
        if (!isfinite(x[i])) {
            char text[PYREPR_DOUBLE_SIZE];
            return fail(g, fn, "state '%s' set to %s at t = %.9g s", MODEL_VARIABLES[STATE_VRS[i]].name,
                        pyrepr_double(x[i], text), g->m.time);
        }
    }
    model_set_states(&g->m, x);
    g->outputs_stale = 1;
#endif
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    static const char fn[] = "fmi2GetDerivatives";
    ME_GUARD(c, fn, ST_INIT | ST_EVENT | ST_CONT | ST_TERMINATED | ST_ERROR);
    if (me_check_count(g, fn, derivatives, nx, MODEL_N_CONTINUOUS_STATES, "nx") != fmi2OK) return fmi2Error;
    if (me_need_setup(g, fn) != fmi2OK || me_update(g, fn) != fmi2OK) return fmi2Error;
#if MODEL_N_CONTINUOUS_STATES > 0
    for (size_t i = 0; i < nx; i++) {
        derivatives[i] = g->m.values[DERIVATIVE_VRS[i]].real;
        if (!isfinite(derivatives[i])) {
            char text[PYREPR_DOUBLE_SIZE];
            return fail(g, fn, "'%s' is %s at t = %.9g s", MODEL_VARIABLES[DERIVATIVE_VRS[i]].name,
                        pyrepr_double(derivatives[i], text), g->m.time);
        }
    }
#endif
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    static const char fn[] = "fmi2GetEventIndicators";
    ME_GUARD(c, fn, ST_INIT | ST_EVENT | ST_CONT | ST_TERMINATED | ST_ERROR);
    return me_check_count(g, fn, eventIndicators, ni, MODEL_N_EVENT_INDICATORS, "ni");
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    static const char fn[] = "fmi2GetContinuousStates";
    ME_GUARD(c, fn, ST_INIT | ST_EVENT | ST_CONT | ST_TERMINATED | ST_ERROR);
    if (me_check_count(g, fn, x, nx, MODEL_N_CONTINUOUS_STATES, "nx") != fmi2OK) return fmi2Error;
    if (me_need_setup(g, fn) != fmi2OK) return fmi2Error;
#if MODEL_N_CONTINUOUS_STATES > 0
    model_get_states(&g->m, x);
#endif
    return fmi2OK;
}

/* Constants of the spec (mrcosim.spec.State.nominal): answered in every state but fatal, as FMI 3.0
 * allows from instantiation on. */
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    static const char fn[] = "fmi2GetNominalsOfContinuousStates";
    ME_GUARD(c, fn, ME_STATES);
    if (me_check_count(g, fn, x_nominal, nx, MODEL_N_CONTINUOUS_STATES, "nx") != fmi2OK) return fmi2Error;
#if MODEL_N_CONTINUOUS_STATES > 0
    memcpy(x_nominal, STATE_NOMINALS, sizeof STATE_NOMINALS);
#endif
    return fmi2OK;
}
