"""Each plant FMU against an independent numpy implementation of SPEC.md's equations, and its noise.

The references below are written from SPEC.md, not from the C files. With noise off the FMU and the
reference agree to 1e-12 over the SPEC experiment length; with noise on, the same seed gives a
bit-identical run, another seed a different one, and sample variances of the noise lie within
3 standard errors of the parameter.
"""

from __future__ import annotations

import math

import fmpy
import numpy as np
import pytest
from fmpy.validation import validate_fmu

from cosim.plant import Plant

# ---- independent references (SPEC.md) ------------------------------------------------------


def stochastic_ref(n, a=0.3, b=1.0, c=0.8, omega=1.2, G=1.0, x0=1.0, r=lambda k: 2.0, s=lambda k: 0.0):
    x = np.empty(n + 1)
    x[0] = x0
    for k in range(n):
        xk = x[k]
        x[k + 1] = a * xk + b * xk / (1 + xk**2) + c * math.cos(omega * k) + r(k) + G * s(k)
    return x, x**2 / 20


def uav_rhs(x, v_cmd, wz_cmd, lam, tau_v=0.5, tau_w=0.2, v_max=1.5, wz_max=0.5):
    px, py, psi, v, wz = x
    return np.array([
        v * math.cos(psi) + lam[0],
        v * math.sin(psi) + lam[1],
        wz,
        (min(max(v_cmd, 0.0), v_max) - v) / tau_v,
        (min(max(wz_cmd, -wz_max), wz_max) - wz) / tau_w,
    ])


def rk4(f, x, h, n):
    dt = h / n
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


NOMINAL = dict(m1=1.0, m2=1.0, l1=0.5, lc1=0.25, lc2=0.25, I1=0.1, I2=0.1, g=9.81)


def arm_rhs(x, tau, d=(0.0, 0.0), m1=1.0, m2=1.0, l1=0.5, lc1=0.25, lc2=0.25, I1=0.1, I2=0.1, g=9.81):
    q1, dq1, q2, dq2 = x
    M = np.array([[m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * math.cos(q2)) + I1 + I2,
                   m2 * (lc2**2 + l1 * lc2 * math.cos(q2)) + I2],
                  [m2 * (lc2**2 + l1 * lc2 * math.cos(q2)) + I2, m2 * lc2**2 + I2]])
    h = -m2 * l1 * lc2 * math.sin(q2)
    C = np.array([[h * dq2, h * (dq1 + dq2)], [-h * dq1, 0.0]])
    Gv = np.array([(m1 * lc1 + m2 * l1) * g * math.cos(q1) + m2 * lc2 * g * math.cos(q1 + q2),
                   m2 * lc2 * g * math.cos(q1 + q2)])
    qdd = np.linalg.solve(M, np.asarray(tau) + np.asarray(d) - C @ np.array([dq1, dq2]) - Gv)
    return np.array([dq1, qdd[0], dq2, qdd[1]])


def pd_torque(q1, dq1, q2, dq2):
    """A stabilising joint PD toward SPEC's targets (70, 90 deg), so both runs stay well conditioned."""
    return (120.0 * (math.radians(70) - q1) - 25.0 * dq1, 60.0 * (math.radians(90) - q2) - 12.0 * dq2)


# ---- helpers -------------------------------------------------------------------------------


def drive(path, n, h, inputs, outputs, start_values, command):
    """Step the FMU n times with u = command(k, y_prev); returns y rows 0..n."""
    p = Plant(path, name="p")
    try:
        p.bind(inputs, outputs)
        p.reset(0.0, start_values)
        ys = [p.y.copy()]
        for k in range(n):
            p.u[:] = command(k, ys[-1])
            p.step(k * h, h)
            ys.append(p.y.copy())
        return np.array(ys)
    finally:
        p.close()


# ---- validity ------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["stochastic", "uav", "two_link"])
def test_fmu_validates_and_simulates(fmu, name):
    path = fmu(name)
    assert validate_fmu(str(path)) == []
    md = fmpy.read_model_description(str(path))
    assert md.fmiVersion == "2.0" and md.coSimulation is not None
    for v in md.modelVariables:
        if v.causality in ("input", "output") and v.type == "Real" and name != "stochastic":
            assert v.unit or v.name in ("k",), f"{v.name} has no unit"
    res = fmpy.simulate_fmu(str(path))  # FMPy's own loop over the default experiment
    assert len(res) > 10 and res["time"][-1] == pytest.approx(float(md.defaultExperiment.stopTime))
    for col in res.dtype.names:
        assert np.all(np.isfinite(res[col])), col


