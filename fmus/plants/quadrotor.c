/* quadrotor.c: a 6-DOF quad X multirotor, the physics behind ArduPilot and PX4 SITL.
 *
 * Frames: position and velocity in local NED (x north, y east, z down; the ground is z = 0), body
 * axes FRD (x forward, y right, z down), attitude the unit quaternion q = (qw, qx, qy, qz) rotating
 * body vectors into NED (R(q)). State: p, v, q, the body rates w_b = (p, q, r) and the four motor
 * speeds w_i.
 *
 * Motors (the X layout ArduCopter and PX4 share), at arm_length d from the centre, 45 deg off the axes:
 *   1 front right (+d/sqrt2, +d/sqrt2) counter-clockwise     3 front left (+d/sqrt2, -d/sqrt2) clockwise
 *   2 rear left   (-d/sqrt2, -d/sqrt2) counter-clockwise     4 rear right (-d/sqrt2, +d/sqrt2) clockwise
 *   dw_i/dt = (sat(m_i, 0, 1) w_max - w_i) / tau_motor      (first-order lag)
 *   F_i = k_f w_i^2 along -z_b;  a counter-clockwise rotor's drag torque k_m w_i^2 yaws the body
 *   clockwise seen from above (+z_b), a clockwise one the other way.
 * Rigid body:
 *   dp/dt = v
 *   dv/dt = g e_z + (R(q) (0, 0, -sum F_i) + F_drag) / mass,  F_drag = -(drag_lin + drag_quad |v_a|) v_a,
 *           v_a = v - wind (air-relative velocity)
 *   dq/dt = q * (0, w_b) / 2
 *   dw_b/dt = I^-1 (tau - w_b x I w_b - drag_ang w_b),  tau = (sum -y_i F_i, sum x_i F_i, sum +-k_m w_i^2)
 * Co-simulation integrates classical RK4 over ceil(h / max_substep) equal substeps, inputs held, and
 * renormalises q after each substep.
 *
 * Ground contact (z = 0, no sinking, no jitter): at each substep, a vehicle at z >= 0 whose free
 * vertical acceleration points down (thrust below weight) rests: p_z = 0, v = 0, w_b = 0, roll and
 * pitch 0, the heading kept; only the motors evolve. A free substep that ends below the ground lands
 * the vehicle the same way. Resting, the specific force is (0, 0, -g) in the body (the accelerometer
 * reads -g on z).
 *
 * Sensors, each sampled at its own rate (0: at every communication point; otherwise at the first
 * communication point of each period 1/rate), holding its value in between, *_count counting the
 * samples: accelerometer (specific force + bias + N(0, accel_noise^2)), gyroscope (w_b + bias + noise),
 * magnetometer (R(q)^T (mag_n, mag_e, mag_d) + noise, gauss), barometer (ISA: p = 1013.25 (1 -
 * 2.25577e-5 h)^5.25588 hPa at h = home_alt - z, + noise; T = 15 - 0.0065 h degC), GPS (lat/lon of
 * (x, y) + noise around home on a sphere of radius 6378137 m, alt = home_alt - z + noise, NED
 * velocity + noise). Random draws, in this order at each communication point (initialisation
 * included) for each sensor due: accelerometer x, y, z and gyroscope x, y, z; magnetometer x, y, z;
 * barometer; GPS north, east, down, then velocity north, east, down.
 *
 * Faults (tunable parameters that scenario events set at a time; every default leaves the vehicle as
 * it is without them, bit for bit):
 *   motor_eff_i in [0, 1] scales motor i's thrust and drag torque (0: the motor has failed);
 *   wind_speed (m/s) from wind_from (deg clockwise from north, where it blows from) adds a steady wind
 *   (-cos, -sin) * speed to the wind inputs (exactly the inputs while the speed is 0);
 *   gust_n/e/d (m/s) add to the wind inputs; turbulence sigma (m/s) adds Dryden turbulence: per axis
 *   the first-order (MIL-F-8785C longitudinal) form, a Gauss-Markov process of variance sigma^2 and
 *   correlation length turbulence_length L at the airspeed V (at least 1 m/s), updated at each
 *   communication point, t_k -> t_k+1: x = a x + sigma sqrt(1 - a^2) n, a = exp(-V h / L), its
 *   normal draws from the disturbance stream (rng2: the sensors' noise keeps its sequence);
 *   gps_fail = 1: no GPS samples (gps_count stops, values held, gps_fix 0, else 3);
 *   gps_offset_n/e/d (m) and gps_drift_n/e/d (m/s, integrated from the time it is set) move the GPS
 *   position (a glitch: a jump or a ramp); baro_drift (m/s) integrates into the barometer's altitude;
 *   mag_offset_x/y/z (gauss, body) adds to the magnetometer (interference); the accelerometer and
 *   gyroscope biases step when set.
 * A free substep that ends below the ground is a touchdown: impact_speed is its descent speed (m/s),
 * and crash latches to 1 when it exceeds crash_speed.
 */

