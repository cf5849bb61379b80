/* two_link.c: paper B section 3, eq. 26-33: a two-link planar robot arm.
 *
 *   M(q) q'' + C(q, q') q' + G(q) = tau + d
 *   M11 = m1 lc1^2 + m2 (l1^2 + lc2^2 + 2 l1 lc2 cos q2) + I1 + I2
 *   M12 = M21 = m2 (lc2^2 + l1 lc2 cos q2) + I2,   M22 = m2 lc2^2 + I2
 *   h = -m2 l1 lc2 sin q2:  C11 = h q2', C12 = h (q1' + q2'), C21 = -h q1', C22 = 0
 *   G1 = (m1 lc1 + m2 l1) g cos q1 + m2 lc2 g cos(q1 + q2),  G2 = m2 lc2 g cos(q1 + q2)
 *
 * State x = [q1, q1', q2, q2']. Co-simulation integrates `substeps` equal substeps of forward Euler
 * (integrator = 0, the paper's scheme) or classical RK4 (integrator = 1), tau and d held over the
 * communication step; after each substep of length dt, w ~ N(0, q_w dt) is added to each joint
 * velocity. The disturbance d1, d2 ~ uniform(0, dist_amp), drawn once per communication step, acts
 * on steps that start at t > dist_start. Measurements q_meas = q + N(0, r_v) at every communication
 * point. Random draws, in order: (v1, v2) at initialisation; per step (d1, d2), then per substep
 * (w1, w2), then (v1, v2). Every draw is made even when its amplitude is zero, so the stream position
 * depends only on the step count. Model exchange is noise- and disturbance-free.
 */

static void model_derivatives(const Model *m, const double *x, double *dx) {
    double q1 = x[0], dq1 = x[1], q2 = x[2], dq2 = x[3];
    double m1 = V(m1), m2 = V(m2), l1 = V(l1), lc1 = V(lc1), lc2 = V(lc2), I1 = V(I1), I2 = V(I2), g = V(g);
    double c2 = cos(q2), s2 = sin(q2);
    double M11 = m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * c2) + I1 + I2;
    double M12 = m2 * (lc2 * lc2 + l1 * lc2 * c2) + I2;
    double M22 = m2 * lc2 * lc2 + I2;
    double h = -m2 * l1 * lc2 * s2;
    double C11 = h * dq2, C12 = h * (dq1 + dq2), C21 = -h * dq1;
    double G1 = (m1 * lc1 + m2 * l1) * g * cos(q1) + m2 * lc2 * g * cos(q1 + q2);
    double G2 = m2 * lc2 * g * cos(q1 + q2);
    double b1 = V(tau1) + V(d1) - (C11 * dq1 + C12 * dq2) - G1;
    double b2 = V(tau2) + V(d2) - (C21 * dq1) - G2;
    double det = M11 * M22 - M12 * M12;
    dx[0] = dq1;
    dx[1] = (M22 * b1 - M12 * b2) / det;
    dx[2] = dq2;
    dx[3] = (-M12 * b1 + M11 * b2) / det;
}

static void model_outputs(Model *m) {
    V(q1_meas) = V(q1);
    V(q2_meas) = V(q2);
}

static void measure(Model *m) {
    double sr = sqrt(V(r_v));
    V(q1_meas) = V(q1) + sr * rng_normal(m);
    V(q2_meas) = V(q2) + sr * rng_normal(m);
}

static int model_initialize(Model *m) {
    if (V(integrator) != 0 && V(integrator) != 1) {
        model_log(m, 1, "integrator must be 0 (Euler) or 1 (RK4), got %g", V(integrator));
        return MODEL_ERROR;
    }
    if (V(substeps) < 1) {
        model_log(m, 1, "substeps must be >= 1 (got %g)", V(substeps));
        return MODEL_ERROR;
    }
    if (!(V(q_w) >= 0.0) || !(V(r_v) >= 0.0) || !(V(dist_amp) >= 0.0)) {
        model_log(m, 1, "q_w, r_v and dist_amp must be >= 0");
        return MODEL_ERROR;
    }
    V(q1) = V(q1_0);
    V(dq1) = V(dq1_0);
    V(q2) = V(q2_0);
    V(dq2) = V(dq2_0);
    V(d1) = 0.0;
    V(d2) = 0.0;
    measure(m);
    return MODEL_OK;
}

static int model_step(Model *m, double t, double h) {
    if (!isfinite(V(tau1)) || !isfinite(V(tau2))) {
        model_log(m, 1, "non-finite torque input (tau1 = %g, tau2 = %g) at t = %g", V(tau1), V(tau2), t);
        return MODEL_ERROR;
    }
    double u1 = rng_uniform(m), u2 = rng_uniform(m);
    double active = t > V(dist_start) ? 1.0 : 0.0;
    V(d1) = active * V(dist_amp) * u1;
    V(d2) = active * V(dist_amp) * u2;
    int n = (int)V(substeps);
    double dt = h / n;
    double sw = sqrt(V(q_w) * dt);
    double x[4] = {V(q1), V(dq1), V(q2), V(dq2)};
    double k1[4], k2[4], k3[4], k4[4], xt[4];
    for (int s = 0; s < n; s++) {
        model_derivatives(m, x, k1);
        if (V(integrator) == 0) {
            for (int i = 0; i < 4; i++) x[i] = x[i] + dt * k1[i];
        } else {
            for (int i = 0; i < 4; i++) xt[i] = x[i] + 0.5 * dt * k1[i];
            model_derivatives(m, xt, k2);
            for (int i = 0; i < 4; i++) xt[i] = x[i] + 0.5 * dt * k2[i];
            model_derivatives(m, xt, k3);
            for (int i = 0; i < 4; i++) xt[i] = x[i] + dt * k3[i];
            model_derivatives(m, xt, k4);
            for (int i = 0; i < 4; i++) x[i] = x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        x[1] += sw * rng_normal(m);
        x[3] += sw * rng_normal(m);
    }
    if (!all_finite(x, 4)) {
        model_log(m, 1, "state became non-finite in the step from t = %g; a smaller step may help", t);
        return MODEL_DISCARD;
    }
    V(q1) = x[0];
    V(dq1) = x[1];
    V(q2) = x[2];
    V(dq2) = x[3];
    measure(m);
    return MODEL_OK;
}