def test_model_exchange_build_validates(fmu):
    path = fmu("uav", ("me",))
    assert validate_fmu(str(path)) == []
    md = fmpy.read_model_description(str(path))
    assert md.coSimulation is None and md.modelExchange is not None
    assert md.numberOfContinuousStates == 5


def test_spec_parameters_and_defaults(fmu):
    expect = {
        "stochastic": dict(a=0.3, b=1.0, c=0.8, omega=1.2, G=1.0, x0=1.0, Qw=0.1, Rv=0.01),
        "uav": dict(tau_v=0.5, tau_w=0.2, v_max=1.5, wz_max=0.5, wind_min=0.02, wind_max=0.1, sigma_pos=0.05,
                    sigma_psi=0.01, wheelbase=1.0, rotor_length=0.5),
        "two_link": dict(m1=1.0, m2=1.0, l1=0.5, l2=0.5, lc1=0.25, lc2=0.25, I1=0.1, I2=0.1, g=9.81, q_w=1e-2,
                         r_v=1e-5, dist_amp=1.0, dist_start=2.0),
    }
    for name, params in expect.items():
        md = fmpy.read_model_description(str(fmu(name)))
        by = {v.name: v for v in md.modelVariables}
        assert by["seed"].causality == "parameter" and by["seed"].type == "Integer"
        for k, val in params.items():
            assert by[k].causality == "parameter", k
            assert float(by[k].start) == val, (name, k)


# ---- noise off: FMU == numpy reference -----------------------------------------------------


def test_stochastic_matches_reference(fmu):
    n = 650
    s = lambda k: 1.0 if 300 <= k < 350 else 0.0  # noqa: E731  (A1's disturbance burst)
    ys = drive(fmu("stochastic"), n, 1.0, ["r", "s"], ["x", "y"], {"Qw": 0.0, "Rv": 0.0},
               lambda k, y: (2.0, s(k)))
    x_ref, y_ref = stochastic_ref(n, s=s)
    np.testing.assert_allclose(ys[:, 0], x_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ys[:, 1], y_ref, rtol=1e-12, atol=1e-12)
    assert 1.0 <= x_ref[1:].min() and x_ref.max() < 7  # SPEC: x stays in about [1.3, 5.8]


def test_uav_matches_reference(fmu):
    n, h, sub = 4000, 0.1, 10  # 400 s, SPEC A2-A4 length
    lam = (0.05, -0.03)
    cmd = lambda k: (1.0 + 0.8 * math.sin(0.05 * k * h), 0.7 * math.sin(0.03 * k * h))  # noqa: E731 (saturates)
    ys = drive(fmu("uav"), n, h, ["v_cmd", "wz_cmd", "lambda_x", "lambda_y"], ["px", "py", "psi", "v", "wz"],
               {"wind_min": 0.0, "wind_max": 0.0, "sigma_pos": 0.0, "sigma_psi": 0.0, "substeps": sub},
               lambda k, y: (*cmd(k), *lam))
    x = np.zeros(5)
    ref = [x]
    for k in range(n):
        v_cmd, wz_cmd = cmd(k)
        x = rk4(lambda s: uav_rhs(s, v_cmd, wz_cmd, lam), x, h, sub)
        ref.append(x)
    ref = np.array(ref)
    scale = np.abs(ref).max(axis=0)
    assert np.all(np.abs(ys - ref) <= 1e-12 * np.maximum(scale, 1.0))
    assert ys[:, 3].max() <= 1.5 + 1e-12 and np.abs(ys[:, 4]).max() <= 0.5 + 1e-12  # the bounds hold


@pytest.mark.parametrize("integrator", [0, 1])
def test_two_link_matches_reference(fmu, integrator):
    n, h = 4000, 0.001  # SPEC experiment B: 4 s at 1 ms
    true = {k: v * 1.1 for k, v in NOMINAL.items() if k != "g"}  # +10 % parameters, as in experiment B
    sv = {"q_w": 0.0, "r_v": 0.0, "dist_amp": 0.0, "integrator": integrator, **true}
    ys = drive(fmu("two_link"), n, h, ["tau1", "tau2"], ["q1", "dq1", "q2", "dq2"], sv,
               lambda k, y: pd_torque(*y))
    x = np.zeros(4)
    ref = [x]
    for k in range(n):
        tau = pd_torque(*x)
        f = lambda s: arm_rhs(s, tau, **true)  # noqa: E731
        x = x + h * f(x) if integrator == 0 else rk4(f, x, h, 1)
        ref.append(x)
    ref = np.array(ref)
    np.testing.assert_allclose(ys, ref, rtol=1e-12, atol=1e-12)
    assert abs(math.degrees(ys[-1, 0]) - 70) < 5 and abs(math.degrees(ys[-1, 2]) - 90) < 10


