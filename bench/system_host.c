/* system_host.c: the floor of `python -m bench system`: a plain C co-simulation host.
 *
 * It loads the same FMI 2.0 co-simulation binaries the other hosts step (dlopen), instantiates and
 * initialises each with the same start values, and runs the same fixed-step Jacobi loop as fmulink's
 * master (cosim/master.py): each step copies every connection's source output at t_k into its
 * destination input, then each FMU sets its inputs (fmi2SetReal), steps (fmi2DoStep from t_k) and
 * reads its outputs (one fmi2GetReal, one fmi2GetInteger), and the recorded row (every output)
 * goes into a preallocated buffer. Only the loop is timed. The recording is written to a file so
 * that the benchmark can check it equals fmulink's, value for value.
 *
 * Usage: system_host CONFIG OUT.bin; CONFIG is written by bench/system.py:
 *   steps K step_ns H start_ns T0
 *   units N
 *   then per unit:  unit SO_PATH GUID RESOURCE_URI NAME
 *                   reals n (vr value)*   ints n (vr value)*   inputs n vr*
 *                   outputs n (kind vr)*   (kind 0: Real, 1: Integer)
 *   connections M   then M lines: SRC_UNIT SRC_OUTPUT DST_UNIT DST_INPUT
 * Prints "loop_s SECONDS" and writes (K + 1) rows of doubles, every unit's outputs in order.
 */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2Functions.h"

typedef struct {
    fmi2Component c;
    fmi2SetRealTYPE *set_real;
    fmi2GetRealTYPE *get_real;
    fmi2GetIntegerTYPE *get_integer;
    fmi2DoStepTYPE *do_step;
    size_t nu, nr, ni, ny;
    fmi2ValueReference *u_vr, *r_vr, *i_vr;
    double *u, *r;
    int *iv;
    size_t *r_at, *i_at; /* where each Real / Integer output goes in the row */
    size_t row0;         /* this unit's first column */
} Unit;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status st, fmi2String cat, fmi2String msg, ...) {
    (void)env, (void)cat;
    if (st < fmi2Error) return;
    va_list ap;
    va_start(ap, msg);
    fprintf(stderr, "%s: ", name);
    vfprintf(stderr, msg, ap);
    fputc('\n', stderr);
    va_end(ap);
}

static void die(const char *what, const char *detail) {
    fprintf(stderr, "system_host: %s%s%s\n", what, detail ? ": " : "", detail ? detail : "");
    exit(2);
}

static void *sym(void *lib, const char *name) {
    void *f = dlsym(lib, name);
    if (!f) die("missing symbol", name);
    return f;
}

static void expect(FILE *f, const char *word) {
    char got[64];
    if (fscanf(f, "%63s", got) != 1 || strcmp(got, word)) die("config: expected", word);
}

static size_t count(FILE *f, const char *word) {
    size_t n;
    expect(f, word);
    if (fscanf(f, "%zu", &n) != 1) die("config: a count after", word);
    return n;
}

