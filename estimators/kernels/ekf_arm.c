/* ekf_arm.c: B independent extended Kalman filters for the two-link arm over one recorded run.
 *
 * The same filter as estimators.EKF on estimators.arm.two_link_model (n = 4 states [q1, q1', q2, q2'],
 * or n = 6 with the lumped torque disturbance [d1, d2] as a random walk added to tau; forward Euler
 * at dt on the nominal model, measurement [q1, q2]): predict x = f(x, tau), P = F P F^T + Q with F
 * by central differences (step 1e-6 max(1, |x_i|), as estimators.models), then the Joseph-form
 * update with z, both covariances symmetrised. Filter b has its own diagonal Q (q[n b .. n b + n-1])
 * and R (r[2b], r[2b+1]). Used for noise tuning (estimators.tuning), where the
 * fitness of thousands of (Q, R) candidates is the position MSE of such a filter over a run.
 *
 * Data: tau (T x 2) applied over step k, z ((T+1) x 2) measured at sample k (z[0] before the first
 * step), truth ((T+1) x 2) the true angles. Outputs: mse[b] = mean over samples and both joints of
 * (q_hat - q)^2; status[b] = 0, or k + 1 when sample k produced a non-finite value or a singular
 * innovation covariance (the filter stops there and mse[b] is NaN). xhat, if not NULL, receives
 * every filter's estimates (B x (T+1) x n).
 */
#include <math.h>
#include <stddef.h>

typedef struct { double m1, m2, l1, lc1, lc2, I1, I2, g; } Arm;

static void accel(const Arm *p, const double *x, double tau1, double tau2, double *a) {
    double q1 = x[0], dq1 = x[1], q2 = x[2], dq2 = x[3];
    double c2 = cos(q2), s2 = sin(q2), c1 = cos(q1), c12 = cos(q1 + q2);
    double M11 = p->m1 * p->lc1 * p->lc1 + p->m2 * (p->l1 * p->l1 + p->lc2 * p->lc2 + 2.0 * p->l1 * p->lc2 * c2)
                 + p->I1 + p->I2;
    double M12 = p->m2 * (p->lc2 * p->lc2 + p->l1 * p->lc2 * c2) + p->I2;
    double M22 = p->m2 * p->lc2 * p->lc2 + p->I2;
    double h = -p->m2 * p->l1 * p->lc2 * s2;
    double G1 = (p->m1 * p->lc1 + p->m2 * p->l1) * p->g * c1 + p->m2 * p->lc2 * p->g * c12;
    double G2 = p->m2 * p->lc2 * p->g * c12;
    double b1 = tau1 - (h * dq2 * dq1 + h * (dq1 + dq2) * dq2) - G1;
    double b2 = tau2 - (-h * dq1 * dq1) - G2;
    double det = M11 * M22 - M12 * M12;
    a[0] = (M22 * b1 - M12 * b2) / det;
    a[1] = (-M12 * b1 + M11 * b2) / det;
}

#define NMAX 6

static void step(const Arm *p, int n, double dt, const double *x, double tau1, double tau2, double *y) {
    double a[2];
    if (n == 6) {
        tau1 += x[4];
        tau2 += x[5];
        y[4] = x[4];
        y[5] = x[5];
    }
    accel(p, x, tau1, tau2, a);
    y[0] = x[0] + dt * x[1];
    y[1] = x[1] + dt * a[0];
    y[2] = x[2] + dt * x[3];
    y[3] = x[3] + dt * a[1];
}

static int finite_n(const double *v, int n) {
    for (int i = 0; i < n; i++)
        if (!isfinite(v[i])) return 0;
    return 1;
}