#define NS 17 /* x y z vx vy vz qw qx qy qz p q r w1 w2 w3 w4 */
#define EARTH_RADIUS 6378137.0
#define DEG (180.0 / 3.14159265358979323846)

static const double MOTOR_X[4] = {1.0, -1.0, 1.0, -1.0}; /* times d / sqrt(2) */
static const double MOTOR_Y[4] = {1.0, -1.0, -1.0, 1.0};
static const double MOTOR_YAW[4] = {1.0, 1.0, -1.0, -1.0}; /* counter-clockwise rotors yaw the body +z */

static double clamp01(double u) { return u < 0.0 ? 0.0 : (u > 1.0 ? 1.0 : u); }

/* the wind inputs with the steady wind of wind_speed from wind_from (the inputs alone while it is 0) */
static double wind_north(const Model *m) {
    return V(wind_speed) != 0.0 ? V(wind_n) - V(wind_speed) * cos(V(wind_from) * 0.017453292519943295) : V(wind_n);
}
static double wind_east(const Model *m) {
    return V(wind_speed) != 0.0 ? V(wind_e) - V(wind_speed) * sin(V(wind_from) * 0.017453292519943295) : V(wind_e);
}

/* n = R(q) b: a body vector in NED */
static void to_ned(const double *q, const double *b, double *n) {
    double w = q[0], x = q[1], y = q[2], z = q[3];
    n[0] = (1 - 2 * (y * y + z * z)) * b[0] + 2 * (x * y - w * z) * b[1] + 2 * (x * z + w * y) * b[2];
    n[1] = 2 * (x * y + w * z) * b[0] + (1 - 2 * (x * x + z * z)) * b[1] + 2 * (y * z - w * x) * b[2];
    n[2] = 2 * (x * z - w * y) * b[0] + 2 * (y * z + w * x) * b[1] + (1 - 2 * (x * x + y * y)) * b[2];
}

/* b = R(q)^T n: an NED vector in the body */
static void to_body(const double *q, const double *n, double *b) {
    double w = q[0], x = q[1], y = q[2], z = q[3];
    b[0] = (1 - 2 * (y * y + z * z)) * n[0] + 2 * (x * y + w * z) * n[1] + 2 * (x * z - w * y) * n[2];
    b[1] = 2 * (x * y - w * z) * n[0] + (1 - 2 * (x * x + z * z)) * n[1] + 2 * (y * z + w * x) * n[2];
    b[2] = 2 * (x * z + w * y) * n[0] + 2 * (y * z - w * x) * n[1] + (1 - 2 * (x * x + y * y)) * n[2];
}

static double heading(const double *q) {
    return atan2(2.0 * (q[0] * q[3] + q[1] * q[2]), 1.0 - 2.0 * (q[2] * q[2] + q[3] * q[3]));
}

