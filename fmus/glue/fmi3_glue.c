/* fmi3_glue.c: the FMI 3.0 co-simulation and model-exchange API over the same plant contract (model.h)
 * as fmi2_glue.c.
 *
 * Same single-translation-unit build as FMI 2.0 (NAME_vars.h, model.h, NAME.c, this file). Types:
 * Real -> Float64, Integer -> Int32, Boolean -> Boolean; the independent variable `time` has value
 * reference N_VARIABLES. Call order (FMI 3.0 section 4.2): fmi3InstantiateCoSimulation, set start
 * values, fmi3EnterInitializationMode, fmi3ExitInitializationMode, fmi3DoStep..., fmi3Terminate,
 * fmi3FreeInstance; fmi3Reset returns to the instantiated state. Model exchange (plants with
 * continuous states, section 3.2): after initialization the instance is in event mode;
 * fmi3UpdateDiscreteStates reports no discrete change and no time event (the plants have none),
 * fmi3EnterContinuousTimeMode, then fmi3SetTime / fmi3SetContinuousStates /
 * fmi3GetContinuousStateDerivatives per solver stage; outputs are computed from the states when read.
 * Co-simulation event mode, clocks and scheduled execution are not provided: those functions return
 * fmi3Error and log why (hasEventMode="false").
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"

#define VR_TIME N_VARIABLES

#ifndef MODEL_HAS_STATES
#define MODEL_HAS_STATES 0
#endif

enum { ST_INSTANTIATED, ST_INITIALIZATION, ST_STEP, ST_EVENT, ST_CONTINUOUS, ST_TERMINATED, ST_ERROR };

typedef struct Instance {
    Model m;
    char *name;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
    int state;
    int logging;
    int me; /* instantiated for model exchange */
} Instance;

typedef struct SavedState {
    Model m;
    int state;
} SavedState;

static void glue_vlog(const Instance *c, fmi3Status status, const char *category, const char *fmt, va_list ap) {
    if (!c || !c->log) return;
    if (status == fmi3OK && !c->logging) return;
    char buf[512];
    vsnprintf(buf, sizeof buf, fmt, ap);
    c->log(c->env, status, category, buf);
}

static void glue_error(const Instance *c, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    glue_vlog(c, fmi3Error, "logStatusError", fmt, ap);
    va_end(ap);
}

static void model_log(const Model *m, int is_error, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    glue_vlog((const Instance *)m->glue, is_error ? fmi3Error : fmi3OK, is_error ? "logStatusError" : "logAll", fmt,
              ap);
    va_end(ap);
}

static fmi3Status fail(Instance *c) {
    c->state = ST_ERROR;
    return fmi3Error;
}

static fmi3Status unsupported(fmi3Instance instance, const char *fn) {
    Instance *c = (Instance *)instance;
    if (c) glue_error(c, "%s is not provided by this FMU", fn);
    return fmi3Error;
}

static int in_me(Instance *c, const char *fn, int s1, int s2) {
    if (c && c->me && (c->state == s1 || c->state == s2)) return 1;
    if (c) glue_error(c, "%s: not in model exchange's %s", fn, s1 == ST_CONTINUOUS ? "continuous-time mode" : "event mode");
    return 0;
}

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

static void set_start_values(Instance *c) {
    for (int i = 0; i < N_VARIABLES; i++) c->m.v[i] = VAR_START[i];
    c->m.time = 0.0;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    Instance *c = (Instance *)instance;
    (void)nCategories, (void)categories;
    if (!c) return fmi3Error;
    c->logging = loggingOn ? 1 : 0;
    return fmi3OK;
}

