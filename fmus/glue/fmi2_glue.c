/* fmi2_glue.c: the FMI 2.0 API (co-simulation and model exchange) shared by every fmulink plant.
 *
 * Compiled as one translation unit per plant: the build writes NAME_fmu.c, which includes the
 * generated NAME_vars.h, model.h, the plant's equations NAME.c, then this file.
 *
 * Call order (FMI 2.0 section 4.2.4 / 3.2.3): fmi2Instantiate, fmi2SetupExperiment, set start
 * values, fmi2EnterInitializationMode, fmi2ExitInitializationMode, then fmi2DoStep... (CS) or the
 * event/continuous-time loop (ME), fmi2Terminate, fmi2FreeInstance; fmi2Reset returns to the
 * instantiated state with every variable back at its start value. A call out of order, a wrong
 * value reference or type, or setting a fixed parameter after initialisation returns fmi2Error and
 * logs why. After fmi2Error the instance is broken: only fmi2Reset and fmi2FreeInstance work.
 * fmi2Discard from fmi2DoStep leaves the state at the step's start (fmi2LastSuccessfulTime).
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef MODEL_HAS_STATES
#define MODEL_HAS_STATES 0
#endif

enum { ST_INSTANTIATED, ST_INITIALIZATION, ST_STEP, ST_EVENT, ST_CONTINUOUS, ST_TERMINATED, ST_ERROR };

typedef struct Instance {
    Model m;
    fmi2Type type;
    char *name;
    fmi2CallbackFunctions cb;
    int state;
    int logging;
    double last_successful_time;
} Instance;

typedef struct SavedState {
    Model m;
    int state;
} SavedState;

static void glue_log(const Instance *c, fmi2Status status, const char *category, const char *fmt, va_list ap) {
    if (!c || !c->cb.logger) return;
    if (status == fmi2OK && !c->logging) return;
    char buf[512];
    vsnprintf(buf, sizeof buf, fmt, ap);
    for (char *p = buf; *p; p++)
        if (*p == '%') *p = ' '; /* the message is passed as a format string: keep it inert */
    c->cb.logger(c->cb.componentEnvironment, c->name, status, category, buf);
}

static void glue_error(const Instance *c, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    glue_log(c, fmi2Error, "logStatusError", fmt, ap);
    va_end(ap);
}

static void model_log(const Model *m, int is_error, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    glue_log((const Instance *)m->glue, is_error ? fmi2Error : fmi2OK, is_error ? "logStatusError" : "logAll", fmt,
             ap);
    va_end(ap);
}

#define CHECK_INSTANCE(c) \
    do { \
        if (!(c)) return fmi2Error; \
    } while (0)

static fmi2Status fail(Instance *c, fmi2Status status) {
    if (status >= fmi2Error) c->state = ST_ERROR;
    return status;
}

static int in_state(Instance *c, const char *fn, int mask) {
    if (mask & (1 << c->state)) return 1;
    glue_error(c, "%s called in the wrong state (%d)", fn, c->state);
    return 0;
}
#define S(x) (1 << (x))
#define ANY_AFTER_INSTANTIATE (S(ST_INSTANTIATED) | S(ST_INITIALIZATION) | S(ST_STEP) | S(ST_EVENT) | S(ST_CONTINUOUS) | S(ST_TERMINATED))

static void set_start_values(Instance *c) {
    for (int i = 0; i < N_VARIABLES; i++) c->m.v[i] = VAR_START[i];
    c->m.time = 0.0;
    c->last_successful_time = 0.0;
}

