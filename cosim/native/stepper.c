/* stepper.c: the master's base step (cosim/master.py) compiled, for stretches with no Python in them.
 *
 * fmulink_run steps base steps k0 .. k_end-1 exactly as cosim.master.Session.step does, calling each
 * co-simulation FMU's own C functions through their pointers (resolved by cosim.plant.Plant.native):
 *   1. connections: *link_dst[i] = *link_src[i] (each source output into its destination input), the links
 *      up to units[j].links_before copied just before unit j steps: under Jacobi every unit's
 *      links_before is n_links (all at t_k, before the first), under Gauss-Seidel each unit's own come
 *      just before it (cosim.ordering);
 *   2. every plant due at t_k: set its inputs (fmi2SetReal / fmi3SetFloat64), step it (fmi2DoStep /
 *      fmi3DoStep from t_k over its step, every * h), and at its own communication points read its
 *      outputs (fmi2GetReal / fmi3GetFloat64); a plant with every = 1 does all three each base step;
 *   3. the recorded values rec[j] = *rec_src[j] and the time t_k+1 are appended to the block.
 * Times are computed as the Python loop computes them (t = (double)t_ns / 1e9, integer nanoseconds),
 * so every FMU sees the same arguments and the results are bit for bit the same.
 *
 * fmulink_unit_step is step 2 alone for one unit: a one-plant session's whole base step in one call from
 * Python (cosim.stepper.unit_step), where three calls through ctypes cost three times as much.
 *
 * It returns to Python (which applies events, feeds the observers, builds the error) when:
 *   FMULINK_DONE   k_end is reached;
 *   FMULINK_BLOCK  the block holds max_rows samples or spans max_span_ns of simulated time (the
 *                  recorder's no-data-loss rule), with step k_out - 1 complete;
 *   FMULINK_FAILED a call returned worse than fmi2Warning, or fmi3DoStep asked to terminate: *fail
 *                  names the unit and the call; the units before it completed step k_out, the rest
 *                  did not start it (Python decides termination vs error, as the Python loop does).
 */
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define FMULINK_DONE 0
#define FMULINK_BLOCK 1
#define FMULINK_FAILED 2

#define CALL_SET 0
#define CALL_STEP 1
#define CALL_GET 2

typedef int (*set2_f)(void *, const uint32_t *, size_t, const double *);
typedef int (*get2_f)(void *, const uint32_t *, size_t, double *);
typedef int (*step2_f)(void *, double, double, int);
typedef int (*set3_f)(void *, const uint32_t *, size_t, const double *, size_t);
typedef int (*get3_f)(void *, const uint32_t *, size_t, double *, size_t);
typedef int (*step3_f)(void *, double, double, bool, bool *, bool *, bool *, double *);

/* outputs that are not scalar Reals, read with their type's getter into scratch, then stored in y as
 * doubles exactly as the Python loop stores FMPy's values (Booleans as 0/1, FMI 2.0 fmi2Boolean as its int) */
enum { T_FLOAT64, T_FLOAT32, T_INT8, T_UINT8, T_INT16, T_UINT16, T_INT32, T_UINT32, T_INT64, T_UINT64, T_BOOL };

typedef struct { /* cosim.stepper._Group */
    int64_t type;
    void *get;
    int64_t nvr;
    const uint32_t *vr;
    int64_t n; /* values (array elements included) */
    const int64_t *idx; /* where each value goes in y */
    void *scratch;      /* n values of the type */
} Group;

typedef struct { /* one plant: cosim.stepper._Unit mirrors this layout */
    int64_t fmi3, every;
    void *instance, *set, *step, *get;
    int64_t nu, ny;
    const uint32_t *u_vr;
    const double *u;
    const uint32_t *y_vr;
    double *y;        /* the scalar Real outputs */
    double *y_all;    /* every output slot (y is y_all when every output is a scalar Real) */
    const int64_t *real_idx; /* where each scalar Real goes in y_all; NULL when y is y_all */
    int64_t n_groups; /* the other outputs, by type */
    const Group *groups;
    int64_t links_before; /* the links [0, links_before) are copied before this unit steps (step 1) */
} Unit;

typedef struct { /* what failed: cosim.stepper._Failure */
    int64_t unit, call, status, group; /* group: which typed getter failed (call CALL_GET), else -1 */
    int64_t terminate, early; /* FMI 3.0 doStep's terminateSimulation, earlyReturn */
    double last;              /* FMI 3.0 doStep's lastSuccessfulTime */
} Failure;

static int set_inputs(const Unit *p) {
    if (!p->nu) return 0;
    return p->fmi3 ? ((set3_f)p->set)(p->instance, p->u_vr, (size_t)p->nu, p->u, (size_t)p->nu)
                   : ((set2_f)p->set)(p->instance, p->u_vr, (size_t)p->nu, p->u);
}

#define STORE(T)                                                                          \
    for (int64_t i = 0; i < g->n; i++) y[g->idx[i]] = (double)((const T *)g->scratch)[i]; \
    break

typedef int (*get2_any_f)(void *, const uint32_t *, size_t, void *);
typedef int (*get3_any_f)(void *, const uint32_t *, size_t, void *, size_t);

/* the outputs into y_all, in Plant.step's order (the Reals, then each typed group); 0 or the failing
 * status, with *group the failing typed getter (-1: the Reals) */
