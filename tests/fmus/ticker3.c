/* ticker3: an FMI 3.0 co-simulation FMU with event mode (hasEventMode), written for the master's tests.
 *
 * A time event every `period` seconds counts a tick: n (Int32) and t_tick (the time the tick was handled
 * at). Used with event mode (eventModeUsed), doStep reports eventHandlingNeeded when its step reached a
 * tick and the tick is counted in fmi3UpdateDiscreteStates, which announces the next one as
 * nextEventTime: a master that ends its steps at nextEventTime (as FMI 3.0 asks) handles each tick at its
 * own time; one that handles events at its grid sees them at the end of the step that crossed them.
 * Without event mode the FMU counts ticks inside doStep, at their own times. With a file
 * resources/refuse_event_mode it refuses to be instantiated with event mode (as the Reference FMUs'
 * Roberts does, though it declares hasEventMode).
 * Value references: 0 time, 1 period, 2 n, 3 t_tick.
 */
#include <stdio.h>
#include <stdlib.h>

#define FMI3_TEST_FLOAT64_ONLY
#define FMI3_TEST_HAS_INT32
#define FMI3_TEST_CO_SIMULATION_ONLY
#include "fmi3Functions.h"
#include "fmi3_unused.h"

#define EPS 1e-12

typedef struct {
    int event_mode, n;
    double time, period, next, t_tick;
} T;

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean vis,
                                         fmi3Boolean logging, fmi3Boolean eventMode, fmi3Boolean early,
                                         const fmi3ValueReference req[], size_t nreq, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback upd) {
    char path[4096];
    snprintf(path, sizeof path, "%srefuse_event_mode", res ? res : "");
    FILE *f = fopen(path, "r");
    if (f) {
        fclose(f);
        if (eventMode) {
            if (log) log(env, fmi3Error, "logStatusError", "Event Mode is not supported.");
            return NULL;
        }
    }
    T *p = calloc(1, sizeof(T));
    if (!p) return NULL;
    p->event_mode = eventMode, p->period = 0.1;
    return p;
}
void fmi3FreeInstance(fmi3Instance c) { free(c); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean td, fmi3Float64 tol, fmi3Float64 t0, fmi3Boolean sd,
                                       fmi3Float64 t1) {
    T *p = c;
    p->time = t0, p->n = 0, p->t_tick = t0;
    return fmi3OK;
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    T *p = c;
    p->next = p->time + p->period;
    return fmi3OK;
}
fmi3Status fmi3EnterEventMode(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3EnterStepMode(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c) {
    T *p = c;
    p->n = 0, p->time = 0, p->period = 0.1;
    return fmi3OK;
}
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *need, fmi3Boolean *term, fmi3Boolean *nom,
                                    fmi3Boolean *val, fmi3Boolean *defined, fmi3Float64 *next) {
    T *p = c;
    while (p->time >= p->next - EPS) p->n += 1, p->t_tick = p->time, p->next += p->period;
    *need = fmi3False, *term = fmi3False, *nom = fmi3False, *val = fmi3False;
    *defined = fmi3True, *next = p->next;
    return fmi3OK;
}
fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean no, fmi3Boolean *event,
                      fmi3Boolean *term, fmi3Boolean *early, fmi3Float64 *last) {
    T *p = c;
    p->time = t + h;
    *event = fmi3False, *term = fmi3False, *early = fmi3False, *last = p->time;
    if (p->event_mode) *event = p->time >= p->next - EPS;
    else
        while (p->time >= p->next - EPS) p->n += 1, p->t_tick = p->next, p->next += p->period;
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 v[], size_t nv) {
    T *p = c;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == 0) v[i] = p->time;
        else if (vr[i] == 1) v[i] = p->period;
        else if (vr[i] == 3) v[i] = p->t_tick;
        else return fmi3Error;
    }
    return fmi3OK;
}
fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 v[], size_t nv) {
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == 1 && v[i] > 0) ((T *)c)->period = v[i];
        else return fmi3Error;
    }
    return fmi3OK;
}
fmi3Status fmi3GetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Int32 v[], size_t nv) {
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == 2) v[i] = ((T *)c)->n;
        else return fmi3Error;
    }
    return fmi3OK;
}