/* ---- common functions -------------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t n, const fmi2String categories[]) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    (void)n;
    (void)categories;
    c->logging = loggingOn ? 1 : 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String guid, fmi2String resourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)resourceLocation;
    (void)visible;
    if (!functions || !instanceName) return NULL;
    Instance tmp;
    memset(&tmp, 0, sizeof tmp);
    tmp.cb = *functions;
    tmp.name = (char *)instanceName;
    if (!guid || strcmp(guid, MODEL_GUID) != 0) {
        glue_error(&tmp, "GUID mismatch: the modelDescription.xml does not belong to this binary");
        return NULL;
    }
    if ((fmuType == fmi2CoSimulation && !MODEL_HAS_CS) || (fmuType == fmi2ModelExchange && !MODEL_HAS_ME)) {
        glue_error(&tmp, "this FMU does not provide %s", fmuType == fmi2CoSimulation ? "co-simulation" : "model exchange");
        return NULL;
    }
    Instance *c = (Instance *)calloc(1, sizeof(Instance));
    if (!c) return NULL;
    c->cb = *functions;
    c->name = (char *)malloc(strlen(instanceName) + 1);
    if (!c->name) {
        free(c);
        return NULL;
    }
    strcpy(c->name, instanceName);
    c->type = fmuType;
    c->logging = loggingOn ? 1 : 0;
    c->m.glue = c;
    set_start_values(c);
    c->state = ST_INSTANTIATED;
    return c;
}

void fmi2FreeInstance(fmi2Component comp) {
    Instance *c = (Instance *)comp;
    if (!c) return;
    free(c->name);
    free(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (!in_state(c, "fmi2SetupExperiment", S(ST_INSTANTIATED))) return fail(c, fmi2Error);
    c->m.time = startTime;
    c->last_successful_time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (!in_state(c, "fmi2EnterInitializationMode", S(ST_INSTANTIATED))) return fail(c, fmi2Error);
    c->state = ST_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (!in_state(c, "fmi2ExitInitializationMode", S(ST_INITIALIZATION))) return fail(c, fmi2Error);
#ifdef VR_seed
    rng_seed(&c->m, (int64_t)c->m.v[VR_seed]);
#endif
    if (model_initialize(&c->m) != MODEL_OK) return fail(c, fmi2Error);
    c->state = c->type == fmi2CoSimulation ? ST_STEP : ST_EVENT;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component comp) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (!in_state(c, "fmi2Terminate", S(ST_STEP) | S(ST_EVENT) | S(ST_CONTINUOUS))) return fail(c, fmi2Error);
    c->state = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component comp) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    set_start_values(c);
    c->state = ST_INSTANTIATED;
    return fmi2OK;
}

/* ---- getting and setting values ---------------------------------------------------------- */

#if MODEL_HAS_STATES
static void refresh_continuous(Instance *c) {
    /* model exchange: outputs and derivatives are functions of the current states and inputs */
    double x[N_STATES], dx[N_STATES];
    for (int i = 0; i < N_STATES; i++) x[i] = c->m.v[STATE_VR[i]];
    model_derivatives(&c->m, x, dx);
    for (int i = 0; i < N_STATES; i++) c->m.v[DERIVATIVE_VR[i]] = dx[i];
    model_outputs(&c->m);
}
#endif

static int check_vrs(Instance *c, const char *fn, const fmi2ValueReference vr[], size_t nvr, int type) {
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= (fmi2ValueReference)N_VARIABLES) {
            glue_error(c, "%s: unknown value reference %u", fn, (unsigned)vr[i]);
            return 0;
        }
        if (VAR_TYPE[vr[i]] != type) {
            glue_error(c, "%s: variable %s (value reference %u) has another type", fn, VAR_NAME[vr[i]], (unsigned)vr[i]);
            return 0;
        }
    }
    return 1;
}

static int may_set(Instance *c, const char *fn, fmi2ValueReference vr) {
    int caus = VAR_CAUSALITY[vr];
    int before_init = c->state == ST_INSTANTIATED || c->state == ST_INITIALIZATION;
    if (caus == CAUS_INPUT || caus == CAUS_PARAMETER_TUNABLE) return 1;
    if (caus == CAUS_PARAMETER_FIXED && before_init) return 1;
    if (caus == CAUS_PARAMETER_FIXED)
        glue_error(c, "%s: %s is a fixed parameter and cannot be set after initialization", fn, VAR_NAME[vr]);
    else
        glue_error(c, "%s: %s is not an input or parameter and cannot be set", fn, VAR_NAME[vr]);
    return 0;
}

