/* fmi3_me.c: the FMI 3.0 Model Exchange functions of the FMI 3.0 layer, a translator over the FMI 2.0
 * layer's Model Exchange (fmi2/fmi2_me.c). Included at the end of fmi3_cs.c, never compiled alone
 * (mrcosim.build_fmi3.NOT_COMPILED): one translation unit, one instance core (Instance), so the
 * states, derivatives, time events, FMU state and messages are the FMI 2.0 layer's, call for call.
 *
 * An instance is Model Exchange when fmi3InstantiateModelExchange made it (fmi2Instantiate with
 * fmi2ModelExchange); a Model Exchange function on a co-simulation instance is refused by name, and
 * fmi3DoStep on a Model Exchange instance by the core. FMI 3.0's Model Exchange state machine has the
 * states of FMI 2.0's (instantiated, initializationMode, eventMode, continuousTimeMode, terminated;
 * fmi3ExitInitializationMode enters eventMode), so each call checks FMI 3.0's table here (ME_CALL) and
 * then runs the FMI 2.0 function, which checks its own. Where the two tables differ, FMI 3.0's rule
 * is the one a host meets:
 *
 * - fmi3SetTime in continuousTimeMode only (FMI 2.0 also allows fmi2SetTime in eventMode);
 * - fmi3GetNominalsOfContinuousStates from initializationMode on (FMI 2.0: also instantiated);
 * - fmi3GetNumberOfContinuousStates / fmi3GetNumberOfEventIndicators (no FMI 2.0 function): the
 *   counts of model_vars.h (MODEL_N_CONTINUOUS_STATES, MODEL_N_EVENT_INDICATORS, from the spec), in
 *   every state but fatal;
 * - fmi3UpdateDiscreteStates = fmi2NewDiscreteStates, its fmi2EventInfo returned in six arguments
 *   (discreteStatesNeedUpdate is newDiscreteStatesNeeded), none of which may be a null pointer;
 * - fmi3CompletedIntegratorStep's fmi3Boolean (bool) results from the core's fmi2Boolean (int).
 *
 * FMI 3.0 allows the states and derivatives to be read in initializationMode; this FMU's model is set
 * up at fmi3ExitInitializationMode (model.h), so there the core refuses them with a message, as in
 * FMI 2.0. There are no event indicators (every event of these models is a time event): the functions
 * are there, with 0 of them.
 */

#define ME_GETTER_STATES (ST_INIT | ST_EVENT | ST_CONT | ST_TERMINATED | ST_ERROR)

/* The core of instance, or fmi3Error: a co-simulation instance, or a state FMI 3.0 does not allow fn in. */
#define ME_CALL(instance, fn, mask)                                      \
    CORE(instance);                                                      \
    {                                                                    \
        fmi3Status me_status = model_exchange_call(w, g, fn, mask);      \
        if (me_status != fmi3OK) return me_status;                       \
    }

static fmi3Status model_exchange_call(const Instance3 *w, Instance *g, const char *fn, int mask) {
    if (!w->model_exchange)
        return refuse(g, fn, "illegal call: a Model Exchange function, and this instance was instantiated by "
                             "fmi3InstantiateCoSimulation");
    return allowed(g, fn, mask);
}

