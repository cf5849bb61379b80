/* lag.c: the `lag` bench FMU (bench/fmus/lag.toml): y' = (u - y) / tau with u held over the step,
 * integrated exactly: y(t + h) = u + (y(t) - u) exp(-h / tau). */

static int model_initialize(Model *m) {
    if (!(V(tau) > 0.0)) {
        model_log(m, 1, "parameter tau must be positive (got %g)", V(tau));
        return MODEL_ERROR;
    }
    V(y) = V(y0);
    return MODEL_OK;
}

static int model_step(Model *m, double t, double h) {
    if (!isfinite(V(u))) {
        model_log(m, 1, "non-finite input u = %g at t = %g", V(u), t);
        return MODEL_ERROR;
    }
    V(y) = V(u) + (V(y) - V(u)) * exp(-h / V(tau));
    return MODEL_OK;
}