/* the state derivative; f_body (may be NULL) gets the specific force in the body */
static void derivatives(const Model *m, const double *s, double *ds, double *f_body) {
    const double *v = s + 3, *q = s + 6, *w = s + 10, *rotor = s + 13;
    double arm = V(arm_length) / sqrt(2.0), thrust = 0.0, tau[3] = {0.0, 0.0, 0.0};
    const double cmd[4] = {V(m1), V(m2), V(m3), V(m4)};
    const double eff[4] = {V(motor_eff1), V(motor_eff2), V(motor_eff3), V(motor_eff4)};
    for (int i = 0; i < 4; i++) {
        double f = eff[i] * (V(k_f) * rotor[i] * rotor[i]);
        thrust += f;
        tau[0] -= MOTOR_Y[i] * arm * f;
        tau[1] += MOTOR_X[i] * arm * f;
        tau[2] += MOTOR_YAW[i] * (eff[i] * (V(k_m) * rotor[i] * rotor[i]));
        ds[13 + i] = (clamp01(cmd[i]) * V(w_max) - rotor[i]) / V(tau_motor);
    }
    double fb[3] = {0.0, 0.0, -thrust}, fn[3];
    to_ned(q, fb, fn);
    double va[3] = {v[0] - ((wind_north(m) + V(gust_n)) + V(turb_n)), v[1] - ((wind_east(m) + V(gust_e)) + V(turb_e)),
                    v[2] - ((V(wind_d) + V(gust_d)) + V(turb_d))};
    double speed = sqrt(va[0] * va[0] + va[1] * va[1] + va[2] * va[2]);
    double c = V(drag_lin) + V(drag_quad) * speed, mass = V(mass);
    double fa[3]; /* aerodynamic + thrust force, NED */
    for (int k = 0; k < 3; k++) {
        fa[k] = fn[k] - c * va[k];
        ds[k] = v[k];
        ds[3 + k] = fa[k] / mass;
    }
    ds[5] += V(g);
    ds[6] = 0.5 * (-q[1] * w[0] - q[2] * w[1] - q[3] * w[2]);
    ds[7] = 0.5 * (q[0] * w[0] + q[2] * w[2] - q[3] * w[1]);
    ds[8] = 0.5 * (q[0] * w[1] - q[1] * w[2] + q[3] * w[0]);
    ds[9] = 0.5 * (q[0] * w[2] + q[1] * w[1] - q[2] * w[0]);
    double I[3] = {V(Ixx), V(Iyy), V(Izz)}, Iw[3] = {I[0] * w[0], I[1] * w[1], I[2] * w[2]};
    double gyro[3] = {w[1] * Iw[2] - w[2] * Iw[1], w[2] * Iw[0] - w[0] * Iw[2], w[0] * Iw[1] - w[1] * Iw[0]};
    for (int k = 0; k < 3; k++) ds[10 + k] = (tau[k] - gyro[k] - V(drag_ang) * w[k]) / I[k];
    if (f_body) {
        double fm[3] = {fa[0] / mass, fa[1] / mass, fa[2] / mass};
        to_body(q, fm, f_body);
    }
}

/* rest on the ground: level at the current heading, no motion */
static void rest(double *s) {
    double yaw = heading(s + 6);
    s[2] = 0.0;
    for (int k = 3; k < 6; k++) s[k] = 0.0;
    s[6] = cos(0.5 * yaw);
    s[7] = 0.0;
    s[8] = 0.0;
    s[9] = sin(0.5 * yaw);
    for (int k = 10; k < 13; k++) s[k] = 0.0;
}

/* resting: at the ground and pushed into it (thrust below weight) */
static int resting(const Model *m, const double *s) {
    double ds[NS];
    if (s[2] < 0.0) return 0;
    derivatives(m, s, ds, NULL);
    return ds[5] >= 0.0;
}

static void load_state(const Model *m, double *s) {
    const double src[NS] = {V(x), V(y), V(z), V(vx), V(vy), V(vz), V(qw), V(qx), V(qy), V(qz),
                            V(p), V(q), V(r), V(w1), V(w2), V(w3), V(w4)};
    for (int k = 0; k < NS; k++) s[k] = src[k];
}

