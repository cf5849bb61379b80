/* uav.c: paper A section 4, eq. 29: a planar UAV with bounded speed and turn rate under wind.
 *
 *   d(px)/dt  = v cos(psi) + wind_x        d(v)/dt  = (sat(v_cmd, v_min, v_max) - v) / tau_v
 *   d(py)/dt  = v sin(psi) + wind_y        d(wz)/dt = (sat(wz_cmd, -wz_max, wz_max) - wz) / tau_w
 *   d(psi)/dt = wz
 *
 * The wind is a constant drawn once per run, magnitude ~ uniform(wind_min, wind_max) and direction
 * ~ uniform(0, 2 pi) (paper: "disturbance magnitude uniform in (0.02, 0.1) m/s"), plus the inputs
 * lambda_x, lambda_y. Frame: local NED, px north, py east, psi the yaw from north toward east (so the
 * equations read as written), continuous (not wrapped); vx, vy are the ground velocity north/east. Co-simulation integrates with
 * classical RK4 over `substeps` equal substeps per communication step, inputs held; the measured
 * outputs are px, py, psi plus N(0, sigma_pos^2), N(0, sigma_pos^2), N(0, sigma_psi^2) noise at every
 * communication point. Random draws, in order: wind magnitude, wind direction, then three normals
 * (x, y, psi) at initialisation and after every step. Model exchange is noise-free.
 */

static double sat(double u, double lo, double hi) { return u < lo ? lo : (u > hi ? hi : u); }

static void model_derivatives(const Model *m, const double *x, double *dx) {
    double wx = V(wind_x), wy = V(wind_y);
    dx[0] = x[3] * cos(x[2]) + wx;
    dx[1] = x[3] * sin(x[2]) + wy;
    dx[2] = x[4];
    dx[3] = (sat(V(v_cmd), V(v_min), V(v_max)) - x[3]) / V(tau_v);
    dx[4] = (sat(V(wz_cmd), -V(wz_max), V(wz_max)) - x[4]) / V(tau_w);
}

static void update_wind(Model *m) {
    V(wind_x) = V(wind_mag) * cos(V(wind_dir)) + V(lambda_x);
    V(wind_y) = V(wind_mag) * sin(V(wind_dir)) + V(lambda_y);
}

static void ground_velocity(Model *m) {
    V(vx) = V(v) * cos(V(psi)) + V(wind_x);
    V(vy) = V(v) * sin(V(psi)) + V(wind_y);
}

static void model_outputs(Model *m) {
    update_wind(m);
    ground_velocity(m);
    V(px_meas) = V(px);
    V(py_meas) = V(py);
    V(psi_meas) = V(psi);
}

static void measure(Model *m) {
    V(px_meas) = V(px) + V(sigma_pos) * rng_normal(m);
    V(py_meas) = V(py) + V(sigma_pos) * rng_normal(m);
    V(psi_meas) = V(psi) + V(sigma_psi) * rng_normal(m);
}

static int model_initialize(Model *m) {
    if (!(V(tau_v) > 0.0) || !(V(tau_w) > 0.0)) {
        model_log(m, 1, "time constants tau_v, tau_w must be positive (got %g, %g)", V(tau_v), V(tau_w));
        return MODEL_ERROR;
    }
    if (!(V(v_max) >= V(v_min)) || !(V(wz_max) >= 0.0) || !(V(wind_max) >= V(wind_min))) {
        model_log(m, 1, "bounds must satisfy v_min <= v_max, wz_max >= 0, wind_min <= wind_max");
        return MODEL_ERROR;
    }
    if (V(substeps) < 1) {
        model_log(m, 1, "substeps must be >= 1 (got %g)", V(substeps));
        return MODEL_ERROR;
    }
    V(wind_mag) = V(wind_min) + (V(wind_max) - V(wind_min)) * rng_uniform(m);
    V(wind_dir) = 6.283185307179586 * rng_uniform(m);
    V(px) = V(px0);
    V(py) = V(py0);
    V(psi) = V(psi0);
    V(v) = 0.0;
    V(wz) = 0.0;
    update_wind(m);
    ground_velocity(m);
    measure(m);
    return MODEL_OK;
}

static int model_step(Model *m, double t, double h) {
    if (!isfinite(V(v_cmd)) || !isfinite(V(wz_cmd)) || !isfinite(V(lambda_x)) || !isfinite(V(lambda_y))) {
        model_log(m, 1, "non-finite input (v_cmd = %g, wz_cmd = %g, lambda = %g, %g) at t = %g", V(v_cmd), V(wz_cmd),
                  V(lambda_x), V(lambda_y), t);
        return MODEL_ERROR;
    }
    update_wind(m);
    int n = (int)V(substeps);
    double dt = h / n;
    double x[5] = {V(px), V(py), V(psi), V(v), V(wz)};
    double k1[5], k2[5], k3[5], k4[5], xt[5];
    for (int s = 0; s < n; s++) {
        model_derivatives(m, x, k1);
        for (int i = 0; i < 5; i++) xt[i] = x[i] + 0.5 * dt * k1[i];
        model_derivatives(m, xt, k2);
        for (int i = 0; i < 5; i++) xt[i] = x[i] + 0.5 * dt * k2[i];
        model_derivatives(m, xt, k3);
        for (int i = 0; i < 5; i++) xt[i] = x[i] + dt * k3[i];
        model_derivatives(m, xt, k4);
        for (int i = 0; i < 5; i++) x[i] = x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    if (!all_finite(x, 5)) {
        model_log(m, 1, "state became non-finite in the step from t = %g", t);
        return MODEL_DISCARD;
    }
    V(px) = x[0];
    V(py) = x[1];
    V(psi) = x[2];
    V(v) = x[3];
    V(wz) = x[4];
    ground_velocity(m);
    measure(m);
    return MODEL_OK;
}