static int get_outputs(const Unit *p, int64_t *group) {
    *group = -1;
    double *y = p->y_all;
    if (p->ny) {
        int st = p->fmi3 ? ((get3_f)p->get)(p->instance, p->y_vr, (size_t)p->ny, p->y, (size_t)p->ny)
                         : ((get2_f)p->get)(p->instance, p->y_vr, (size_t)p->ny, p->y);
        if (st > 1) return st;
        if (p->real_idx)
            for (int64_t i = 0; i < p->ny; i++) y[p->real_idx[i]] = p->y[i];
    }
    for (int64_t j = 0; j < p->n_groups; j++) {
        const Group *g = &p->groups[j];
        int st = p->fmi3 ? ((get3_any_f)g->get)(p->instance, g->vr, (size_t)g->nvr, g->scratch, (size_t)g->n)
                         : ((get2_any_f)g->get)(p->instance, g->vr, (size_t)g->nvr, g->scratch);
        if (st > 1) {
            *group = j;
            return st;
        }
        switch (g->type) {
        case T_FLOAT64: STORE(double);
        case T_FLOAT32: STORE(float);
        case T_INT8: STORE(int8_t);
        case T_UINT8: STORE(uint8_t);
        case T_INT16: STORE(int16_t);
        case T_UINT16: STORE(uint16_t);
        case T_INT32: STORE(int32_t);
        case T_UINT32: STORE(uint32_t);
        case T_INT64: STORE(int64_t);
        case T_UINT64: STORE(uint64_t);
        case T_BOOL: STORE(bool);
        }
    }
    return 0;
}

/* 0 when the step went through, else the failure filled in */
static int do_step(const Unit *p, double t, double h, Failure *fail) {
    if (!p->fmi3) {
        int st = ((step2_f)p->step)(p->instance, t, h, 0);
        if (st > 1) {
            fail->status = st;
            return 1;
        }
        return 0;
    }
    bool event = false, terminate = false, early = false;
    double last = 0.0;
    int st = ((step3_f)p->step)(p->instance, t, h, false, &event, &terminate, &early, &last);
    if (st > 1 || (st <= 1 && terminate)) {
        fail->status = st > 1 ? st : 2; /* a termination request reads as fmi2Discard, as in Plant */
        fail->terminate = st <= 1 && terminate;
        fail->early = early;
        fail->last = last;
        return 1;
    }
    return 0;
}

/* one unit's whole base step, as Plant.step takes it (set, step, get): 0, or 1 with *fail filled in
 * (its call, status and typed getter; its unit 0) */
int fmulink_unit_step(const Unit *p, double t, double h, Failure *fail) {
    int st;
    if ((st = set_inputs(p)) > 1) {
        fail->call = CALL_SET, fail->status = st;
        return 1;
    }
    if (do_step(p, t, h, fail)) {
        fail->call = CALL_STEP;
        return 1;
    }
    if ((st = get_outputs(p, &fail->group)) > 1) {
        fail->call = CALL_GET, fail->status = st;
        return 1;
    }
    return 0;
}

int fmulink_run(const Unit *units, int64_t n_units, double *const *link_dst, const double *const *link_src,
                int64_t n_links, const double *const *rec_src, int64_t n_rec, int64_t start_ns, int64_t step_ns,
                int64_t k0, int64_t k_end, int64_t *times, double *rows, int64_t max_rows, int64_t max_span_ns,
                int64_t *k_out, int64_t *rows_out, Failure *fail) {
    int64_t n = 0;
    const double h = (double)step_ns / 1e9;
    for (int64_t k = k0; k < k_end; k++) {
        const int64_t t_ns = start_ns + k * step_ns;
        const double t = (double)t_ns / 1e9;
        int64_t copied = 0;
        for (int64_t j = 0; j < n_units; j++) {
            const Unit *p = &units[j];
            int st;
            for (; copied < p->links_before && copied < n_links; copied++) *link_dst[copied] = *link_src[copied];
            if (p->every == 1) {
                if ((st = set_inputs(p)) > 1) goto set_failed;
                if (do_step(p, t, h, fail)) goto step_failed;
                if ((st = get_outputs(p, &fail->group)) > 1) goto get_failed;
                continue;
            }
            if (k % p->every == 0) {
                if ((st = set_inputs(p)) > 1) goto set_failed;
                if (do_step(p, t, (double)(p->every * step_ns) / 1e9, fail)) goto step_failed;
            }
            if ((k + 1) % p->every == 0 && (st = get_outputs(p, &fail->group)) > 1) goto get_failed;
            continue;
        set_failed:
            fail->call = CALL_SET, fail->status = st;
            goto failed;
        step_failed:
            fail->call = CALL_STEP;
            goto failed;
        get_failed:
            fail->call = CALL_GET, fail->status = st;
        failed:
            fail->unit = j;
            *k_out = k;
            *rows_out = n;
            return FMULINK_FAILED;
        }
        double *row = rows + n * n_rec;
        for (int64_t c = 0; c < n_rec; c++) row[c] = *rec_src[c];
        times[n++] = t_ns + step_ns;
        if (n == max_rows || t_ns + step_ns - times[0] >= max_span_ns) {
            *k_out = k + 1;
            *rows_out = n;
            return FMULINK_BLOCK;
        }
    }
    *k_out = k_end;
    *rows_out = n;
    return FMULINK_DONE;
}
