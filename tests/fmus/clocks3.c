/* clocks3: an FMI 3.0 co-simulation FMU (event mode) with an output clock it ticks periodically and a
 * triggered input clock, written for the master's clock tests. Two instances connected clock to clock
 * (a.out_tick -> b.in_tick) and value to value (a.count -> b.u) make a source and a sampler:
 *
 *   out_tick (output clock, triggered): ticks at every multiple of `period` (the FMU's time events;
 *            doStep reports eventHandlingNeeded there); in that event `count` (clocked by out_tick)
 *            increments. fmi3GetClock reports the tick once, in the event it happened.
 *   in_tick  (input clock, triggered): when the importer activates it (fmi3SetClock in event mode),
 *            fmi3UpdateDiscreteStates samples the input u into `held` (clocked by in_tick) and counts
 *            `activations`.
 *   p_tick   (input clock, time-based, constant interval 0.25 s from the start): the importer schedules
 *            it from fmi3GetIntervalDecimal / fmi3GetShiftDecimal; each activation counts `p_count`
 *            and notes its time in `p_time`.
 *
 * Value references: 0 time, 1 period, 2 out_tick, 3 count, 4 in_tick, 5 u, 6 held, 7 activations, 8 p_tick,
 * 9 p_count, 10 p_time.
 */
#include <stdlib.h>

#define FMI3_TEST_HAS_CLOCKS
#define FMI3_TEST_FLOAT64_ONLY
#define FMI3_TEST_CO_SIMULATION_ONLY
#include "fmi3Functions.h"
#include "fmi3_unused.h"

#define EPS 1e-12

typedef struct {
    double time, period, next, count, u, held, activations, p_count, p_time;
    int out_active, in_active, p_active;
} K;

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean vis,
                                         fmi3Boolean logging, fmi3Boolean eventMode, fmi3Boolean early,
                                         const fmi3ValueReference req[], size_t nreq, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback upd) {
    if (!eventMode) return NULL; /* clocks need event mode */
    K *k = calloc(1, sizeof(K));
    if (k) k->period = 0.1;
    return k;
}
void fmi3FreeInstance(fmi3Instance c) { free(c); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean td, fmi3Float64 tol, fmi3Float64 t0, fmi3Boolean sd,
                                       fmi3Float64 t1) {
    ((K *)c)->time = t0;
    return fmi3OK;
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    K *k = c;
    k->next = k->time + k->period;
    return fmi3OK;
}
fmi3Status fmi3EnterEventMode(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3EnterStepMode(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c) {
    K *k = c;
    double period = k->period;
    *k = (K){0};
    k->period = period;
    return fmi3OK;
}
fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean no, fmi3Boolean *event,
                      fmi3Boolean *term, fmi3Boolean *early, fmi3Float64 *last) {
    K *k = c;
    k->time = t + h;
    *event = k->time >= k->next - EPS, *term = fmi3False, *early = fmi3False, *last = k->time;
    return fmi3OK;
}
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *need, fmi3Boolean *term, fmi3Boolean *nom,
                                    fmi3Boolean *val, fmi3Boolean *defined, fmi3Float64 *next) {
    K *k = c;
    if (k->time >= k->next - EPS) { /* the output clock's tick: its partition runs */
        k->out_active = 1;
        k->count += 1;
        while (k->next <= k->time + EPS) k->next += k->period;
    }
    if (k->p_active) { /* the time-based input clock */
        k->p_count += 1, k->p_time = k->time, k->p_active = 0;
    }
    if (k->in_active) { /* the input clock, activated by the importer: its partition runs */
        k->held = k->u;
        k->activations += 1;
        k->in_active = 0;
    }
    *need = fmi3False, *term = fmi3False, *nom = fmi3False, *val = fmi3False;
    *defined = fmi3True, *next = k->next;
    return fmi3OK;
}
fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Clock v[]) {
    K *k = c;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] != 2) return fmi3Error;
        v[i] = k->out_active, k->out_active = 0; /* reported once */
    }
    return fmi3OK;
}
fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock v[]) {
    K *k = c;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == 4 && v[i]) k->in_active = 1;
        else if (vr[i] == 8 && v[i]) k->p_active = 1;
        else if (vr[i] != 4 && vr[i] != 8) return fmi3Error;
    }
    return fmi3OK;
}
fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 i[],
                                  fmi3IntervalQualifier q[]) {
    for (size_t j = 0; j < n; j++) {
        if (vr[j] != 8) return fmi3Error;
        i[j] = 0.25, q[j] = fmi3IntervalChanged;
    }
    return fmi3OK;
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 s[]) {
    for (size_t j = 0; j < n; j++) {
        if (vr[j] != 8) return fmi3Error;
        s[j] = 0.0;
    }
    return fmi3OK;
}
fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 v[], size_t nv) {
    K *k = c;
    for (size_t i = 0; i < nvr; i++) {
        switch (vr[i]) {
        case 0: v[i] = k->time; break;
        case 1: v[i] = k->period; break;
        case 3: v[i] = k->count; break;
        case 5: v[i] = k->u; break;
        case 6: v[i] = k->held; break;
        case 7: v[i] = k->activations; break;
        case 9: v[i] = k->p_count; break;
        case 10: v[i] = k->p_time; break;
        default: return fmi3Error;
        }
    }
    return fmi3OK;
}
fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 v[], size_t nv) {
    K *k = c;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == 1 && v[i] > 0) k->period = v[i];
        else if (vr[i] == 5) k->u = v[i];
        else return fmi3Error;
    }
    return fmi3OK;
}