# ---- noise on ------------------------------------------------------------------------------


def _within_3se(samples, variance):
    n = len(samples)
    se = variance * math.sqrt(2.0 / (n - 1))  # standard error of a Gaussian sample variance
    return abs(np.var(samples, ddof=1) - variance) <= 3 * se


def test_stochastic_noise(fmu):
    n = 20000
    run = lambda seed: drive(fmu("stochastic"), n, 1.0, ["r", "s"], ["x", "y", "k"], {"seed": seed},  # noqa: E731
                             lambda k, y: (2.0, 0.0))
    a, b, c = run(5), run(5), run(6)
    assert np.array_equal(a, b)
    assert not np.array_equal(a[:, 0], c[:, 0])
    x, y, k = a[:, 0], a[:, 1], a[:, 2]
    assert np.array_equal(k, np.arange(n + 1))
    f = 0.3 * x[:-1] + x[:-1] / (1 + x[:-1] ** 2) + 0.8 * np.cos(1.2 * k[:-1]) + 2.0
    assert _within_3se(x[1:] - f, 0.1)  # w ~ N(0, Qw)
    assert _within_3se(y - x**2 / 20, 0.01)  # v ~ N(0, Rv)


def test_uav_noise_and_wind(fmu):
    n = 20000
    run = lambda seed, **sv: drive(fmu("uav"), n, 0.05, ["v_cmd", "wz_cmd"],  # noqa: E731
                                   ["px", "py", "psi", "px_meas", "py_meas", "psi_meas", "wind_x", "wind_y"],
                                   {"seed": seed, "substeps": 1, **sv}, lambda k, y: (0.5, 0.1))
    a, b, c = run(1), run(1), run(2)
    assert np.array_equal(a, b) and not np.array_equal(a[:, 3], c[:, 3])
    assert _within_3se(a[:, 3] - a[:, 0], 0.05**2)
    assert _within_3se(a[:, 4] - a[:, 1], 0.05**2)
    assert _within_3se(a[:, 5] - a[:, 2], 0.01**2)
    mags = []
    for seed in range(40):
        y = drive(fmu("uav"), 1, 0.05, [], ["wind_x", "wind_y"], {"seed": seed}, lambda k, y: ())
        mags.append(math.hypot(*y[0]))
    assert 0.02 <= min(mags) and max(mags) <= 0.1  # SPEC: magnitude uniform in (0.02, 0.1) m/s
    assert abs(np.mean(mags) - 0.06) < 3 * (0.08 / math.sqrt(12)) / math.sqrt(40)


def test_two_link_noise_and_disturbance(fmu):
    n, h = 4000, 0.001
    outs = ["q1", "dq1", "q2", "dq2", "q1_meas", "q2_meas", "d1", "d2"]
    run = lambda seed: drive(fmu("two_link"), n, h, ["tau1", "tau2"], outs, {"seed": seed},  # noqa: E731
                             lambda k, y: pd_torque(*y[:4]))
    a, b, c = run(3), run(3), run(4)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert _within_3se(np.concatenate([a[:, 4] - a[:, 0], a[:, 5] - a[:, 2]]), 1e-5)  # v ~ N(0, r)
    # process noise: the velocity increment minus the noise-free Euler increment, w ~ N(0, q dt)
    w = []
    for k in range(n):
        x = a[k, :4]
        d = a[k + 1, 6:8]  # the disturbance acting over step k is reported at its end
        pred = x + h * arm_rhs(x, pd_torque(*x), d)
        w += [a[k + 1, 1] - pred[1], a[k + 1, 3] - pred[3]]
    assert _within_3se(np.array(w), 1e-2 * h)
    t_end = np.arange(1, n + 1) * h  # step k covers [k h, (k+1) h]; d acts when k h > 2 s
    active = np.arange(n) * h > 2.0
    d1 = a[1:, 6]
    assert np.all(d1[~active] == 0.0)
    on = d1[active]
    assert on.min() >= 0.0 and on.max() < 1.0
    assert abs(on.mean() - 0.5) < 3 * math.sqrt(1 / 12) / math.sqrt(len(on))
    assert t_end[active][0] > 2.0