/* one filter over the run; returns 0 or k + 1 at the failing sample. Matrices are n x n, row-major. */
static int run_one(const Arm *p, int n, double dt, int T, const double *q, const double *r, const double *x0,
                   const double *P0, const double *tau, const double *z, const double *truth, double *mse,
                   double *xhat) {
    double x[NMAX], P[NMAX * NMAX], F[NMAX * NMAX], FP[NMAX * NMAX], xn[NMAX], xp[NMAX], xm[NMAX], fp[NMAX],
        fm[NMAX];
    double acc = 0.0;
    for (int i = 0; i < n; i++) x[i] = x0[i];
    for (int i = 0; i < n * n; i++) P[i] = P0[i];
    for (int k = 0; k <= T; k++) {
        if (k > 0) {
            /* predict with tau[k-1]: value and central-difference Jacobian */
            double t1 = tau[2 * (k - 1)], t2 = tau[2 * (k - 1) + 1];
            step(p, n, dt, x, t1, t2, xn);
            for (int j = 0; j < n; j++) {
                double hj = 1e-6 * (fabs(x[j]) > 1.0 ? fabs(x[j]) : 1.0);
                for (int i = 0; i < n; i++) xp[i] = xm[i] = x[i];
                xp[j] += hj;
                xm[j] -= hj;
                step(p, n, dt, xp, t1, t2, fp);
                step(p, n, dt, xm, t1, t2, fm);
                for (int i = 0; i < n; i++) F[n * i + j] = (fp[i] - fm[i]) / (2.0 * hj);
            }
            for (int i = 0; i < n; i++)
                for (int j = 0; j < n; j++) {
                    double s = 0.0;
                    for (int l = 0; l < n; l++) s += F[n * i + l] * P[n * l + j];
                    FP[n * i + j] = s;
                }
            for (int i = 0; i < n; i++)
                for (int j = 0; j <= i; j++) {
                    double s = 0.0;
                    for (int l = 0; l < n; l++) s += FP[n * i + l] * F[n * j + l];
                    P[n * i + j] = s;
                }
            for (int i = 0; i < n; i++) {
                P[(n + 1) * i] += q[i];
                for (int j = 0; j < i; j++) P[n * j + i] = P[n * i + j];
            }
            for (int i = 0; i < n; i++) x[i] = xn[i];
            if (!finite_n(x, n)) return k + 1;
        }
        /* update with z[k]: H picks states 0 and 2 */
        double S00 = P[0] + r[0], S01 = P[2], S11 = P[2 * n + 2] + r[1];
        double det = S00 * S11 - S01 * S01;
        if (!(det > 0.0) || !isfinite(det)) return k + 1;
        double i00 = S11 / det, i01 = -S01 / det, i11 = S00 / det;
        double K[2 * NMAX]; /* n x 2: K = P H^T S^-1, P H^T = columns 0 and 2 of P */
        for (int i = 0; i < n; i++) {
            double a0 = P[n * i], a2 = P[n * i + 2];
            K[2 * i] = a0 * i00 + a2 * i01;
            K[2 * i + 1] = a0 * i01 + a2 * i11;
        }
        double nu0 = z[2 * k] - x[0], nu1 = z[2 * k + 1] - x[2];
        for (int i = 0; i < n; i++) x[i] += K[2 * i] * nu0 + K[2 * i + 1] * nu1;
        /* Joseph form: P = (I - K H) P (I - K H)^T + K R K^T */
        double A[NMAX * NMAX], AP[NMAX * NMAX];
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) A[n * i + j] = (i == j ? 1.0 : 0.0);
        for (int i = 0; i < n; i++) {
            A[n * i] -= K[2 * i];
            A[n * i + 2] -= K[2 * i + 1];
        }
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) {
                double s = 0.0;
                for (int l = 0; l < n; l++) s += A[n * i + l] * P[n * l + j];
                AP[n * i + j] = s;
            }
        for (int i = 0; i < n; i++)
            for (int j = 0; j <= i; j++) {
                double s = 0.0;
                for (int l = 0; l < n; l++) s += AP[n * i + l] * A[n * j + l];
                s += K[2 * i] * r[0] * K[2 * j] + K[2 * i + 1] * r[1] * K[2 * j + 1];
                P[n * i + j] = s;
            }
        for (int i = 0; i < n; i++)
            for (int j = 0; j < i; j++) P[n * j + i] = P[n * i + j];
        if (!finite_n(x, n)) return k + 1;
        double e0 = x[0] - truth[2 * k], e1 = x[2] - truth[2 * k + 1];
        acc += e0 * e0 + e1 * e1;
        if (xhat != NULL)
            for (int i = 0; i < n; i++) xhat[n * k + i] = x[i];
    }
    *mse = acc / (2.0 * (T + 1));
    return 0;
}

int ekf_arm_mse(int B, int n, int T, const double *params, double dt, const double *q, const double *r,
                const double *x0, const double *P0, const double *tau, const double *z, const double *truth,
                double *mse, int *status, double *xhat) {
    Arm p = {params[0], params[1], params[2], params[3], params[4], params[5], params[6], params[7]};
    int failed = 0;
    if (n != 4 && n != 6) return -1;
    for (int b = 0; b < B; b++) {
        status[b] = run_one(&p, n, dt, T, q + n * (size_t)b, r + 2 * (size_t)b, x0, P0, tau, z, truth, &mse[b],
                            xhat == NULL ? NULL : xhat + (size_t)b * (T + 1) * n);
        if (status[b] != 0) {
            mse[b] = NAN;
            failed++;
        }
    }
    return failed;
}