int main(int argc, char **argv) {
    if (argc != 3) die("usage: system_host CONFIG OUT.bin", NULL);
    FILE *f = fopen(argv[1], "r");
    if (!f) die("cannot open", argv[1]);
    long long steps, step_ns, start_ns;
    if (fscanf(f, " steps %lld step_ns %lld start_ns %lld", &steps, &step_ns, &start_ns) != 3) die("config: header", NULL);
    size_t n_units = count(f, "units");
    Unit *units = calloc(n_units, sizeof(Unit));
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    size_t n_cols = 0;
    for (size_t j = 0; j < n_units; j++) {
        Unit *p = &units[j];
        char so[4096], guid[256], uri[4096], name[256];
        expect(f, "unit");
        if (fscanf(f, "%4095s %255s %4095s %255s", so, guid, uri, name) != 4) die("config: unit line", NULL);
        void *lib = dlopen(so, RTLD_NOW | RTLD_LOCAL);
        if (!lib) die("dlopen", dlerror());
        fmi2InstantiateTYPE *inst = (fmi2InstantiateTYPE *)sym(lib, "fmi2Instantiate");
        p->set_real = (fmi2SetRealTYPE *)sym(lib, "fmi2SetReal");
        p->get_real = (fmi2GetRealTYPE *)sym(lib, "fmi2GetReal");
        p->get_integer = (fmi2GetIntegerTYPE *)sym(lib, "fmi2GetInteger");
        p->do_step = (fmi2DoStepTYPE *)sym(lib, "fmi2DoStep");
        fmi2SetIntegerTYPE *set_integer = (fmi2SetIntegerTYPE *)sym(lib, "fmi2SetInteger");
        p->c = inst(name, fmi2CoSimulation, guid, uri, &cb, fmi2False, fmi2False);
        if (!p->c) die("fmi2Instantiate failed", name);
        double t0 = (double)start_ns / 1e9;
        if (((fmi2SetupExperimentTYPE *)sym(lib, "fmi2SetupExperiment"))(p->c, fmi2False, 0.0, t0, fmi2True,
                                                                           t0 + (double)(steps * step_ns) / 1e9) > fmi2Warning)
            die("fmi2SetupExperiment failed", name);
        size_t n = count(f, "reals");
        for (size_t i = 0; i < n; i++) {
            fmi2ValueReference vr;
            double v;
            if (fscanf(f, "%u %lf", &vr, &v) != 2 || p->set_real(p->c, &vr, 1, &v) > fmi2Warning) die("start Real", name);
        }
        n = count(f, "ints");
        for (size_t i = 0; i < n; i++) {
            fmi2ValueReference vr;
            int v;
            if (fscanf(f, "%u %d", &vr, &v) != 2 || set_integer(p->c, &vr, 1, &v) > fmi2Warning) die("start Integer", name);
        }
        p->nu = count(f, "inputs");
        p->u_vr = calloc(p->nu + 1, sizeof(fmi2ValueReference));
        p->u = calloc(p->nu + 1, sizeof(double));
        for (size_t i = 0; i < p->nu; i++)
            if (fscanf(f, "%u", &p->u_vr[i]) != 1) die("config: input", name);
        p->ny = count(f, "outputs");
        p->r_vr = calloc(p->ny + 1, sizeof(fmi2ValueReference));
        p->i_vr = calloc(p->ny + 1, sizeof(fmi2ValueReference));
        p->r = calloc(p->ny + 1, sizeof(double));
        p->iv = calloc(p->ny + 1, sizeof(int));
        p->r_at = calloc(p->ny + 1, sizeof(size_t));
        p->i_at = calloc(p->ny + 1, sizeof(size_t));
        p->row0 = n_cols;
        for (size_t i = 0; i < p->ny; i++) {
            int kind;
            fmi2ValueReference vr;
            if (fscanf(f, "%d %u", &kind, &vr) != 2) die("config: output", name);
            if (kind == 0) p->r_vr[p->nr] = vr, p->r_at[p->nr++] = n_cols + i;
            else p->i_vr[p->ni] = vr, p->i_at[p->ni++] = n_cols + i;
        }
        n_cols += p->ny;
        if (((fmi2EnterInitializationModeTYPE *)sym(lib, "fmi2EnterInitializationMode"))(p->c) > fmi2Warning ||
            ((fmi2ExitInitializationModeTYPE *)sym(lib, "fmi2ExitInitializationMode"))(p->c) > fmi2Warning)
            die("initialisation failed", name);
    }
    size_t n_conn = count(f, "connections");
    double **dst = calloc(n_conn + 1, sizeof(double *));
    double *rows = malloc(sizeof(double) * n_cols * (size_t)(steps + 1));
    if (!rows) die("out of memory for the recording", NULL);
    size_t (*conn)[4] = calloc(n_conn + 1, sizeof *conn);
    for (size_t i = 0; i < n_conn; i++)
        if (fscanf(f, "%zu %zu %zu %zu", &conn[i][0], &conn[i][1], &conn[i][2], &conn[i][3]) != 4) die("connection", NULL);
    fclose(f);

    /* the initial outputs (after initialisation) are row 0; a connection's source is that output's place
     * in the current row, so the exchange reads what the last step wrote */
    double *row = rows;
    for (size_t j = 0; j < n_units; j++) {
        Unit *p = &units[j];
        if ((p->nr && p->get_real(p->c, p->r_vr, p->nr, p->r) > fmi2Warning) ||
            (p->ni && p->get_integer(p->c, p->i_vr, p->ni, p->iv) > fmi2Warning))
            die("reading the initial outputs failed", NULL);
        for (size_t i = 0; i < p->nr; i++) row[p->r_at[i]] = p->r[i];
        for (size_t i = 0; i < p->ni; i++) row[p->i_at[i]] = (double)p->iv[i];
    }
    for (size_t i = 0; i < n_conn; i++) dst[i] = &units[conn[i][2]].u[conn[i][3]];
    const double h = (double)step_ns / 1e9;
    struct timespec a, b;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (long long k = 0; k < steps; k++) {
        const double t = (double)(start_ns + k * step_ns) / 1e9;
        for (size_t i = 0; i < n_conn; i++) *dst[i] = row[units[conn[i][0]].row0 + conn[i][1]];
        double *next = row + n_cols;
        for (size_t j = 0; j < n_units; j++) {
            Unit *p = &units[j];
            if ((p->nu && p->set_real(p->c, p->u_vr, p->nu, p->u) > fmi2Warning) ||
                p->do_step(p->c, t, h, fmi2False) > fmi2Warning ||
                (p->nr && p->get_real(p->c, p->r_vr, p->nr, p->r) > fmi2Warning) ||
                (p->ni && p->get_integer(p->c, p->i_vr, p->ni, p->iv) > fmi2Warning)) {
                fprintf(stderr, "system_host: unit %zu failed at step %lld\n", j, k);
                return 2;
            }
            for (size_t i = 0; i < p->nr; i++) next[p->r_at[i]] = p->r[i];
            for (size_t i = 0; i < p->ni; i++) next[p->i_at[i]] = (double)p->iv[i];
        }
        row = next;
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    printf("loop_s %.9f\n", (double)(b.tv_sec - a.tv_sec) + (double)(b.tv_nsec - a.tv_nsec) / 1e9);
    FILE *out = fopen(argv[2], "wb");
    if (!out || fwrite(rows, sizeof(double) * n_cols, (size_t)(steps + 1), out) != (size_t)(steps + 1)) die("writing", argv[2]);
    fclose(out);
    return 0;
}
