/* stochastic.c: paper A eq. 1-2, the scalar nonlinear time-varying discrete stochastic system.
 *
 *   x[k+1] = a*x[k] + b*x[k]/(1 + x[k]^2) + c*cos(omega*k) + r[k] + G*s[k] + w[k],  w ~ N(0, Qw)
 *   y[k]   = x[k]^2/20 + v[k],                                                     v ~ N(0, Rv)
 *
 * One sample per Ts of simulation time; a doStep of h advances round(h/Ts) samples and fails with
 * fmi2Error if h is not a whole number of samples. The inputs r, s hold over the step.
 * Random draws, in this order: v[0] at initialisation; then per sample w[k], v[k+1].
 */

static int model_initialize(Model *m) {
    if (!(V(Ts) > 0.0)) {
        model_log(m, 1, "parameter Ts must be positive (got %g)", V(Ts));
        return MODEL_ERROR;
    }
    if (!(V(Qw) >= 0.0) || !(V(Rv) >= 0.0)) {
        model_log(m, 1, "noise variances Qw, Rv must be >= 0 (got %g, %g)", V(Qw), V(Rv));
        return MODEL_ERROR;
    }
    V(k) = 0;
    V(x) = V(x0);
    V(y) = V(x) * V(x) / 20.0 + sqrt(V(Rv)) * rng_normal(m);
    return MODEL_OK;
}

static int model_step(Model *m, double t, double h) {
    (void)t;
    double n = h / V(Ts);
    long samples = lround(n);
    if (samples < 1 || fabs(n - (double)samples) > 1e-9 * (n > 1.0 ? n : 1.0)) {
        model_log(m, 1, "step %g s is not a whole number of samples of Ts = %g s", h, V(Ts));
        return MODEL_ERROR;
    }
    if (!isfinite(V(r)) || !isfinite(V(s))) {
        model_log(m, 1, "non-finite input r = %g, s = %g at t = %g", V(r), V(s), t);
        return MODEL_ERROR;
    }
    for (long i = 0; i < samples; i++) {
        double x = V(x);
        double k = V(k);
        double w = sqrt(V(Qw)) * rng_normal(m);
        x = V(a) * x + V(b) * x / (1.0 + x * x) + V(c) * cos(V(omega) * k) + V(r) + V(G) * V(s) + w;
        double v = sqrt(V(Rv)) * rng_normal(m);
        if (!isfinite(x)) {
            model_log(m, 1, "state x became non-finite at sample k = %.0f", k + 1);
            return MODEL_ERROR;
        }
        V(x) = x;
        V(k) = k + 1;
        V(y) = x * x / 20.0 + v;
    }
    return MODEL_OK;
}