static Instance *instantiate(fmi3String instanceName, fmi3String instantiationToken, fmi3Boolean loggingOn,
                             fmi3InstanceEnvironment instanceEnvironment, fmi3LogMessageCallback logMessage, int me,
                             fmi3Boolean eventModeUsed) {
    Instance tmp;
    memset(&tmp, 0, sizeof tmp);
    tmp.env = instanceEnvironment;
    tmp.log = logMessage;
    if (!instanceName) return NULL;
    if (!instantiationToken || strcmp(instantiationToken, MODEL_GUID) != 0) {
        glue_error(&tmp, "instantiation token mismatch: the modelDescription.xml does not belong to this binary");
        return NULL;
    }
    if (eventModeUsed) {
        glue_error(&tmp, "event mode is not provided (hasEventMode=false)");
        return NULL;
    }
    if ((me && !MODEL_HAS_ME) || (!me && !MODEL_HAS_CS)) {
        glue_error(&tmp, me ? "model exchange is not provided by this build" : "co-simulation is not provided by this build");
        return NULL;
    }
    Instance *c = (Instance *)calloc(1, sizeof(Instance));
    if (!c) return NULL;
    c->name = (char *)malloc(strlen(instanceName) + 1);
    if (!c->name) {
        free(c);
        return NULL;
    }
    strcpy(c->name, instanceName);
    c->env = instanceEnvironment;
    c->log = logMessage;
    c->logging = loggingOn ? 1 : 0;
    c->m.glue = c;
    c->me = me;
    set_start_values(c);
    c->state = ST_INSTANTIATED;
    return c;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath, (void)visible, (void)earlyReturnAllowed, (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables, (void)intermediateUpdate;
    return instantiate(instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage, 0, eventModeUsed);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)resourcePath, (void)visible;
    return instantiate(instanceName, instantiationToken, loggingOn, instanceEnvironment, logMessage, 1, 0);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError", "scheduled execution is not provided");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    Instance *c = (Instance *)instance;
    if (!c) return;
    free(c->name);
    free(c);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    Instance *c = (Instance *)instance;
    (void)toleranceDefined, (void)tolerance, (void)stopTimeDefined, (void)stopTime;
    if (!c) return fmi3Error;
    if (c->state != ST_INSTANTIATED) {
        glue_error(c, "fmi3EnterInitializationMode called in the wrong state");
        return fail(c);
    }
    c->m.time = startTime;
    c->state = ST_INITIALIZATION;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    Instance *c = (Instance *)instance;
    if (!c) return fmi3Error;
    if (c->state != ST_INITIALIZATION) {
        glue_error(c, "fmi3ExitInitializationMode called in the wrong state");
        return fail(c);
    }
#ifdef VR_seed
    rng_seed(&c->m, (int64_t)c->m.v[VR_seed]);
#endif
    if (model_initialize(&c->m) != MODEL_OK) return fail(c);
    c->state = c->me ? ST_EVENT : ST_STEP;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    Instance *c = (Instance *)instance;
    if (!c || !c->me) return unsupported(instance, "fmi3EnterEventMode (co-simulation has no event mode)");
    if (!in_me(c, "fmi3EnterEventMode", ST_CONTINUOUS, ST_EVENT)) return fail(c);
    c->state = ST_EVENT;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    Instance *c = (Instance *)instance;
    if (!c) return fmi3Error;
    if (c->state != ST_STEP && c->state != ST_EVENT && c->state != ST_CONTINUOUS) {
        glue_error(c, "fmi3Terminate called in the wrong state");
        return fail(c);
    }
    c->state = ST_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    Instance *c = (Instance *)instance;
    if (!c) return fmi3Error;
    set_start_values(c);
    c->state = ST_INSTANTIATED;
    return fmi3OK;
}

/* ---- values ------------------------------------------------------------------------------ */

static int check_vr(Instance *c, const char *fn, fmi3ValueReference vr, int type) {
    if (vr == VR_TIME && type == TYPE_REAL) return 1;
    if (vr >= (fmi3ValueReference)N_VARIABLES) {
        glue_error(c, "%s: unknown value reference %u", fn, (unsigned)vr);
        return 0;
    }
    if (VAR_TYPE[vr] != type) {
        glue_error(c, "%s: variable %s (value reference %u) has another type", fn, VAR_NAME[vr], (unsigned)vr);
        return 0;
    }
    return 1;
}

static fmi3Status get_values(Instance *c, const char *fn, const fmi3ValueReference vr[], size_t nvr, int type,
                             void *out, size_t nvalues) {
    if (!c) return fmi3Error;
    if (nvalues != nvr) {
        glue_error(c, "%s: %u values for %u scalar variables", fn, (unsigned)nvalues, (unsigned)nvr);
        return fail(c);
    }
#if MODEL_HAS_STATES
    if (c->me && (c->state == ST_EVENT || c->state == ST_CONTINUOUS)) refresh_continuous(c);
#endif
    for (size_t i = 0; i < nvr; i++) {
        if (!check_vr(c, fn, vr[i], type)) return fail(c);
        double x = vr[i] == VR_TIME ? c->m.time : c->m.v[vr[i]];
        if (type == TYPE_REAL) ((fmi3Float64 *)out)[i] = x;
        else if (type == TYPE_INTEGER) ((fmi3Int32 *)out)[i] = (fmi3Int32)x;
        else ((fmi3Boolean *)out)[i] = x != 0.0;
    }
    return fmi3OK;
}

