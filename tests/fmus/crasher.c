/* crasher: an FMI 2.0 co-simulation FMU that fails the way native code fails, chosen by its seed.
 *
 * x integrates 1 (x = t). At t >= 0.5 s, doStep with seed 3 dereferences NULL (SIGSEGV), with seed 5
 * calls abort() (SIGABRT), with seed 7 never returns (a busy loop); any other seed runs normally.
 * Value references: Real 0 x (output); Integer 0 seed (parameter).
 */
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

typedef struct { double x; int seed; } C;

#define UNUSED_STATUS(NAME, ARGS) fmi2Status NAME ARGS { return fmi2Error; }

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) { return fmi2OK; }
fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean vis, fmi2Boolean log) {
    C *c = calloc(1, sizeof(C));
    if (c) c->seed = 1;
    return c;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean a, fmi2Real b, fmi2Real t0, fmi2Boolean d, fmi2Real e) {
    return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { ((C *)c)->x = 0; return fmi2OK; }
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    for (size_t i = 0; i < n; i++) v[i] = ((C *)c)->x;
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    for (size_t i = 0; i < n; i++) v[i] = ((C *)c)->seed;
    return fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    for (size_t i = 0; i < n; i++) ((C *)c)->seed = v[i];
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real t, fmi2Real h, fmi2Boolean noSet) {
    C *c = comp;
    if (t + h >= 0.5) {
        if (c->seed == 3) *(volatile int *)0 = 1;
        if (c->seed == 5) abort();
        if (c->seed == 7) for (volatile int spin = 1; spin;) {}
    }
    c->x += h;
    return fmi2OK;
}
UNUSED_STATUS(fmi2GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]))
UNUSED_STATUS(fmi2GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]))
UNUSED_STATUS(fmi2SetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]))
UNUSED_STATUS(fmi2SetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]))
UNUSED_STATUS(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *s))
UNUSED_STATUS(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s))
UNUSED_STATUS(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *s))
UNUSED_STATUS(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *n))
UNUSED_STATUS(fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n))
UNUSED_STATUS(fmi2DeSerializeFMUstate, (fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s))
UNUSED_STATUS(fmi2GetDirectionalDerivative, (fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                             const fmi2ValueReference z[], size_t nz, const fmi2Real dv[],
                                             fmi2Real dz[]))
UNUSED_STATUS(fmi2EnterEventMode, (fmi2Component c))
UNUSED_STATUS(fmi2NewDiscreteStates, (fmi2Component c, fmi2EventInfo *info))
UNUSED_STATUS(fmi2EnterContinuousTimeMode, (fmi2Component c))
UNUSED_STATUS(fmi2CompletedIntegratorStep, (fmi2Component c, fmi2Boolean n, fmi2Boolean *e, fmi2Boolean *t))
UNUSED_STATUS(fmi2SetTime, (fmi2Component c, fmi2Real t))
UNUSED_STATUS(fmi2SetContinuousStates, (fmi2Component c, const fmi2Real x[], size_t n))
UNUSED_STATUS(fmi2GetDerivatives, (fmi2Component c, fmi2Real dx[], size_t n))
UNUSED_STATUS(fmi2GetEventIndicators, (fmi2Component c, fmi2Real z[], size_t n))
UNUSED_STATUS(fmi2GetContinuousStates, (fmi2Component c, fmi2Real x[], size_t n))
UNUSED_STATUS(fmi2GetNominalsOfContinuousStates, (fmi2Component c, fmi2Real x[], size_t n))
UNUSED_STATUS(fmi2SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                            const fmi2Integer o[], const fmi2Real v[]))
UNUSED_STATUS(fmi2GetRealOutputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                             const fmi2Integer o[], fmi2Real v[]))
UNUSED_STATUS(fmi2CancelStep, (fmi2Component c))
UNUSED_STATUS(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Status *v))
UNUSED_STATUS(fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Real *v))
UNUSED_STATUS(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Integer *v))
UNUSED_STATUS(fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v))
UNUSED_STATUS(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind s, fmi2String *v))
