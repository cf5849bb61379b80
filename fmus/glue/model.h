/* model.h: the contract between one plant's equations (fmus/plants/NAME.c) and the shared FMI glue.
 *
 * A plant's variables are declared in fmus/plants/NAME.toml; the build generates NAME_vars.h from
 * it (value references VR_<name>, N_VARIABLES, start values, types, causalities, and for plants with
 * continuous states N_STATES / STATE_VR / DERIVATIVE_VR). Every variable value lives in m->v, indexed
 * by its value reference; Integer and Boolean values are stored there as exact small doubles.
 *
 * Each plant file defines:
 *   static int model_initialize(Model *m);
 *       called when initialisation ends: check the parameters, set the state from them and compute
 *       the outputs at the start time (including the first measurement draw); MODEL_OK or
 *       MODEL_ERROR (after model_log with the reason).
 *   static int model_step(Model *m, double t, double h);
 *       advance from t to t + h (co-simulation); returns MODEL_OK, MODEL_DISCARD (the step could not
 *       be completed, the state is left at t) or MODEL_ERROR (after model_log with the reason).
 * and, when the TOML declares continuous states (model exchange is possible):
 *   static void model_derivatives(const Model *m, const double *x, double *dx);
 *       dx/dt at state vector x (in STATE_VR order) with the inputs and parameters in m->v.
 *   static void model_outputs(Model *m);
 *       the outputs from the states in m->v, noise-free (model exchange has no per-step noise).
 *
 * Random numbers: xoshiro256** (Blackman & Vigna 2018) seeded by splitmix64 from the Integer
 * parameter `seed`; uniform(0,1) = (next >> 11) * 2^-53; a standard normal is one Box-Muller draw
 * from two uniforms, sqrt(-2 ln(1 - u1)) * cos(2 pi u2) (the sine half is discarded, so every
 * normal costs exactly two uniforms and the stream position never depends on parity). A second
 * stream (rng2, seeded from seed ^ 0xD1B54A32D192ED03) serves disturbances such as turbulence, so
 * turning one on leaves the measurement noise's sequence as it was.
 */
#ifndef FMULINK_MODEL_H
#define FMULINK_MODEL_H

#include <math.h>
#include <stdint.h>
#include <stddef.h>

#define MODEL_OK 0
#define MODEL_DISCARD 1
#define MODEL_ERROR 2

#define TYPE_REAL 0
#define TYPE_INTEGER 1
#define TYPE_BOOLEAN 2

/* causality codes, as used by the glue to decide what may be set when */
#define CAUS_PARAMETER_FIXED 0
#define CAUS_PARAMETER_TUNABLE 1
#define CAUS_INPUT 2
#define CAUS_OUTPUT 3
#define CAUS_LOCAL 4

typedef struct Model {
    double v[N_VARIABLES];
    double time;
    uint64_t rng[4];
    uint64_t rng2[4]; /* a second stream, for disturbances (turbulence): drawing there leaves rng's sequence alone */
    void *glue; /* the FMI instance owning this model, for model_log */
} Model;

static void model_log(const Model *m, int is_error, const char *fmt, ...);

#define V(name) (m->v[VR_##name])

/* ---- random numbers ---------------------------------------------------------------------- */

static uint64_t rng_splitmix64(uint64_t *s) {
    uint64_t z = (*s += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

static void rng_seed(Model *m, int64_t seed) {
    uint64_t s = (uint64_t)seed;
    for (int i = 0; i < 4; i++) m->rng[i] = rng_splitmix64(&s);
    uint64_t s2 = (uint64_t)seed ^ 0xD1B54A32D192ED03ULL;
    for (int i = 0; i < 4; i++) m->rng2[i] = rng_splitmix64(&s2);
}

static inline uint64_t rng_rotl(const uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static uint64_t rng_next_of(uint64_t *s) {
    const uint64_t result = rng_rotl(s[1] * 5, 7) * 9;
    const uint64_t t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rng_rotl(s[3], 45);
    return result;
}

static uint64_t rng_next(Model *m) { return rng_next_of(m->rng); }

/* uniform on [0, 1) */
static double rng_uniform_of(uint64_t *s) { return (double)(rng_next_of(s) >> 11) * 0x1.0p-53; }
static double rng_uniform(Model *m) { return rng_uniform_of(m->rng); }

/* standard normal, one Box-Muller draw from two uniforms */
static double rng_normal_of(uint64_t *s) {
    double u1 = 1.0 - rng_uniform_of(s); /* (0, 1] so log is finite */
    double u2 = rng_uniform_of(s);
    return sqrt(-2.0 * log(u1)) * cos(6.283185307179586 * u2);
}
static double rng_normal(Model *m) { return rng_normal_of(m->rng); }
/* a standard normal from the disturbance stream */
static double rng_normal2(Model *m) { return rng_normal_of(m->rng2); }

static int all_finite(const double *x, int n) {
    for (int i = 0; i < n; i++)
        if (!isfinite(x[i])) return 0;
    return 1;
}

#endif