static fmi3Status set_values(Instance *c, const char *fn, const fmi3ValueReference vr[], size_t nvr, int type,
                             const void *in, size_t nvalues) {
    if (!c) return fmi3Error;
    if (nvalues != nvr) {
        glue_error(c, "%s: %u values for %u scalar variables", fn, (unsigned)nvalues, (unsigned)nvr);
        return fail(c);
    }
    int before_init = c->state == ST_INSTANTIATED || c->state == ST_INITIALIZATION;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == VR_TIME || !check_vr(c, fn, vr[i], type)) {
            if (vr[i] == VR_TIME) glue_error(c, "%s: time is the independent variable and cannot be set", fn);
            return fail(c);
        }
        int caus = VAR_CAUSALITY[vr[i]];
        int ok = caus == CAUS_INPUT || caus == CAUS_PARAMETER_TUNABLE || (caus == CAUS_PARAMETER_FIXED && before_init);
        if (!ok) {
            glue_error(c, "%s: %s cannot be set now", fn, VAR_NAME[vr[i]]);
            return fail(c);
        }
    }
    for (size_t i = 0; i < nvr; i++) {
        if (type == TYPE_REAL) c->m.v[vr[i]] = ((const fmi3Float64 *)in)[i];
        else if (type == TYPE_INTEGER) c->m.v[vr[i]] = (double)((const fmi3Int32 *)in)[i];
        else c->m.v[vr[i]] = ((const fmi3Boolean *)in)[i] ? 1.0 : 0.0;
    }
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[],
                          size_t nValues) {
    return get_values((Instance *)instance, "fmi3GetFloat64", vr, nvr, TYPE_REAL, values, nValues);
}
fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Int32 values[],
                        size_t nValues) {
    return get_values((Instance *)instance, "fmi3GetInt32", vr, nvr, TYPE_INTEGER, values, nValues);
}
fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Boolean values[],
                          size_t nValues) {
    return get_values((Instance *)instance, "fmi3GetBoolean", vr, nvr, TYPE_BOOLEAN, values, nValues);
}
fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 values[],
                          size_t nValues) {
    return set_values((Instance *)instance, "fmi3SetFloat64", vr, nvr, TYPE_REAL, values, nValues);
}
fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 values[],
                        size_t nValues) {
    return set_values((Instance *)instance, "fmi3SetInt32", vr, nvr, TYPE_INTEGER, values, nValues);
}
fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Boolean values[],
                          size_t nValues) {
    return set_values((Instance *)instance, "fmi3SetBoolean", vr, nvr, TYPE_BOOLEAN, values, nValues);
}

/* value types this model does not have: zero variables is fine, any variable is an error */
#define NO_SUCH_GET(NAME, T) \
    fmi3Status NAME(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, T values[], size_t nValues) { \
        (void)vr, (void)values, (void)nValues; \
        return nvr == 0 ? fmi3OK : unsupported(instance, #NAME); \
    }
#define NO_SUCH_SET(NAME, T) \
    fmi3Status NAME(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const T values[], \
                    size_t nValues) { \
        (void)vr, (void)values, (void)nValues; \
        return nvr == 0 ? fmi3OK : unsupported(instance, #NAME); \
    }
NO_SUCH_GET(fmi3GetFloat32, fmi3Float32)
NO_SUCH_GET(fmi3GetInt8, fmi3Int8)
NO_SUCH_GET(fmi3GetUInt8, fmi3UInt8)
NO_SUCH_GET(fmi3GetInt16, fmi3Int16)
NO_SUCH_GET(fmi3GetUInt16, fmi3UInt16)
NO_SUCH_GET(fmi3GetUInt32, fmi3UInt32)
NO_SUCH_GET(fmi3GetInt64, fmi3Int64)
NO_SUCH_GET(fmi3GetUInt64, fmi3UInt64)
NO_SUCH_GET(fmi3GetString, fmi3String)
NO_SUCH_SET(fmi3SetFloat32, fmi3Float32)
NO_SUCH_SET(fmi3SetInt8, fmi3Int8)
NO_SUCH_SET(fmi3SetUInt8, fmi3UInt8)
NO_SUCH_SET(fmi3SetInt16, fmi3Int16)
NO_SUCH_SET(fmi3SetUInt16, fmi3UInt16)
NO_SUCH_SET(fmi3SetUInt32, fmi3UInt32)
NO_SUCH_SET(fmi3SetInt64, fmi3Int64)
NO_SUCH_SET(fmi3SetUInt64, fmi3UInt64)
NO_SUCH_SET(fmi3SetString, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[],
                         fmi3Binary values[], size_t nValues) {
    (void)vr, (void)valueSizes, (void)values, (void)nValues;
    return nvr == 0 ? fmi3OK : unsupported(instance, "fmi3GetBinary");
}
fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
    (void)vr, (void)valueSizes, (void)values, (void)nValues;
    return nvr == 0 ? fmi3OK : unsupported(instance, "fmi3SetBinary");
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]) {
    (void)vr, (void)values;
    return nvr == 0 ? fmi3OK : unsupported(instance, "fmi3GetClock");
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]) {
    (void)vr, (void)values;
    return nvr == 0 ? fmi3OK : unsupported(instance, "fmi3SetClock");
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference, (void)nDependencies;
    return unsupported(instance, "fmi3GetNumberOfVariableDependencies");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    (void)dependent, (void)elementIndicesOfDependent, (void)independents, (void)elementIndicesOfIndependents;
    (void)dependencyKinds, (void)nDependencies;
    return unsupported(instance, "fmi3GetVariableDependencies");
}