static void store_state(Model *m, const double *s) {
    V(x) = s[0]; V(y) = s[1]; V(z) = s[2];
    V(vx) = s[3]; V(vy) = s[4]; V(vz) = s[5];
    V(qw) = s[6]; V(qx) = s[7]; V(qy) = s[8]; V(qz) = s[9];
    V(p) = s[10]; V(q) = s[11]; V(r) = s[12];
    V(w1) = s[13]; V(w2) = s[14]; V(w3) = s[15]; V(w4) = s[16];
}

/* the truth outputs derived from the state: Euler angles, specific force, contact */
static void truth(Model *m, const double *s) {
    const double *q = s + 6;
    double ds[NS], f[3];
    int on = resting(m, s);
    derivatives(m, s, ds, f);
    if (on) { /* the ground holds the vehicle: the specific force is minus gravity */
        double up[3] = {0.0, 0.0, -V(g)};
        to_body(q, up, f);
    }
    V(ax) = f[0]; V(ay) = f[1]; V(az) = f[2];
    V(on_ground) = on ? 1.0 : 0.0;
    V(roll) = atan2(2.0 * (q[0] * q[1] + q[2] * q[3]), 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]));
    double sp = 2.0 * (q[0] * q[2] - q[3] * q[1]);
    V(pitch) = asin(sp > 1.0 ? 1.0 : (sp < -1.0 ? -1.0 : sp));
    V(yaw) = heading(q);
}

/* whether a sensor of `rate` samples at time t (then its next period starts); *next in periods */
static int due(double rate, double t, double *next) {
    if (rate <= 0.0) return 1;
    double k = floor(t * rate + 1e-6);
    if (k < *next) return 0;
    *next = k + 1.0;
    return 1;
}

static void sample(Model *m, double t) {
    const double q[4] = {V(qw), V(qx), V(qy), V(qz)};
    double nx = V(imu_next), nm = V(mag_next), nb = V(baro_next), ng = V(gps_next);
    if (due(V(imu_rate), t, &nx)) {
        V(accel_x) = V(ax) + V(accel_bias_x) + V(accel_noise) * rng_normal(m);
        V(accel_y) = V(ay) + V(accel_bias_y) + V(accel_noise) * rng_normal(m);
        V(accel_z) = V(az) + V(accel_bias_z) + V(accel_noise) * rng_normal(m);
        V(gyro_x) = V(p) + V(gyro_bias_x) + V(gyro_noise) * rng_normal(m);
        V(gyro_y) = V(q) + V(gyro_bias_y) + V(gyro_noise) * rng_normal(m);
        V(gyro_z) = V(r) + V(gyro_bias_z) + V(gyro_noise) * rng_normal(m);
        V(imu_count) += 1.0;
    }
    if (due(V(mag_rate), t, &nm)) {
        double earth[3] = {V(mag_n), V(mag_e), V(mag_d)}, b[3];
        to_body(q, earth, b);
        V(mag_x) = (b[0] + V(mag_offset_x)) + V(mag_noise) * rng_normal(m);
        V(mag_y) = (b[1] + V(mag_offset_y)) + V(mag_noise) * rng_normal(m);
        V(mag_z) = (b[2] + V(mag_offset_z)) + V(mag_noise) * rng_normal(m);
        V(mag_count) += 1.0;
    }
    if (due(V(baro_rate), t, &nb)) {
        double h = (V(home_alt) - V(z)) + V(baro_error);
        V(baro_pressure) = 1013.25 * pow(1.0 - 2.25577e-5 * h, 5.25588) + V(baro_noise) * rng_normal(m);
        V(baro_temp) = 15.0 - 0.0065 * h;
        V(baro_count) += 1.0;
    }
    V(gps_fix) = V(gps_fail) != 0.0 ? 0.0 : 3.0;
    if (due(V(gps_rate), t, &ng) && V(gps_fail) == 0.0) {
        double n = (V(x) + (V(gps_offset_n) + V(gps_glitch_n))) + V(gps_noise) * rng_normal(m);
        double e = (V(y) + (V(gps_offset_e) + V(gps_glitch_e))) + V(gps_noise) * rng_normal(m);
        double d = (V(z) + (V(gps_offset_d) + V(gps_glitch_d))) + V(gps_noise) * rng_normal(m);
        V(gps_lat) = V(home_lat) + n / EARTH_RADIUS * DEG;
        V(gps_lon) = V(home_lon) + e / (EARTH_RADIUS * cos(V(home_lat) / DEG)) * DEG;
        V(gps_alt) = V(home_alt) - d;
        V(gps_vn) = V(vx) + V(gps_vel_noise) * rng_normal(m);
        V(gps_ve) = V(vy) + V(gps_vel_noise) * rng_normal(m);
        V(gps_vd) = V(vz) + V(gps_vel_noise) * rng_normal(m);
        V(gps_count) += 1.0;
    }
    V(imu_next) = nx; V(mag_next) = nm; V(baro_next) = nb; V(gps_next) = ng;
}

