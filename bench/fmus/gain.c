/* gain.c: the `gain` bench FMU (bench/fmus/gain.toml): y = k u + g w + b, the output of the input held over the
 * step (direct feedthrough: ModelStructure declares y's dependency on u and w). */

static int model_initialize(Model *m) {
    V(y) = V(k) * V(u) + V(g) * V(w) + V(b);
    return MODEL_OK;
}

static int model_step(Model *m, double t, double h) {
    (void)t, (void)h;
    V(y) = V(k) * V(u) + V(g) * V(w) + V(b);
    return MODEL_OK;
}
