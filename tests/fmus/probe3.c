/* probe3: an FMI 3.0 FMU (co-simulation and model exchange) written for the conformance tests.
 *
 * Every FMI 3.0 numeric type as an output, arrays, a time event, resources and a termination request:
 * state x with der(x) = -x + u; a tick counter n that counts the time events at multiples of 0.1 s
 * (co-simulation: at the end of each doStep that reaches one); outputs derived from x and n in every
 * type: Float32, Float64, Int8..UInt64, Boolean, Enumeration, a Float64 array [3] and an Int32 array
 * [2, 2]. resources/config.txt holds "stop_at" (termination requested when time reaches it: doStep's
 * terminateSimulation in co-simulation, fmi3UpdateDiscreteStates' in model exchange at that tick).
 *
 * Value references: 0 time, 1 x, 2 der(x), 3 u, 4 f32, 5 i8, 6 u8, 7 i16, 8 u16, 9 i32, 10 u32, 11 i64,
 * 12 u64, 13 flag, 14 level (Enumeration), 15 arr (Float64[3]), 16 mat (Int32[2,2]), 17 n (Int32).
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"

typedef struct {
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
    int me;
    double time, x, u, stop_at, next_tick;
    int n, terminate;
} P;

static void logm(P *p, fmi3Status st, const char *msg) {
    if (p && p->log) p->log(p->env, st, st == fmi3OK ? "logAll" : "logStatusError", msg);
}

static void tick(P *p) {
    while (p->time >= p->next_tick - 1e-9) {
        p->n += 1;
        p->next_tick = 0.1 * (p->n + 1);
    }
    if (p->time >= p->stop_at - 1e-9) p->terminate = 1;
}

static P *make(fmi3String token, fmi3String resources, fmi3InstanceEnvironment env, fmi3LogMessageCallback log, int me) {
    P *p = calloc(1, sizeof(P));
    if (!p) return NULL;
    p->env = env, p->log = log, p->me = me;
    p->x = 1.0, p->stop_at = 1e9, p->next_tick = 0.1;
    char path[4096];
    snprintf(path, sizeof path, "%sconfig.txt", resources ? resources : "");
    FILE *f = fopen(path, "r");
    if (!f || fscanf(f, "%lf", &p->stop_at) != 1) {
        logm(p, fmi3Error, "cannot read resources/config.txt");
        if (f) fclose(f);
        free(p);
        return NULL;
    }
    fclose(f);
    return p;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean vis,
                                          fmi3Boolean logging, fmi3InstanceEnvironment env, fmi3LogMessageCallback log) {
    return make(token, res, env, log, 1);
}
fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean vis,
                                         fmi3Boolean logging, fmi3Boolean eventMode, fmi3Boolean early,
                                         const fmi3ValueReference req[], size_t nreq, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback upd) {
    return make(token, res, env, log, 0);
}
void fmi3FreeInstance(fmi3Instance c) { free(c); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean td, fmi3Float64 tol, fmi3Float64 t0, fmi3Boolean sd,
                                       fmi3Float64 t1) {
    ((P *)c)->time = t0;
    return fmi3OK;
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3EnterEventMode(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c) {
    P *p = c;
    p->time = 0, p->x = 1.0, p->u = 0, p->n = 0, p->terminate = 0, p->next_tick = 0.1;
    return fmi3OK;
}

/* one value per reference, arrays flattened: the getters walk vr[] and write nValues values */
static int fill(P *p, fmi3ValueReference vr, double *out) {
    int n = p->n;
    switch (vr) {
    case 0: out[0] = p->time; return 1;
    case 1: out[0] = p->x; return 1;
    case 2: out[0] = -p->x + p->u; return 1;
    case 3: out[0] = p->u; return 1;
    case 4: out[0] = (float)(p->x * 1.1); return 1;
    case 5: out[0] = -n; return 1;
    case 6: out[0] = 200 + n; return 1;
    case 7: out[0] = -300 * n; return 1;
    case 8: out[0] = 60000 + n; return 1;
    case 9: out[0] = -100000 * n; return 1;
    case 10: out[0] = 4000000000.0 + n; return 1;
    case 11: out[0] = -1e12 * n; return 1;
    case 12: out[0] = 1e15 + n; return 1;
    case 13: out[0] = n % 2; return 1;
    case 14: out[0] = 1 + n % 3; return 1;
    case 15: out[0] = p->x, out[1] = 2 * p->x, out[2] = 3 * p->x; return 3;
    case 16: out[0] = n, out[1] = n + 1, out[2] = n + 2, out[3] = n + 3; return 4;
    case 17: out[0] = n; return 1;
    }
    return 0;
}

