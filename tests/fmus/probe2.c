/* probe2: an FMI 2.0 FMU (co-simulation and model exchange) written for the conformance tests.
 *
 * It exercises what the exporters' FMUs do not: a bouncing ball (state event on h), a time event at
 * t_event (phase 1 -> 2, late false -> true), every FMI 2.0 scalar type as an output (Real, Integer,
 * Boolean, Enumeration), resources/config.txt read at instantiation ("offset [stop_at [fail_at]]",
 * the parameters' values: the XML's starts are only documentation here), a termination
 * request at stop_at (co-simulation: fmi2DoStep returns fmi2Discard with fmi2Terminated true;
 * model exchange: fmi2CompletedIntegratorStep sets terminateSimulation) and fmi2Error from fmi2DoStep
 * at fail_at. Co-simulation steps the same forward Euler as FMPy's fixed-step solver, one step per
 * doStep, with events handled at the end of the step.
 *
 * Value references. Real: 0 h, 1 v, 2 der(h), 3 der(v), 4 g, 5 e, 6 stop_at, 7 fail_at, 8 offset,
 * 9 t_event, 10 a (input). Integer: 0 bounces. Enumeration (Integer VRs): 1 phase. Boolean: 0 late.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define NR 11
#define NI 2
#define NB 1

typedef struct {
    fmi2CallbackFunctions cb;
    fmi2String name;
    int cs;
    double r[NR];
    int i[NI];
    int b[NB];
    double time;
    double z_prev;
    int terminated;
} Probe;

static void logf_(Probe *p, fmi2Status st, const char *msg) {
    if (p->cb.logger) p->cb.logger(p->cb.componentEnvironment, p->name, st, st == fmi2Error ? "logStatusError" : "logAll",
                                   msg);
}

static void derivatives(Probe *p) {
    p->r[2] = p->r[1];
    p->r[3] = -p->r[4] + p->r[10];
}

/* the discrete part: a bounce when h crossed zero going down, the time event at t_event */
static void events(Probe *p) {
    if (p->r[0] <= 0.0 && p->r[1] < 0.0) {
        p->r[0] = 0.0;
        p->r[1] = -p->r[5] * p->r[1];
        p->i[0] += 1;
    }
    if (p->i[1] == 1 && p->time >= p->r[9] - 1e-12) {
        p->i[1] = 2;
        p->b[0] = 1;
    }
}

static int read_config(Probe *p, fmi2String location) {
    const char *prefix = "file://";
    char path[4096];
    if (!location || strncmp(location, prefix, strlen(prefix)) != 0) return 0;
    const char *dir = location + strlen(prefix);
    if (strncmp(dir, "localhost/", 10) == 0) dir += 9;
    snprintf(path, sizeof path, "%s%sconfig.txt", dir, dir[strlen(dir) - 1] == '/' ? "" : "/");
    FILE *f = fopen(path, "r");
    if (!f) return 0;
    /* offset, then optionally stop_at and fail_at */
    int ok = fscanf(f, "%lf %lf %lf", &p->r[8], &p->r[6], &p->r[7]) >= 1;
    fclose(f);
    return ok;
}

static void defaults(Probe *p) {
    double r[NR] = {1.0, 0.0, 0.0, 0.0, 9.81, 0.7, 1e9, 1e9, 0.0, 0.5, 0.0};
    memcpy(p->r, r, sizeof r);
    p->i[0] = 0;
    p->i[1] = 1;
    p->b[0] = 0;
    p->time = 0.0;
    p->terminated = 0;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) { return fmi2OK; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    Probe *p = calloc(1, sizeof(Probe));
    if (!p) return NULL;
    p->cb = *cb;
    p->name = name;
    p->cs = type == fmi2CoSimulation;
    defaults(p);
    if (!read_config(p, resources)) {
        logf_(p, fmi2Error, "cannot read resources/config.txt");
        free(p);
        return NULL;
    }
    return p;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol, fmi2Real t, fmi2Real t0, fmi2Boolean stop, fmi2Real t1) {
    ((Probe *)c)->time = t0;
    return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Probe *p = c;
    derivatives(p);
    p->z_prev = p->r[0];
    return fmi2OK;
}
fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) {
    Probe *p = c;
    double keep[3] = {p->r[6], p->r[7], p->r[8]};
    defaults(p);
    p->r[6] = keep[0], p->r[7] = keep[1], p->r[8] = keep[2];
    return fmi2OK;
}

