/* roberts: the Robertson chemical kinetics problem (Robertson 1966), a stiff FMI 3.0 model-exchange FMU.
 *
 *   dy1/dt = -k1 y1 + k3 y2 y3,  dy2/dt = k1 y1 - k3 y2 y3 - k2 y2^2,  dy3/dt = k2 y2^2,
 *   k1 = 0.04, k2 = 3e7, k3 = 1e4, y(0) = (1, 0, 0).
 *
 * Its eigenvalues reach -1e4 and beyond while the solution changes over 1e8 s: an explicit solver on
 * FMPy's output grid (1e5 s) diverges, an implicit one (CVode's BDF) takes it in a few hundred steps.
 * The nominal of y2 is 1e-5 (its scale), so CVode's default absolute tolerance follows it.
 * Value references: 0 time, 1 y1, 2 y2, 3 y3, 4 der(y1), 5 der(y2), 6 der(y3).
 */
#include <stdlib.h>

#define FMI3_TEST_FLOAT64_ONLY
#include "fmi3Functions.h"
#include "fmi3_unused.h"

typedef struct {
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
    double time, y[3];
} R;

static void rhs(const R *r, double *dy) {
    const double *y = r->y;
    dy[0] = -0.04 * y[0] + 1e4 * y[1] * y[2];
    dy[2] = 3e7 * y[1] * y[1];
    dy[1] = -dy[0] - dy[2];
}

static void start(R *r) { r->time = 0, r->y[0] = 1.0, r->y[1] = 0.0, r->y[2] = 0.0; }

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean vis,
                                          fmi3Boolean logging, fmi3InstanceEnvironment env, fmi3LogMessageCallback log) {
    R *r = calloc(1, sizeof(R));
    if (!r) return NULL;
    r->env = env, r->log = log;
    start(r);
    return r;
}
fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean vis,
                                         fmi3Boolean logging, fmi3Boolean eventMode, fmi3Boolean early,
                                         const fmi3ValueReference req[], size_t nreq, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback upd) { return NULL; }
void fmi3FreeInstance(fmi3Instance c) { free(c); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean td, fmi3Float64 tol, fmi3Float64 t0, fmi3Boolean sd,
                                       fmi3Float64 t1) {
    ((R *)c)->time = t0;
    return fmi3OK;
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3EnterEventMode(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c) { start(c); return fmi3OK; }

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 v[], size_t nv) {
    R *r = c;
    double dy[3];
    rhs(r, dy);
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == 0) v[i] = r->time;
        else if (vr[i] <= 3) v[i] = r->y[vr[i] - 1];
        else if (vr[i] <= 6) v[i] = dy[vr[i] - 4];
        else return fmi3Error;
    }
    return fmi3OK;
}
fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 v[], size_t nv) {
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= 1 && vr[i] <= 3) ((R *)c)->y[vr[i] - 1] = v[i];
        else return fmi3Error;
    }
    return fmi3OK;
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *need, fmi3Boolean *term, fmi3Boolean *nom,
                                    fmi3Boolean *val, fmi3Boolean *defined, fmi3Float64 *next) {
    *need = fmi3False, *term = fmi3False, *nom = fmi3False, *val = fmi3False, *defined = fmi3False, *next = 0;
    return fmi3OK;
}
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean no, fmi3Boolean *enter, fmi3Boolean *term) {
    *enter = fmi3False, *term = fmi3False;
    return fmi3OK;
}
fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 t) { ((R *)c)->time = t; return fmi3OK; }
fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t n) {
    for (int i = 0; i < 3; i++) ((R *)c)->y[i] = x[i];
    return fmi3OK;
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 dx[], size_t n) {
    rhs(c, dx);
    return fmi3OK;
}
fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 z[], size_t n) { return n ? fmi3Error : fmi3OK; }
fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n) {
    for (int i = 0; i < 3; i++) x[i] = ((R *)c)->y[i];
    return fmi3OK;
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n) {
    x[0] = 1.0, x[1] = 1e-5, x[2] = 1.0;
    return fmi3OK;
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *n) { *n = 0; return fmi3OK; }
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *n) { *n = 3; return fmi3OK; }
fmi3Status fmi3EnterStepMode(fmi3Instance c) { return fmi3Error; }
fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean no, fmi3Boolean *event,
                      fmi3Boolean *term, fmi3Boolean *early, fmi3Float64 *last) { return fmi3Error; }