/* the faults' own state over one step of h: turbulence (Dryden, first order), the GPS glitch ramp, the
 * barometer drift */
static void disturb(Model *m, const double *s, double h) {
    if (V(turbulence) > 0.0) {
        double wn = wind_north(m) + V(gust_n), we = wind_east(m) + V(gust_e), wd = V(wind_d) + V(gust_d);
        double va = sqrt((s[3] - wn) * (s[3] - wn) + (s[4] - we) * (s[4] - we) + (s[5] - wd) * (s[5] - wd));
        double a = exp(-(va > 1.0 ? va : 1.0) * h / V(turbulence_length)), b = V(turbulence) * sqrt(1.0 - a * a);
        V(turb_n) = a * V(turb_n) + b * rng_normal2(m);
        V(turb_e) = a * V(turb_e) + b * rng_normal2(m);
        V(turb_d) = a * V(turb_d) + b * rng_normal2(m);
    } else {
        V(turb_n) = V(turb_e) = V(turb_d) = 0.0;
    }
    V(gps_glitch_n) += V(gps_drift_n) * h;
    V(gps_glitch_e) += V(gps_drift_e) * h;
    V(gps_glitch_d) += V(gps_drift_d) * h;
    V(baro_error) += V(baro_drift) * h;
}

static int model_initialize(Model *m) {
    if (!(V(mass) > 0.0) || !(V(Ixx) > 0.0) || !(V(Iyy) > 0.0) || !(V(Izz) > 0.0) || !(V(tau_motor) > 0.0)
        || !(V(max_substep) > 0.0) || !(V(arm_length) > 0.0)) {
        model_log(m, 1, "mass, inertia, arm_length, tau_motor and max_substep must be positive");
        return MODEL_ERROR;
    }
    if (!(V(k_f) >= 0.0) || !(V(k_m) >= 0.0) || !(V(w_max) >= 0.0) || !(V(drag_lin) >= 0.0)
        || !(V(drag_quad) >= 0.0) || !(V(drag_ang) >= 0.0)) {
        model_log(m, 1, "k_f, k_m, w_max and the drag coefficients must be >= 0");
        return MODEL_ERROR;
    }
    if (!(V(accel_noise) >= 0.0) || !(V(gyro_noise) >= 0.0) || !(V(mag_noise) >= 0.0) || !(V(baro_noise) >= 0.0)
        || !(V(gps_noise) >= 0.0) || !(V(gps_vel_noise) >= 0.0) || !(V(imu_rate) >= 0.0) || !(V(mag_rate) >= 0.0)
        || !(V(baro_rate) >= 0.0) || !(V(gps_rate) >= 0.0)) {
        model_log(m, 1, "noise levels and sensor rates must be >= 0");
        return MODEL_ERROR;
    }
    if (!(V(turbulence) >= 0.0) || !(V(turbulence_length) > 0.0) || !(V(crash_speed) > 0.0)) {
        model_log(m, 1, "turbulence must be >= 0, turbulence_length and crash_speed > 0");
        return MODEL_ERROR;
    }
    V(turb_n) = V(turb_e) = V(turb_d) = 0.0;
    V(gps_glitch_n) = V(gps_glitch_e) = V(gps_glitch_d) = V(baro_error) = 0.0;
    V(crash) = V(impact_speed) = 0.0;
    double s[NS] = {0};
    s[0] = V(x0);
    s[1] = V(y0);
    s[2] = V(z0) > 0.0 ? 0.0 : V(z0);
    s[6] = cos(0.5 * V(yaw0));
    s[9] = sin(0.5 * V(yaw0));
    store_state(m, s);
    V(imu_count) = V(mag_count) = V(baro_count) = V(gps_count) = 0.0;
    V(imu_next) = V(mag_next) = V(baro_next) = V(gps_next) = 0.0;
    truth(m, s);
    sample(m, m->time);
    return MODEL_OK;
}