/* ---- FMU state --------------------------------------------------------------------------- */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    Instance *c = (Instance *)instance;
    if (!c) return fmi3Error;
    SavedState *s = (SavedState *)(*FMUState);
    if (!s) s = (SavedState *)calloc(1, sizeof(SavedState));
    if (!s) return fail(c);
    s->m = c->m;
    s->state = c->state;
    *FMUState = s;
    return fmi3OK;
}
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    Instance *c = (Instance *)instance;
    const SavedState *s = (const SavedState *)FMUState;
    if (!c || !s) return fmi3Error;
    c->m = s->m;
    c->m.glue = c;
    c->state = s->state;
    return fmi3OK;
}
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    (void)instance;
    if (FMUState && *FMUState) {
        free(*FMUState);
        *FMUState = NULL;
    }
    return fmi3OK;
}
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    (void)instance, (void)FMUState;
    *size = sizeof(SavedState);
    return fmi3OK;
}
fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size) {
    if (!FMUState || size < sizeof(SavedState)) return unsupported(instance, "fmi3SerializeFMUState (buffer too small)");
    memcpy(serializedState, FMUState, sizeof(SavedState));
    return fmi3OK;
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    if (size != sizeof(SavedState)) return unsupported(instance, "fmi3DeserializeFMUState (wrong size)");
    SavedState *s = (SavedState *)calloc(1, sizeof(SavedState));
    if (!s) return fmi3Error;
    memcpy(s, serializedState, sizeof(SavedState));
    *FMUState = s;
    return fmi3OK;
}

