"""The filters' contract: on a linear-Gaussian model every filter is the Kalman filter; batch equals
loop; CKF equals UKF(alpha=1, beta=0, kappa=0); SR-CKF equals CKF; bad input is a clear error."""

from __future__ import annotations

import numpy as np
import pytest

from base.errors import EstimatorError
from estimators import CKF, EKF, SRCKF, UKF, AdaptiveCKF, Gaussian, Model, linear
from estimators.gaussian import nearest_pd
from estimators.models import numerical_jacobian

rng = np.random.default_rng(20261214)
N, M = 3, 2
A = np.eye(N) + 0.1 * rng.standard_normal((N, N))
C = rng.standard_normal((M, N))
L = rng.standard_normal((N, N))
Q = L @ L.T * 0.01 + 0.01 * np.eye(N)
R = np.diag([0.05, 0.2])
LIN = linear(A, C, Q, R)

FILTERS = {
    "ekf": lambda m: EKF(m),
    "ukf": lambda m: UKF(m, alpha=0.5, beta=2.0, kappa=1.0),
    "ckf": lambda m: CKF(m),
    "srckf": lambda m: SRCKF(m),
    "ackf_core": lambda m: AdaptiveCKF(m, fading=False),
}


def kalman(x, P, zs):
    """The closed-form Kalman filter, written out: the reference every filter must equal."""
    out = []
    for z in zs:
        x = A @ x
        P = A @ P @ A.T + Q
        S = C @ P @ C.T + R
        K = P @ C.T @ np.linalg.inv(S)
        x = x + K @ (z - C @ x)
        P = (np.eye(N) - K @ C) @ P
        out.append((x, P))
    return out


def run(f, x0, P0, zs):
    s = Gaussian(x0, P0)
    out = []
    for z in zs:
        s, _ = f.update(f.predict(s), z)
        out.append((s.mean, s.cov))
    return out