static int model_step(Model *m, double t, double h) {
    const double inputs[7] = {V(m1), V(m2), V(m3), V(m4), V(wind_n), V(wind_e), V(wind_d)};
    if (!all_finite(inputs, 7)) {
        model_log(m, 1, "non-finite input (motors %g %g %g %g, wind %g %g %g) at t = %g", inputs[0], inputs[1],
                  inputs[2], inputs[3], inputs[4], inputs[5], inputs[6], t);
        return MODEL_ERROR;
    }
    const double faults[4] = {V(turbulence), V(turbulence_length), V(motor_eff1) + V(motor_eff2) + V(motor_eff3)
                              + V(motor_eff4), V(gust_n) + V(gust_e) + V(gust_d)};
    if (!all_finite(faults, 4) || !(V(turbulence) >= 0.0) || !(V(turbulence_length) > 0.0)) {
        model_log(m, 1, "turbulence must be finite and >= 0, turbulence_length > 0, motor_eff and gusts finite "
                  "(at t = %g)", t);
        return MODEL_ERROR;
    }
    int n = (int)ceil(h / V(max_substep) - 1e-9);
    if (n < 1) n = 1;
    double dt = h / n, s[NS], k1[NS], k2[NS], k3[NS], k4[NS], st[NS], impact = -1.0;
    load_state(m, s);
    for (int i = 0; i < n; i++) {
        if (resting(m, s)) { /* only the motors move */
            derivatives(m, s, k1, NULL);
            for (int k = 13; k < NS; k++) { /* exact for the linear lag with the command held */
                double target = s[k] + k1[k] * V(tau_motor);
                s[k] = target + (s[k] - target) * exp(-dt / V(tau_motor));
            }
            rest(s);
            continue;
        }
        derivatives(m, s, k1, NULL);
        for (int k = 0; k < NS; k++) st[k] = s[k] + 0.5 * dt * k1[k];
        derivatives(m, st, k2, NULL);
        for (int k = 0; k < NS; k++) st[k] = s[k] + 0.5 * dt * k2[k];
        derivatives(m, st, k3, NULL);
        for (int k = 0; k < NS; k++) st[k] = s[k] + dt * k3[k];
        derivatives(m, st, k4, NULL);
        for (int k = 0; k < NS; k++) s[k] += dt / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k]);
        double qn = sqrt(s[6] * s[6] + s[7] * s[7] + s[8] * s[8] + s[9] * s[9]);
        for (int k = 6; k < 10; k++) s[k] /= qn;
        if (s[2] > 0.0) { /* touched down */
            if (s[5] > impact) impact = s[5];
            rest(s);
        }
    }
    if (!all_finite(s, NS)) {
        model_log(m, 1, "state became non-finite in the step from t = %g", t);
        return MODEL_DISCARD;
    }
    store_state(m, s);
    if (impact >= 0.0) {
        V(impact_speed) = impact;
        if (impact > V(crash_speed)) V(crash) = 1.0;
    }
    disturb(m, s, h);
    truth(m, s);
    sample(m, t + h);
    return MODEL_OK;
}