static fmi2Status get_values(Instance *c, const char *fn, const fmi2ValueReference vr[], size_t nvr, int type,
                             void *out) {
    if (!in_state(c, fn, ANY_AFTER_INSTANTIATE)) return fail(c, fmi2Error);
    if (!check_vrs(c, fn, vr, nvr, type)) return fail(c, fmi2Error);
#if MODEL_HAS_STATES
    if (c->type == fmi2ModelExchange && (c->state == ST_EVENT || c->state == ST_CONTINUOUS)) refresh_continuous(c);
#endif
    for (size_t i = 0; i < nvr; i++) {
        double x = c->m.v[vr[i]];
        if (type == TYPE_REAL) ((fmi2Real *)out)[i] = x;
        else if (type == TYPE_INTEGER) ((fmi2Integer *)out)[i] = (fmi2Integer)x;
        else ((fmi2Boolean *)out)[i] = x != 0.0 ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

static fmi2Status set_values(Instance *c, const char *fn, const fmi2ValueReference vr[], size_t nvr, int type,
                             const void *in) {
    if (!in_state(c, fn, S(ST_INSTANTIATED) | S(ST_INITIALIZATION) | S(ST_STEP) | S(ST_EVENT) | S(ST_CONTINUOUS)))
        return fail(c, fmi2Error);
    if (!check_vrs(c, fn, vr, nvr, type)) return fail(c, fmi2Error);
    for (size_t i = 0; i < nvr; i++)
        if (!may_set(c, fn, vr[i])) return fail(c, fmi2Error);
    for (size_t i = 0; i < nvr; i++) {
        if (type == TYPE_REAL) c->m.v[vr[i]] = ((const fmi2Real *)in)[i];
        else if (type == TYPE_INTEGER) c->m.v[vr[i]] = (double)((const fmi2Integer *)in)[i];
        else c->m.v[vr[i]] = ((const fmi2Boolean *)in)[i] ? 1.0 : 0.0;
    }
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    return get_values(c, "fmi2GetReal", vr, nvr, TYPE_REAL, value);
}

fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    return get_values(c, "fmi2GetInteger", vr, nvr, TYPE_INTEGER, value);
}

fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    return get_values(c, "fmi2GetBoolean", vr, nvr, TYPE_BOOLEAN, value);
}

fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    (void)value;
    if (nvr == 0) return fmi2OK;
    glue_error(c, "fmi2GetString: this model has no String variables (value reference %u)", (unsigned)vr[0]);
    return fail(c, fmi2Error);
}

fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    return set_values(c, "fmi2SetReal", vr, nvr, TYPE_REAL, value);
}

fmi2Status fmi2SetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    return set_values(c, "fmi2SetInteger", vr, nvr, TYPE_INTEGER, value);
}

fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    return set_values(c, "fmi2SetBoolean", vr, nvr, TYPE_BOOLEAN, value);
}

fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    (void)value;
    if (nvr == 0) return fmi2OK;
    glue_error(c, "fmi2SetString: this model has no String variables (value reference %u)", (unsigned)vr[0]);
    return fail(c, fmi2Error);
}

/* ---- FMU state: the model is a flat struct, so a state is a copy of it -------------------- */

fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    SavedState *s = (SavedState *)(*FMUstate);
    if (!s) {
        s = (SavedState *)calloc(1, sizeof(SavedState));
        if (!s) return fail(c, fmi2Error);
    }
    s->m = c->m;
    s->state = c->state;
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    const SavedState *s = (const SavedState *)FMUstate;
    if (!s) return fail(c, fmi2Error);
    c->m = s->m;
    c->m.glue = c;
    c->state = s->state;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate) {
    (void)comp;
    if (FMUstate && *FMUstate) {
        free(*FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate, size_t *size) {
    (void)comp;
    (void)FMUstate;
    *size = sizeof(SavedState);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (!FMUstate || size < sizeof(SavedState)) return fail(c, fmi2Error);
    memcpy(serializedState, FMUstate, sizeof(SavedState));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (size != sizeof(SavedState)) {
        glue_error(c, "fmi2DeSerializeFMUstate: %u bytes, expected %u", (unsigned)size, (unsigned)sizeof(SavedState));
        return fail(c, fmi2Error);
    }
    SavedState *s = (SavedState *)calloc(1, sizeof(SavedState));
    if (!s) return fail(c, fmi2Error);
    memcpy(s, serializedState, sizeof(SavedState));
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown, (void)dvUnknown;
    glue_error(c, "fmi2GetDirectionalDerivative is not provided (providesDirectionalDerivative=false)");
    return fmi2Error;
}

/* ---- co-simulation ----------------------------------------------------------------------- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    (void)vr, (void)nvr, (void)order, (void)value;
    glue_error(c, "fmi2SetRealInputDerivatives: inputs are held constant over a step (canInterpolateInputs=false)");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    (void)vr, (void)nvr, (void)order, (void)value;
    glue_error(c, "fmi2GetRealOutputDerivatives is not provided (maxOutputDerivativeOrder=0)");
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (c->type != fmi2CoSimulation || !in_state(c, "fmi2DoStep", S(ST_STEP))) return fail(c, fmi2Error);
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize)) {
        glue_error(c, "fmi2DoStep: step size must be positive and finite");
        return fail(c, fmi2Error);
    }
    Model saved = c->m;
    int rc = model_step(&c->m, currentCommunicationPoint, communicationStepSize);
    if (rc == MODEL_OK) {
        c->m.time = currentCommunicationPoint + communicationStepSize;
        c->last_successful_time = c->m.time;
        return fmi2OK;
    }
    c->m = saved;
    c->last_successful_time = currentCommunicationPoint;
    if (rc == MODEL_DISCARD) return fmi2Discard;
    return fail(c, fmi2Error);
}

fmi2Status fmi2CancelStep(fmi2Component comp) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    glue_error(c, "fmi2CancelStep: doStep is synchronous, there is nothing to cancel");
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Status *value) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (s != fmi2DoStepStatus) return fmi2Discard;
    *value = fmi2OK;
    return fmi2OK;
}

fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real *value) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *value = c->last_successful_time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Integer *value) {
    (void)comp, (void)s, (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Boolean *value) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (s != fmi2Terminated) return fmi2Discard;
    *value = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s, fmi2String *value) {
    (void)comp, (void)s, (void)value;
    return fmi2Discard;
}

/* ---- model exchange ---------------------------------------------------------------------- */

fmi2Status fmi2EnterEventMode(fmi2Component comp) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (c->type != fmi2ModelExchange || !in_state(c, "fmi2EnterEventMode", S(ST_EVENT) | S(ST_CONTINUOUS)))
        return fail(c, fmi2Error);
    c->state = ST_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component comp, fmi2EventInfo *info) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (c->type != fmi2ModelExchange || !in_state(c, "fmi2NewDiscreteStates", S(ST_EVENT))) return fail(c, fmi2Error);
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component comp) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (c->type != fmi2ModelExchange || !in_state(c, "fmi2EnterContinuousTimeMode", S(ST_EVENT)))
        return fail(c, fmi2Error);
    c->state = ST_CONTINUOUS;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component comp, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    (void)noSetFMUStatePriorToCurrentPoint;
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component comp, fmi2Real time) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (c->type != fmi2ModelExchange) return fail(c, fmi2Error);
    c->m.time = time;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component comp, const fmi2Real x[], size_t nx) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
#if MODEL_HAS_STATES
    if (c->type != fmi2ModelExchange || nx != (size_t)N_STATES) {
        glue_error(c, "fmi2SetContinuousStates: expected %d states, got %u", N_STATES, (unsigned)nx);
        return fail(c, fmi2Error);
    }
    for (int i = 0; i < N_STATES; i++) c->m.v[STATE_VR[i]] = x[i];
    return fmi2OK;
#else
    (void)x;
    return nx == 0 ? fmi2OK : fail(c, fmi2Error);
#endif
}

fmi2Status fmi2GetDerivatives(fmi2Component comp, fmi2Real derivatives[], size_t nx) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
#if MODEL_HAS_STATES
    if (nx != (size_t)N_STATES) {
        glue_error(c, "fmi2GetDerivatives: expected %d states, got %u", N_STATES, (unsigned)nx);
        return fail(c, fmi2Error);
    }
    double x[N_STATES];
    for (int i = 0; i < N_STATES; i++) x[i] = c->m.v[STATE_VR[i]];
    model_derivatives(&c->m, x, derivatives);
    return fmi2OK;
#else
    (void)derivatives;
    return nx == 0 ? fmi2OK : fail(c, fmi2Error);
#endif
}

fmi2Status fmi2GetEventIndicators(fmi2Component comp, fmi2Real eventIndicators[], size_t ni) {
    (void)comp, (void)eventIndicators;
    return ni == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2GetContinuousStates(fmi2Component comp, fmi2Real x[], size_t nx) {
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
#if MODEL_HAS_STATES
    if (nx != (size_t)N_STATES) return fail(c, fmi2Error);
    for (int i = 0; i < N_STATES; i++) x[i] = c->m.v[STATE_VR[i]];
    return fmi2OK;
#else
    (void)x;
    return nx == 0 ? fmi2OK : fail(c, fmi2Error);
#endif
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component comp, fmi2Real x_nominal[], size_t nx) {
    (void)comp;
    for (size_t i = 0; i < nx; i++) x_nominal[i] = 1.0;
    return fmi2OK;
}