@pytest.mark.parametrize("name", list(FILTERS))
def test_every_filter_is_the_kalman_filter_on_a_linear_model(name):
    x0, P0 = np.array([1.0, -0.5, 0.2]), np.diag([1.0, 0.5, 0.3])
    zs = rng.standard_normal((60, M))
    ref = kalman(x0, P0, zs)
    got = run(FILTERS[name](LIN), x0, P0, zs)
    for (xr, Pr), (x, P) in zip(ref, got):
        np.testing.assert_allclose(x, xr, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(P, Pr, rtol=1e-10, atol=1e-12)


# the adaptive CKF as it runs (fading on), and with Sage-Husa Q estimation, beside the linear-exact ones
BATCHED = {**FILTERS, "ackf": lambda m: AdaptiveCKF(m), "ackf_sage_husa": lambda m: AdaptiveCKF(m, estimate=("Q",))}


@pytest.mark.parametrize("name", list(BATCHED))
def test_batch_equals_loop(name):
    B = 6
    x0 = rng.standard_normal((B, N))
    P0 = np.stack([np.diag(rng.uniform(0.2, 2.0, N)) for _ in range(B)])
    zs = rng.standard_normal((40, B, M))
    f = BATCHED[name](LIN)
    batch = run(f, x0, P0, zs)
    for b in range(B):
        single = run(f, x0[b], P0[b], zs[:, b])
        for (xb, Pb), (x, P) in zip(batch, single):
            np.testing.assert_allclose(xb[b], x, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(Pb[b], P, rtol=1e-12, atol=1e-14)


def nonlinear(Qs=0.01, Rs=0.01):
    """A1's stochastic system as a filter model (u = [r, k])."""
    def fx(x, u, dt):
        r, k = u[..., :1], u[..., 1:2]
        return 0.3 * x + x / (1 + x**2) + 0.8 * np.cos(1.2 * k) + r

    return Model(fx=fx, hx=lambda x: x**2 / 20, Q=np.array([[Qs]]), R=np.array([[Rs]]))


def test_ckf_equals_ukf_with_alpha1_beta0_kappa0_and_srckf_equals_ckf():
    m = nonlinear()
    f_ckf, f_ukf, f_sr = CKF(m), UKF(m, alpha=1.0, beta=0.0, kappa=0.0), SRCKF(m)
    s1 = s2 = s3 = Gaussian([1.0], [[1.0]])
    zs = rng.uniform(0.1, 1.0, 200)
    for k, z in enumerate(zs):
        u = np.array([2.0, k])
        s1, _ = f_ckf.update(f_ckf.predict(s1, u), [z])
        s2, _ = f_ukf.update(f_ukf.predict(s2, u), [z])
        s3, _ = f_sr.update(f_sr.predict(s3, u), [z])
        np.testing.assert_allclose(s2.mean, s1.mean, rtol=1e-12)
        np.testing.assert_allclose(s2.cov, s1.cov, rtol=1e-12)
        np.testing.assert_allclose(s3.mean, s1.mean, rtol=1e-9)
        np.testing.assert_allclose(s3.cov, s1.cov, rtol=1e-9)


def test_numerical_jacobian_matches_analytic():
    x = rng.standard_normal((4, N))
    J = numerical_jacobian(lambda v: np.sin(v) @ A.T, x)
    ref = A[None] * np.cos(x)[:, None, :]
    np.testing.assert_allclose(J, ref, rtol=1e-7, atol=1e-9)


def test_fading_factor_inflates_only_on_surprise():
    m = nonlinear()
    f = AdaptiveCKF(m)
    s = f.predict(Gaussian([3.0], [[0.1]]), np.array([2.0, 0.0]))
    z_hat = float(m.hx(s.mean)[0])
    calm, _ = f.update(s, [z_hat])  # no surprise: alpha = 1
    assert calm.memory["alpha"] == 1.0
    shock, inn = f.update(s, [z_hat + 2.0])  # a big innovation: alpha > 1, a wider posterior
    plain, plain_inn = CKF(m).update(s, [z_hat + 2.0])
    assert shock.memory["alpha"] > 1.0 and plain_inn.nis > 10  # the plain CKF is surprised
    assert inn.cov[0, 0] > plain_inn.cov[0, 0] and shock.cov[0, 0] > plain.cov[0, 0]
    assert abs(shock.mean[0] - s.mean[0]) > abs(plain.mean[0] - s.mean[0])  # it trusts the data more


def test_bad_input_is_a_clear_error():
    with pytest.raises(EstimatorError, match="covariance of shape"):
        Gaussian([0.0, 1.0], np.eye(3))
    with pytest.raises(EstimatorError, match="not positive definite"):
        Model(fx=lambda x, u, dt: x, hx=lambda x: x, Q=np.array([[1.0, 2.0], [2.0, 1.0]]), R=np.eye(2))
    with pytest.raises(EstimatorError, match="not symmetric"):
        Model(fx=lambda x, u, dt: x, hx=lambda x: x, Q=np.array([[1.0, 0.5], [0.0, 1.0]]), R=np.eye(2))
    f = CKF(LIN)
    s = f.predict(Gaussian(np.zeros(N), np.eye(N)))
    with pytest.raises(EstimatorError, match=r"ckf: the measurement is not finite at step 1"):
        f.update(s, [np.nan, 0.0])
    with pytest.raises(EstimatorError, match="a measurement has 2 components"):
        f.update(s, [1.0, 2.0, 3.0])
    bad = Model(fx=lambda x, u, dt: x / 0.0, hx=lambda x: x[..., :2], Q=np.eye(N), R=np.eye(2))
    with np.errstate(divide="ignore", invalid="ignore"), pytest.raises(EstimatorError, match="ekf: the model output"):
        EKF(bad).predict(Gaussian(np.ones(N), np.eye(N)))


def test_predicted_measurement_is_the_output_moments():
    """On a linear output the points give E[z] = C m and Cov[z] = C P C^T + R exactly (the
    predictive controller's output moments); the adaptive CKF adds its own R estimate."""
    m0, P0 = np.array([1.0, -0.5, 0.2]), np.diag([1.0, 0.5, 0.3])
    for f in (CKF(LIN), UKF(LIN, alpha=0.5, beta=2.0, kappa=1.0)):
        z, S = f.predicted_measurement(Gaussian(m0, P0))
        np.testing.assert_allclose(z, C @ m0, rtol=1e-12)
        np.testing.assert_allclose(S, C @ P0 @ C.T + R, rtol=1e-12)
    R_est = np.diag([0.3, 0.4])
    _, S = AdaptiveCKF(LIN).predicted_measurement(Gaussian(m0, P0, memory={"R": R_est}))
    np.testing.assert_allclose(S, C @ P0 @ C.T + R_est, rtol=1e-12)


def test_ekf_compiled_step_names_what_went_wrong_and_where():
    """The EKF's compiled algebra checks inside the kernel; each failure is an error naming the step,
    for one filter and for one filter of a batch."""
    f = EKF(LIN)
    s = f.predict(Gaussian(np.zeros(N), np.eye(N)))
    with pytest.raises(EstimatorError, match=r"ekf: the measurement is not finite at step 1"):
        f.update(s, [np.nan, 0.0])
    batch = f.predict(Gaussian(np.zeros((3, N)), np.broadcast_to(np.eye(N), (3, N, N)).copy()))
    with pytest.raises(EstimatorError, match=r"ekf: the measurement is not finite at step 1"):
        f.update(batch, np.array([[0.0, 0.0], [0.0, np.inf], [0.0, 0.0]]))
    bad_h = Model(fx=LIN.fx, hx=lambda x: np.log(x[..., :2] - 10.0), Q=Q, R=R, F=LIN.F)
    with np.errstate(invalid="ignore"), pytest.raises(EstimatorError, match="ekf: the measurement model output is not finite at step 1"):
        EKF(bad_h).update(s, [0.0, 0.0])
    broken = Gaussian.trusted(np.zeros(N), -np.eye(N), step=4)  # S = -C C^T + R is not positive definite
    with pytest.raises(EstimatorError, match="ekf: the innovation covariance is not positive definite at step 4"):
        f.update(broken, [0.0, 0.0])
    grow = Model(fx=lambda x, u, dt: 1e200 * x, hx=LIN.hx, Q=Q, R=R)  # central differences: F ~ 1e200 I
    with np.errstate(over="ignore"), pytest.raises(EstimatorError, match="ekf: the predicted covariance is not finite at step 0"):
        EKF(grow).predict(Gaussian(np.ones(N), np.eye(N)))


def test_non_positive_definite_p0_is_regularised():
    """Paper B's P0 = ones(4, 4) is singular: the filters repair it (nearest SPD) and run."""
    P0 = np.ones((4, 4))
    fixed = nearest_pd(P0)
    assert np.all(np.linalg.eigvalsh(fixed) > 0) and np.abs(fixed - P0).max() < 1e-6
    m = linear(np.eye(4), np.eye(2, 4), 1e-4 * np.eye(4), 1e-3 * np.eye(2))
    for f in (CKF(m), SRCKF(m), UKF(m), AdaptiveCKF(m)):
        s, _ = f.update(f.predict(Gaussian(np.zeros(4), P0)), [0.1, 0.2])
        assert np.all(np.isfinite(s.cov)) and np.all(np.linalg.eigvalsh(s.cov) > 0)


@pytest.mark.slow
def test_reproduce_ckf_cli(cli):
    import json

    proc = cli("reproduce", "ckf", "--runs", "8", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["runs"] == 8
    for name in ("ckf", "srckf", "ackf", "ckf3"):
        f = out["filters"][name]
        assert 0.05 < f["rmse"] < 1.0 and 0.05 < f["est_rmse"] < 1.0
    assert out["srckf_vs_ckf_max_rel"] <= 1e-9  # the same algorithm, better numerics
    assert out["filters"]["ackf"]["rmse"] < out["filters"]["ckf"]["rmse"]  # adaptation pays under mismatch
    c3 = out["filters"]["ckf3"]  # adaptive CKF + predictive control in closed loop through the FMU
    assert c3["rmse"] < out["filters"]["ackf"]["rmse"] and c3["output_violation_rate"] <= c3["p"]
    assert c3["plans"] == 8 * 650 and 0 <= c3["infeasible_plans"] < c3["plans"] // 20
    assert "paper" in proc.stdout and "CKF3 / adaptive CKF" in proc.stdout


def test_a1_consistency_nees_nis_when_matched():
    """Matched model (true Qw, no burst): over 100 seeded FMU runs the time-averaged NEES and NIS
    lie in their chi-square 95 % intervals."""
    from scipy.stats import chi2

    from estimators.stochastic import stochastic_model
    from experiments import ckf

    runs = 100
    x, y, p = ckf.simulate(runs, seed0=500, burst=False)
    m = stochastic_model(p["Qw"], p["Rv"])
    f = CKF(m)
    s = Gaussian(np.full((runs, 1), p["x0"]), np.full((runs, 1, 1), 1.0))
    nees, nis = [], []
    for k in range(1, x.shape[1]):
        s, inn = f.update(f.predict(s, np.broadcast_to([p["r"], k - 1.0], (runs, 2))), y[:, k:k + 1])
        nees.append(((s.mean[:, 0] - x[:, k]) ** 2 / s.cov[:, 0, 0]).mean())
        nis.append(inn.nis.mean())
    for name, series in (("NEES", nees[50:]), ("NIS", nis[50:])):  # past the initial transient
        series = np.array(series)
        dof = runs * len(series)  # the average over runs and steps: chi2(dof) / dof if consistent
        lo, hi = chi2.ppf(0.025, dof) / dof, chi2.ppf(0.975, dof) / dof
        assert lo <= series.mean() <= hi, (name, series.mean(), (lo, hi))
        lo1, hi1 = chi2.ppf(0.025, runs) / runs, chi2.ppf(0.975, runs) / runs  # each step's average over runs
        inside = np.mean((series >= lo1) & (series <= hi1))
        assert inside >= 0.93, (name, inside)  # about 95 % of the steps


def test_information_fusion_fully_connected_equals_the_centralised_filter():
    from estimators.fusion import FusionNetwork, Sensor

    C1, C2, C3 = rng.standard_normal((1, N)), rng.standard_normal((2, N)), rng.standard_normal((1, N))
    R1, R2, R3 = np.array([[0.1]]), np.diag([0.2, 0.05]), np.array([[0.3]])
    sensors = [Sensor(lambda x, C=C: x @ C.T, R) for C, R in ((C1, R1), (C2, R2), (C3, R3))]
    net = FusionNetwork(lambda x, u, dt: x @ A.T, Q, sensors, neighbours=[(1, 2), (0, 2), (0, 1)])
    Cs = np.vstack([C1, C2, C3])
    Rs = np.zeros((4, 4))
    Rs[:1, :1], Rs[1:3, 1:3], Rs[3:, 3:] = R1, R2, R3
    x, P = np.array([0.5, 0.0, -0.3]), np.eye(N)
    states = [Gaussian(x, P) for _ in range(3)]
    for k in range(40):
        zs = [rng.standard_normal(1), rng.standard_normal(2), rng.standard_normal(1)]
        states = net.update(net.predict(states), zs)
        x, P = A @ x, A @ P @ A.T + Q  # the centralised Kalman filter on the stacked measurements
        S = Cs @ P @ Cs.T + Rs
        K = P @ Cs.T @ np.linalg.inv(S)
        x, P = x + K @ (np.concatenate(zs) - Cs @ x), (np.eye(N) - K @ Cs) @ P
        for s in states:
            np.testing.assert_allclose(s.mean, x, rtol=1e-9, atol=1e-11)
            np.testing.assert_allclose(s.cov, P, rtol=1e-9, atol=1e-11)


def test_information_fusion_without_neighbours_is_local_ckf_and_fusion_helps():
    from estimators.fusion import FusionNetwork, Sensor

    m = nonlinear(Qs=0.1, Rs=0.05)
    sensors = [Sensor(lambda x: x**2 / 20, np.array([[0.05]])), Sensor(lambda x: x / 2, np.array([[0.05]]))]
    alone = FusionNetwork(m.fx, m.Q, sensors, neighbours=[(), ()])
    linked = FusionNetwork(m.fx, m.Q, sensors, neighbours=[(1,), (0,)])
    ckf = CKF(Model(fx=m.fx, hx=sensors[0].hx, Q=m.Q, R=sensors[0].R))
    g = np.random.default_rng(5)
    x = np.full(200, 1.0)  # 200 runs in one batch
    sa = [Gaussian(np.ones((200, 1)), np.ones((200, 1, 1)))] * 2
    sl, sc = list(sa), sa[0]
    err_alone, err_linked = [], []
    for k in range(100):
        u = np.broadcast_to([2.0, k], (200, 2))
        x = (0.3 * x + x / (1 + x**2) + 0.8 * np.cos(1.2 * k) + 2.0 + np.sqrt(0.1) * g.standard_normal(200))
        zs = [(x**2 / 20 + np.sqrt(0.05) * g.standard_normal(200))[:, None],
              (x / 2 + np.sqrt(0.05) * g.standard_normal(200))[:, None]]
        sa = alone.update(alone.predict(sa, u), zs)
        sl = linked.update(linked.predict(sl, u), zs)
        sc, _ = ckf.update(ckf.predict(sc, u), zs[0])
        np.testing.assert_allclose(sa[0].mean, sc.mean, rtol=1e-9)  # node 0 alone is the local CKF
        err_alone.append(np.mean((sa[0].mean[:, 0] - x) ** 2))
        err_linked.append(np.mean((sl[0].mean[:, 0] - x) ** 2))
    assert np.mean(err_linked) < 0.8 * np.mean(err_alone)  # node 0 gains from node 1's sensor


def test_sliding_mode_observer_tracks_the_arm_fmu():
    """The SMO (nominal model) and the EKF on the two_link FMU's noisy measurements (+10 % plant,
    disturbance after 2 s, PD control from the true state): both track the joints."""
    import fmus
    from cosim.plant import Plant
    from estimators.arm import two_link_model
    from estimators.smo import SlidingModeObserver
    from tests.test_plants import pd_torque

    dt, n = 1e-3, 4000
    plant = Plant(fmus.path("two_link"), name="arm")
    plant.bind(["tau1", "tau2"], ["q1", "dq1", "q2", "dq2", "q1_meas", "q2_meas"])
    true = {k: v * 1.1 for k, v in dict(m1=1.0, m2=1.0, l1=0.5, lc1=0.25, lc2=0.25, I1=0.1, I2=0.1).items()}
    plant.reset(0.0, {"seed": 9, **true})
    smo = SlidingModeObserver(dt, k1=5.0, k2=75.0, phi=0.02, l1=40.0, l2=400.0)
    ekf = EKF(two_link_model(dt, Q=np.diag([1e-8, 1e-3, 1e-8, 1e-3]), R=1e-5 * np.eye(2)))
    s_smo = s_ekf = Gaussian(np.zeros(4), np.eye(4) * 1e-4)
    errs = {"smo": [], "ekf": []}
    try:
        for k in range(n):
            tau = np.array(pd_torque(*plant.y[:4]))  # torque over [t_k, t_k+1]
            plant.u[:] = tau
            plant.step(k * dt, dt)
            z, truth = plant.y[4:6].copy(), plant.y[:4].copy()  # measured and true at t_k+1
            s_smo, _ = smo.update(smo.predict(s_smo, tau), z)
            s_ekf, _ = ekf.update(ekf.predict(s_ekf, tau), z)
            errs["smo"].append(s_smo.mean - truth)
            errs["ekf"].append(s_ekf.mean - truth)
    finally:
        plant.close()
    for name, e in errs.items():
        e = np.array(e)[500:]  # after the transient
        pos_mse = np.mean(e[:, [0, 2]] ** 2)
        assert pos_mse < 2e-5, (name, pos_mse)  # the measurement noise alone is 1e-5
        assert np.sqrt(np.mean(e[:, [1, 3]] ** 2)) < 0.5, name  # velocities too, from angles alone


@pytest.mark.slow
def test_long_run_robustness_machinery():
    """Every filter on every plant's FMU data keeps an SPD covariance (a short run here; the
    10^6-step run is `python -m experiments.robustness`)."""
    from experiments import robustness

    out = robustness.run(2000)
    for plant, rows in out.items():
        for name, r in rows.items():
            assert r["steps"] == 2000 and r["min_eigenvalue"] > 0, (plant, name)
            limit = {"stochastic": 0.5, "uav": 0.06, "two_link": 0.005}[plant]
            assert r["position_rmse"] < limit, (plant, name, r)


def test_value_and_jacobian_in_one_call_matches_separate_calls():
    m = nonlinear()
    m2 = Model(fx=m.fx, hx=m.hx, Q=m.Q, R=m.R)  # no analytic F: central differences
    x, u = np.array([[1.3], [2.0], [4.1]]), np.array([[2.0, 3.0]] * 3)
    v, J = m2.value_and_jacobian_f(x, u)
    np.testing.assert_array_equal(v, m2.fx(x, u, 1.0))
    np.testing.assert_allclose(J, m2.jacobian_f(x, u), rtol=1e-12)
    exact = 0.3 + (1 - x**2) / (1 + x**2) ** 2
    np.testing.assert_allclose(J[..., 0, 0], exact[..., 0], rtol=1e-7)