static fmi3Status null_argument(Instance *g, const char *fn, const char *name) {
    return (fmi3Status)fmi2_core_fail(&g->core, fn, "a null pointer for %s", name);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    return instantiate(fmi2ModelExchange, "fmi3InstantiateModelExchange", instanceName, instantiationToken,
                       resourcePath, visible, loggingOn, instanceEnvironment, logMessage);
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    CORE(instance);
    if (!w->model_exchange)
        return refuse(g, "fmi3EnterEventMode", "illegal call: this FMU has no event mode in co-simulation "
                                               "(hasEventMode is false)");
    return (fmi3Status)fmi2EnterEventMode(g);
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    static const char fn[] = "fmi3UpdateDiscreteStates";
    CORE(instance);
    if (!w->model_exchange)
        return refuse(g, fn, "illegal call: this FMU has no event mode in co-simulation (hasEventMode is false)");
    fmi3Status status = allowed(g, fn, ST_EVENT);
    if (status != fmi3OK) return status;
    if (!discreteStatesNeedUpdate) return null_argument(g, fn, "discreteStatesNeedUpdate");
    if (!terminateSimulation) return null_argument(g, fn, "terminateSimulation");
    if (!nominalsOfContinuousStatesChanged) return null_argument(g, fn, "nominalsOfContinuousStatesChanged");
    if (!valuesOfContinuousStatesChanged) return null_argument(g, fn, "valuesOfContinuousStatesChanged");
    if (!nextEventTimeDefined) return null_argument(g, fn, "nextEventTimeDefined");
    if (!nextEventTime) return null_argument(g, fn, "nextEventTime");
    fmi2EventInfo info;
    memset(&info, 0, sizeof info);
    status = (fmi3Status)fmi2NewDiscreteStates(g, &info);
    if (status != fmi3OK && status != fmi3Warning) return status;
    *discreteStatesNeedUpdate = info.newDiscreteStatesNeeded != fmi2False;
    *terminateSimulation = info.terminateSimulation != fmi2False;
    *nominalsOfContinuousStatesChanged = info.nominalsOfContinuousStatesChanged != fmi2False;
    *valuesOfContinuousStatesChanged = info.valuesOfContinuousStatesChanged != fmi2False;
    *nextEventTimeDefined = info.nextEventTimeDefined != fmi2False;
    *nextEventTime = info.nextEventTime;
    return status;
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    ME_CALL(instance, "fmi3EnterContinuousTimeMode", ST_EVENT);
    return (fmi3Status)fmi2EnterContinuousTimeMode(g);
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    static const char fn[] = "fmi3CompletedIntegratorStep";
    ME_CALL(instance, fn, ST_CONT);
    if (!enterEventMode) return null_argument(g, fn, "enterEventMode");
    if (!terminateSimulation) return null_argument(g, fn, "terminateSimulation");
    fmi2Boolean enter = fmi2False, terminate = fmi2False;
    fmi3Status status = (fmi3Status)fmi2CompletedIntegratorStep(
        g, noSetFMUStatePriorToCurrentPoint ? fmi2True : fmi2False, &enter, &terminate);
    if (status != fmi3OK && status != fmi3Warning) return status;
    *enterEventMode = enter != fmi2False;
    *terminateSimulation = terminate != fmi2False;
    return status;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    ME_CALL(instance, "fmi3SetTime", ST_CONT);
    return (fmi3Status)fmi2SetTime(g, time);
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    ME_CALL(instance, "fmi3SetContinuousStates", ST_CONT);
    return (fmi3Status)fmi2SetContinuousStates(g, continuousStates, nContinuousStates);
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    ME_CALL(instance, "fmi3GetContinuousStateDerivatives", ME_GETTER_STATES);
    return (fmi3Status)fmi2GetDerivatives(g, derivatives, nContinuousStates);
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    ME_CALL(instance, "fmi3GetEventIndicators", ME_GETTER_STATES);
    return (fmi3Status)fmi2GetEventIndicators(g, eventIndicators, nEventIndicators);
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    ME_CALL(instance, "fmi3GetContinuousStates", ME_GETTER_STATES);
    return (fmi3Status)fmi2GetContinuousStates(g, continuousStates, nContinuousStates);
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
    ME_CALL(instance, "fmi3GetNominalsOfContinuousStates", ME_GETTER_STATES);
    return (fmi3Status)fmi2GetNominalsOfContinuousStates(g, nominals, nContinuousStates);
}

/* A count of the spec's (model_vars.h) into *out, named what in the message for a null pointer. */
static fmi3Status model_count(fmi3Instance instance, const char *fn, size_t *out, size_t value, const char *what) {
    ME_CALL(instance, fn, ME_STATES);
    if (!out) return null_argument(g, fn, what);
    *out = value;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    return model_count(instance, "fmi3GetNumberOfContinuousStates", nContinuousStates, MODEL_N_CONTINUOUS_STATES,
                       "nContinuousStates");
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    return model_count(instance, "fmi3GetNumberOfEventIndicators", nEventIndicators, MODEL_N_EVENT_INDICATORS,
                       "nEventIndicators");
}