/* ---- not provided: directional derivatives, configuration, clocks ----------------------- */

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed, (void)sensitivity;
    (void)nSensitivity;
    return unsupported(instance, "fmi3GetDirectionalDerivative");
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns, (void)nUnknowns, (void)knowns, (void)nKnowns, (void)seed, (void)nSeed, (void)sensitivity;
    (void)nSensitivity;
    return unsupported(instance, "fmi3GetAdjointDerivative");
}
fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) { return unsupported(instance, "fmi3EnterConfigurationMode"); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) { return unsupported(instance, "fmi3ExitConfigurationMode"); }
fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                  fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    (void)vr, (void)nvr, (void)intervals, (void)qualifiers;
    return unsupported(instance, "fmi3GetIntervalDecimal");
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                   fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions, (void)qualifiers;
    return unsupported(instance, "fmi3GetIntervalFraction");
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 shifts[]) {
    (void)vr, (void)nvr, (void)shifts;
    return unsupported(instance, "fmi3GetShiftDecimal");
}
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[],
                                fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    return unsupported(instance, "fmi3GetShiftFraction");
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                  const fmi3Float64 intervals[]) {
    (void)vr, (void)nvr, (void)intervals;
    return unsupported(instance, "fmi3SetIntervalDecimal");
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                   const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    return unsupported(instance, "fmi3SetIntervalFraction");
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                               const fmi3Float64 shifts[]) {
    (void)vr, (void)nvr, (void)shifts;
    return unsupported(instance, "fmi3SetShiftDecimal");
}
fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)vr, (void)nvr, (void)counters, (void)resolutions;
    return unsupported(instance, "fmi3SetShiftFraction");
}
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) { return unsupported(instance, "fmi3EvaluateDiscreteStates"); }
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    Instance *c = (Instance *)instance;
    if (!in_me(c, "fmi3UpdateDiscreteStates", ST_EVENT, ST_EVENT)) return c ? fail(c) : fmi3Error;
    *discreteStatesNeedUpdate = fmi3False;
    *terminateSimulation = fmi3False;
    *nominalsOfContinuousStatesChanged = fmi3False;
    *valuesOfContinuousStatesChanged = fmi3False;
    *nextEventTimeDefined = fmi3False;
    *nextEventTime = 0.0;
    return fmi3OK;
}
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    Instance *c = (Instance *)instance;
    if (!in_me(c, "fmi3EnterContinuousTimeMode", ST_EVENT, ST_EVENT)) return c ? fail(c) : fmi3Error;
    c->state = ST_CONTINUOUS;
    return fmi3OK;
}
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    Instance *c = (Instance *)instance;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!in_me(c, "fmi3CompletedIntegratorStep", ST_CONTINUOUS, ST_CONTINUOUS)) return c ? fail(c) : fmi3Error;
    *enterEventMode = fmi3False;
    *terminateSimulation = fmi3False;
    return fmi3OK;
}
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    Instance *c = (Instance *)instance;
    if (!in_me(c, "fmi3SetTime", ST_CONTINUOUS, ST_EVENT)) return c ? fail(c) : fmi3Error;
    c->m.time = time;
    return fmi3OK;
}
static int check_nx(Instance *c, const char *fn, size_t nx) {
#if MODEL_HAS_STATES
    if (nx == (size_t)N_STATES) return 1;
    glue_error(c, "%s: expected %d states, got %u", fn, N_STATES, (unsigned)nx);
#else
    if (nx == 0) return 1;
    glue_error(c, "%s: this FMU has no continuous states, got %u", fn, (unsigned)nx);
#endif
    return 0;
}
fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 x[], size_t nx) {
    Instance *c = (Instance *)instance;
    if (!in_me(c, "fmi3SetContinuousStates", ST_CONTINUOUS, ST_EVENT) || !check_nx(c, "fmi3SetContinuousStates", nx))
        return c ? fail(c) : fmi3Error;
#if MODEL_HAS_STATES
    for (int i = 0; i < N_STATES; i++) c->m.v[STATE_VR[i]] = x[i];
#else
    (void)x;
#endif
    return fmi3OK;
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 dx[], size_t nx) {
    Instance *c = (Instance *)instance;
    if (!c || !c->me || !check_nx(c, "fmi3GetContinuousStateDerivatives", nx)) return c ? fail(c) : fmi3Error;
#if MODEL_HAS_STATES
    double x[N_STATES];
    for (int i = 0; i < N_STATES; i++) x[i] = c->m.v[STATE_VR[i]];
    model_derivatives(&c->m, x, dx);
#else
    (void)dx;
#endif
    return fmi3OK;
}
fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 z[], size_t nz) {
    (void)z;
    return nz == 0 ? fmi3OK : unsupported(instance, "fmi3GetEventIndicators (this FMU has none)");
}
fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t nx) {
    Instance *c = (Instance *)instance;
    if (!c || !c->me || !check_nx(c, "fmi3GetContinuousStates", nx)) return c ? fail(c) : fmi3Error;
#if MODEL_HAS_STATES
    for (int i = 0; i < N_STATES; i++) x[i] = c->m.v[STATE_VR[i]];
#else
    (void)x;
#endif
    return fmi3OK;
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nx) {
    (void)instance;
    for (size_t i = 0; i < nx; i++) nominals[i] = 1.0;
    return fmi3OK;
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *n) {
    (void)instance;
    *n = 0;
    return fmi3OK;
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *n) {
    (void)instance;
#if MODEL_HAS_STATES
    *n = N_STATES;
#else
    *n = 0;
#endif
    return fmi3OK;
}
fmi3Status fmi3EnterStepMode(fmi3Instance instance) { return unsupported(instance, "fmi3EnterStepMode (no event mode)"); }
fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                    const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues) {
    (void)vr, (void)nvr, (void)orders, (void)values, (void)nValues;
    return unsupported(instance, "fmi3GetOutputDerivatives");
}
fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference, (void)activationTime;
    return unsupported(instance, "fmi3ActivateModelPartition");
}

/* ---- co-simulation step ------------------------------------------------------------------ */

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    Instance *c = (Instance *)instance;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!c) return fmi3Error;
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = currentCommunicationPoint;
    if (c->state != ST_STEP) {
        glue_error(c, "fmi3DoStep called in the wrong state");
        return fail(c);
    }
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize)) {
        glue_error(c, "fmi3DoStep: step size must be positive and finite");
        return fail(c);
    }
    Model saved = c->m;
    int rc = model_step(&c->m, currentCommunicationPoint, communicationStepSize);
    if (rc == MODEL_OK) {
        c->m.time = currentCommunicationPoint + communicationStepSize;
        *lastSuccessfulTime = c->m.time;
        return fmi3OK;
    }
    c->m = saved;
    if (rc == MODEL_DISCARD) return fmi3Discard;
    return fail(c);
}