#define GETTER(NAME, T)                                                                                        \
    fmi3Status NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, T v[], size_t nv) {             \
        size_t k = 0;                                                                                          \
        for (size_t i = 0; i < nvr; i++) {                                                                     \
            double buf[4];                                                                                     \
            int m = fill(c, vr[i], buf);                                                                       \
            if (!m || k + m > nv) { logm(c, fmi3Error, #NAME ": bad value reference or size"); return fmi3Error; } \
            for (int j = 0; j < m; j++) v[k++] = (T)buf[j];                                                    \
        }                                                                                                      \
        return fmi3OK;                                                                                         \
    }
GETTER(fmi3GetFloat32, fmi3Float32)
GETTER(fmi3GetFloat64, fmi3Float64)
GETTER(fmi3GetInt8, fmi3Int8)
GETTER(fmi3GetUInt8, fmi3UInt8)
GETTER(fmi3GetInt16, fmi3Int16)
GETTER(fmi3GetUInt16, fmi3UInt16)
GETTER(fmi3GetInt32, fmi3Int32)
GETTER(fmi3GetUInt32, fmi3UInt32)
GETTER(fmi3GetInt64, fmi3Int64)
GETTER(fmi3GetUInt64, fmi3UInt64)
GETTER(fmi3GetBoolean, fmi3Boolean)

fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 v[], size_t nv) {
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == 3) ((P *)c)->u = v[i];
        else if (vr[i] == 1) ((P *)c)->x = v[i];
        else return fmi3Error;
    }
    return fmi3OK;
}

#include "fmi3_unused.h"

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *need, fmi3Boolean *term, fmi3Boolean *nom,
                                    fmi3Boolean *val, fmi3Boolean *defined, fmi3Float64 *next) {
    P *p = c;
    tick(p);
    *need = fmi3False, *nom = fmi3False, *val = fmi3False;
    *term = p->terminate;
    *defined = fmi3True;
    *next = p->next_tick;
    return fmi3OK;
}
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean no, fmi3Boolean *enter, fmi3Boolean *term) {
    *enter = fmi3False, *term = fmi3False;
    return fmi3OK;
}
fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 t) { ((P *)c)->time = t; return fmi3OK; }
fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t n) { ((P *)c)->x = x[0]; return fmi3OK; }
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 dx[], size_t n) {
    dx[0] = -((P *)c)->x + ((P *)c)->u;
    return fmi3OK;
}
fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 z[], size_t n) { return n ? fmi3Error : fmi3OK; }
fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n) { x[0] = ((P *)c)->x; return fmi3OK; }
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n) { x[0] = 1.0; return fmi3OK; }
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *n) { *n = 0; return fmi3OK; }
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *n) { *n = 1; return fmi3OK; }
fmi3Status fmi3EnterStepMode(fmi3Instance c) { return fmi3OK; }

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean no, fmi3Boolean *event,
                      fmi3Boolean *term, fmi3Boolean *early, fmi3Float64 *last) {
    P *p = c;
    p->x += h * (-p->x + p->u);
    p->time = t + h;
    tick(p);
    *event = fmi3False, *early = fmi3False;
    *term = p->terminate;
    *last = p->time;
    return fmi3OK;
}