#define CHECK_VR(vr, n) if ((vr) >= (n)) { logf_(p, fmi2Error, "bad value reference"); return fmi2Error; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Probe *p = c;
    derivatives(p);
    for (size_t k = 0; k < n; k++) { CHECK_VR(vr[k], NR) v[k] = p->r[vr[k]]; }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    Probe *p = c;
    for (size_t k = 0; k < n; k++) { CHECK_VR(vr[k], NI) v[k] = p->i[vr[k]]; }
    return fmi2OK;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    Probe *p = c;
    for (size_t k = 0; k < n; k++) { CHECK_VR(vr[k], NB) v[k] = p->b[vr[k]]; }
    return fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) { return fmi2Error; }
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Probe *p = c;
    for (size_t k = 0; k < n; k++) { CHECK_VR(vr[k], NR) p->r[vr[k]] = v[k]; }
    return fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    Probe *p = c;
    for (size_t k = 0; k < n; k++) { CHECK_VR(vr[k], NI) p->i[vr[k]] = v[k]; }
    return fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    Probe *p = c;
    for (size_t k = 0; k < n; k++) { CHECK_VR(vr[k], NB) p->b[vr[k]] = v[k]; }
    return fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) { return fmi2Error; }

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[]) {
    return fmi2Error;
}

/* model exchange */
fmi2Status fmi2EnterEventMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    Probe *p = c;
    events(p);
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2True;
    info->nextEventTimeDefined = p->i[1] == 1;
    info->nextEventTime = p->r[9];
    return fmi2OK;
}
fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSet, fmi2Boolean *enter, fmi2Boolean *term) {
    Probe *p = c;
    *enter = fmi2False;
    *term = p->time >= p->r[6] - 1e-12;
    return fmi2OK;
}
fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) { ((Probe *)c)->time = t; return fmi2OK; }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t n) {
    Probe *p = c;
    p->r[0] = x[0];
    p->r[1] = x[1];
    return fmi2OK;
}
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t n) {
    Probe *p = c;
    derivatives(p);
    dx[0] = p->r[2];
    dx[1] = p->r[3];
    return fmi2OK;
}
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t n) { z[0] = ((Probe *)c)->r[0]; return fmi2OK; }
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    Probe *p = c;
    x[0] = p->r[0];
    x[1] = p->r[1];
    return fmi2OK;
}
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t n) {
    for (size_t k = 0; k < n; k++) x[k] = 1.0;
    return fmi2OK;
}

/* co-simulation */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[],
                                       const fmi2Real v[]) { return fmi2Error; }
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[],
                                        fmi2Real v[]) { return fmi2Error; }
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSet) {
    Probe *p = c;
    if (t + h > p->r[7] + 1e-12) {
        logf_(p, fmi2Error, "fail_at reached");
        return fmi2Error;
    }
    derivatives(p);
    p->r[0] += h * p->r[2];
    p->r[1] += h * p->r[3];
    p->time = t + h;
    events(p);
    if (p->time >= p->r[6] - 1e-12) {
        p->terminated = 1;
        return fmi2Discard;
    }
    return fmi2OK;
}
fmi2Status fmi2CancelStep(fmi2Component c) { return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) { return fmi2Discard; }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *v = ((Probe *)c)->time;
    return fmi2OK;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) { return fmi2Discard; }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    if (s != fmi2Terminated) return fmi2Discard;
    *v = ((Probe *)c)->terminated;
    return fmi2OK;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) { return fmi2Discard; }
