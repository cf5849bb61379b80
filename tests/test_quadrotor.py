"""The quadrotor plant FMU against physics: hover, free fall, yaw torque, a roll step against an
independent integration of the rigid-body equations, rest on the ground, sensor noise, seeds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.plant import Plant

G = 9.80665
QUIET = {"accel_noise": 0.0, "gyro_noise": 0.0, "mag_noise": 0.0, "baro_noise": 0.0, "gps_noise": 0.0,
         "gps_vel_noise": 0.0}
STATE = ["x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "p", "q", "r", "w1", "w2", "w3", "w4"]


@pytest.fixture
def quad(fmu):
    plants = []

    def make(start=None, outputs=STATE + ["ax", "ay", "az", "on_ground", "yaw", "roll", "pitch"]):
        p = Plant(fmu("quadrotor"), name="quad")
        p.bind(["m1", "m2", "m3", "m4"], outputs)
        p.reset(0.0, dict(start or {}), 1e9)
        plants.append(p)
        return p

    yield make
    for p in plants:
        p.close()


def run(p, commands, steps, h=0.004, t0=0.0):
    out = []
    for k in range(steps):
        p.u[:] = commands
        p.step(t0 + k * h, h)
        out.append(p.y.copy())
    return np.array(out)


def col(p, name):
    return p.outputs.index(name)


def test_hover_thrust_equals_weight_at_half_command(quad):
    """The documented hover point: four motors at command 0.5 carry the weight."""
    p = quad({**QUIET, "z0": -20.0, "drag_lin": 0.0, "drag_quad": 0.0})
    md = {v.name: float(v.start) for v in p.md.modelVariables if v.causality == "parameter" and v.start is not None}
    assert 4 * md["k_f"] * (0.5 * md["w_max"]) ** 2 == pytest.approx(md["mass"] * G, rel=1e-4)
    y = run(p, [0.5] * 4, 500)  # 2 s: the motor lag has settled (tau 0.02 s) after 0.4 s
    vz = y[:, col(p, "vz")]
    assert abs(vz[-1] - vz[250]) < 2e-4  # no vertical acceleration left (< 1e-4 m/s^2)
    assert y[-1, col(p, "az")] == pytest.approx(-G, rel=1e-4)  # specific force: the thrust, -g


def test_free_fall(quad):
    p = quad({**QUIET, "z0": -100.0, "drag_lin": 0.0, "drag_quad": 0.0})
    y = run(p, [0.0] * 4, 250)
    t = 0.004 * np.arange(1, 251)
    np.testing.assert_allclose(y[:, col(p, "z")], -100.0 + 0.5 * G * t**2, rtol=0, atol=1e-9)
    np.testing.assert_allclose(y[:, col(p, "vz")], G * t, rtol=0, atol=1e-9)
    assert np.all(np.abs(y[:, col(p, "az")]) < 1e-12)  # weightless


def test_pure_yaw_torque(quad):
    """Counter-clockwise rotors (1, 2) faster than the clockwise ones (3, 4) yaw the body to the right
    at 2 k_m (w_a^2 - w_b^2) / Izz; no roll or pitch."""
    p = quad({**QUIET, "z0": -1000.0, "drag_lin": 0.0, "drag_quad": 0.0, "drag_ang": 0.0})
    a, b = 0.55, 0.45
    y = run(p, [a, a, b, b], 500)  # motors settle
    md = {v.name: float(v.start) for v in p.md.modelVariables if v.causality == "parameter" and v.start is not None}
    wa, wb = a * md["w_max"], b * md["w_max"]
    expected = 2 * md["k_m"] * (wa**2 - wb**2) / md["Izz"]
    r = y[:, col(p, "r")]
    assert (r[-1] - r[-101]) / (100 * 0.004) == pytest.approx(expected, rel=1e-6)
    assert np.abs(y[:, [col(p, "roll"), col(p, "pitch"), col(p, "p"), col(p, "q")]]).max() < 1e-12


def _rhs(s, cmd, prm):
    """The rigid-body equations of quadrotor.c's docstring, written again in numpy."""
    v, q, w, rot = s[3:6], s[6:10], s[10:13], s[13:17]
    qw, qx, qy, qz = q
    R = np.array([[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
                  [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
                  [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)]])
    F = prm["k_f"] * rot**2
    d = prm["arm_length"] / math.sqrt(2)
    xs, ys, yaw = np.array([1, -1, 1, -1]) * d, np.array([1, -1, -1, 1]) * d, np.array([1, 1, -1, -1])
    tau = np.array([-(ys * F).sum(), (xs * F).sum(), (yaw * prm["k_m"] * rot**2).sum()])
    va = v
    drag = -(prm["drag_lin"] + prm["drag_quad"] * np.linalg.norm(va)) * va
    acc = (R @ np.array([0, 0, -F.sum()]) + drag) / prm["mass"] + np.array([0, 0, G])
    Omega = np.array([[0, -w[0], -w[1], -w[2]], [w[0], 0, w[2], -w[1]], [w[1], -w[2], 0, w[0]],
                      [w[2], w[1], -w[0], 0]])
    I = np.array([prm["Ixx"], prm["Iyy"], prm["Izz"]])
    dw = (tau - np.cross(w, I * w) - prm["drag_ang"] * w) / I
    drot = (np.clip(cmd, 0, 1) * prm["w_max"] - rot) / prm["tau_motor"]
    return np.concatenate([v, acc, 0.5 * Omega @ q, dw, drot])


def test_roll_step_against_an_independent_integration(quad):
    """A roll step (right motors slower) from hover, compared with RK4 on the same equations in numpy
    at the same substep: every state to 1e-9 over 1 s, noise off."""
    p = quad({**QUIET, "z0": -50.0})
    prm = {v.name: float(v.start) for v in p.md.modelVariables if v.causality == "parameter" and v.start is not None}
    s = np.zeros(17)
    s[2], s[6] = -50.0, 1.0
    h, sub = 0.004, 4
    y_fmu, y_ref = [], []
    for k in range(250):
        cmd = np.array([0.5] * 4) if k < 50 else np.array([0.48, 0.52, 0.52, 0.48])  # 1, 4 on the right
        p.u[:] = cmd
        p.step(k * h, h)
        y_fmu.append(p.y[[col(p, n) for n in STATE]].copy())
        dt = h / sub
        for _ in range(sub):
            k1 = _rhs(s, cmd, prm)
            k2 = _rhs(s + 0.5 * dt * k1, cmd, prm)
            k3 = _rhs(s + 0.5 * dt * k2, cmd, prm)
            k4 = _rhs(s + dt * k3, cmd, prm)
            s = s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            s[6:10] /= np.linalg.norm(s[6:10])
        y_ref.append(s.copy())
    y_fmu, y_ref = np.array(y_fmu), np.array(y_ref)
    np.testing.assert_allclose(y_fmu, y_ref, rtol=0, atol=1e-9)
    assert y_fmu[-1, STATE.index("p")] > 0.1  # the right side went down: positive roll (FRD)


def test_rests_on_the_ground_without_sinking_or_jitter(quad):
    p = quad()
    y = run(p, [0.3] * 4, 1000)  # below hover thrust: it stays down
    assert np.all(y[:, col(p, "z")] == 0.0) and np.all(y[:, col(p, "vz")] == 0.0)
    assert np.all(y[:, col(p, "on_ground")] == 1.0)
    np.testing.assert_array_equal(y[:, [col(p, "ax"), col(p, "ay"), col(p, "az")]],
                                  np.tile([0.0, 0.0, -G], (1000, 1)))
    y = run(p, [0.6] * 4, 250, t0=4.0)  # above it: lifts off
    assert y[-1, col(p, "z")] < -0.5 and y[-1, col(p, "on_ground")] == 0.0


def test_sensor_noise_statistics_and_rates(quad):
    """At rest: the accelerometer's z mean is -g and its standard deviation the parameter's, within 3
    standard errors; the GPS samples at 10 Hz and the IMU at every step."""
    p = quad({"seed": 3}, outputs=["accel_z", "gyro_x", "gps_count", "imu_count", "baro_pressure"])
    n = 5000
    y = run(p, [0.0] * 4, n)
    az, gx = y[:, 0], y[:, 1]
    sigma_a, sigma_g = 0.05, 0.005
    assert abs(az.mean() + G) < 3 * sigma_a / math.sqrt(n)
    assert abs(az.var() / sigma_a**2 - 1) < 3 * math.sqrt(2 / n)
    assert abs(gx.mean()) < 3 * sigma_g / math.sqrt(n) and abs(gx.var() / sigma_g**2 - 1) < 3 * math.sqrt(2 / n)
    assert y[-1, 2] == 1 + 20 * 10 and y[-1, 3] == 1 + n  # 20 s at 10 Hz (and the first sample), every step
    assert len(np.unique(y[:, 4])) > 900  # the barometer is never constant (50 Hz, noisy)


def test_same_seed_same_run_bit_for_bit(quad):
    outs = ["accel_x", "gyro_z", "mag_y", "gps_lat", "baro_pressure", "z"]
    a = run(quad({"seed": 7}, outs), [0.55] * 4, 300)
    b = run(quad({"seed": 7}, outs), [0.55] * 4, 300)
    c = run(quad({"seed": 8}, outs), [0.55] * 4, 300)
    assert np.array_equal(a, b) and not np.array_equal(a[:, :5], c[:, :5])
    assert np.array_equal(a[:, 5], c[:, 5])  # the noise is in the sensors only


def test_fmi3_build_and_fmpy(fmu):
    """The quadrotor is an ordinary FMU: FMPy validates and simulates it, and its FMI 3.0 build runs
    the same flight bit for bit."""
    import fmpy
    from fmpy.validation import validate_fmu

    import fmus

    assert validate_fmu(str(fmu("quadrotor"))) == []
    res = fmpy.simulate_fmu(str(fmu("quadrotor")), stop_time=1.0, output=["z", "az"])
    assert res["z"][-1] == 0.0 and res["az"][-1] == pytest.approx(-G)  # motors off: it rests
    runs = []
    for version in ("2.0", "3.0"):
        p = Plant(fmus.path("quadrotor", fmi_version=version), name="quad")
        p.bind(["m1", "m2", "m3", "m4"], ["z", "accel_x", "gyro_z", "gps_lat"])
        p.reset(0.0, {"seed": 5}, 10.0)
        runs.append(run(p, [0.6, 0.58, 0.6, 0.58], 200))
        p.close()
    assert np.array_equal(runs[0], runs[1])


# ---- faults: tunable parameters set by scenario events -------------------------------------------------
HOVER = {"m1": 0.5, "m2": 0.5, "m3": 0.5, "m4": 0.5, "z0": -20.0}


def fly(tmp_path, events=(), start=None, stop=4.0, seed=1):
    """The quadrotor at hover command from 20 m up, with scenario events; every output recorded."""
    from cosim.observers import MemoryRecorder
    from cosim.run import build_master, checked_plants
    from cosim.scenario import parse

    raw = {"simulation": {"stop_time": stop, "step": 0.004, "seed": seed},
           "plants": {"quad": {"fmu": "quadrotor", "start_values": {**HOVER, **(start or {})}}},
           "events": [{"time": t, "set": f"quad.{v}", "value": x} for t, v, x in events]}
    s = parse(raw, "faults.toml", tmp_path, "faults")
    with checked_plants(s) as plants:
        rec = MemoryRecorder()
        build_master(s, plants).run([rec])
        return rec.result()


def test_a_failed_motor_brings_the_vehicle_down_as_a_crash(tmp_path):
    """motor_eff1 = 0 at 1 s: the thrust is lost on one corner, the vehicle rolls, falls and hits the
    ground faster than crash_speed: crash latches to 1 at the touchdown, impact_speed says how fast,
    and the run ends at its stop time."""
    r = fly(tmp_path, [(1.0, "motor_eff1", 0.0)], stop=6.0)
    t = r["time"]
    assert np.all(r["crash"][t < 1.0] == 0) and r["impact_speed"][0] == 0.0
    touch = np.argmax(r["on_ground"] > 0)
    assert touch > 0 and r["crash"][-1] == 1.0 and r["impact_speed"][-1] > 3.0
    assert np.all(r["crash"][:touch] == 0)
    assert abs(r["roll"][touch - 10]) > 0.3 or abs(r["pitch"][touch - 10]) > 0.3  # it tipped over first
    # a half-efficient motor is a weaker one: the vehicle still holds together for a while, drifting
    half = fly(tmp_path, [(1.0, "motor_eff1", 0.5)], stop=2.0)
    assert np.array_equal(half["x"][half["time"] < 1.0], r["x"][r["time"] < 1.0])
    assert not np.array_equal(half["roll"], fly(tmp_path, stop=2.0)["roll"])


def test_a_soft_landing_is_no_crash(tmp_path):
    r = fly(tmp_path, start={"z0": -0.5, "m1": 0.45, "m2": 0.45, "m3": 0.45, "m4": 0.45}, stop=4.0)
    assert r["on_ground"][-1] == 1.0 and 0 < r["impact_speed"][-1] < 3.0 and r["crash"][-1] == 0.0


def test_gusts_and_seeded_dryden_turbulence(tmp_path):
    """A gust is a wind step for as long as it is set; turbulence is a Dryden process of the given
    intensity, the same for the same seed, drawn from its own stream: the sensors' noise draws keep
    their sequence (a vehicle resting on the ground reads exactly what it reads without turbulence)."""
    calm = fly(tmp_path, start={"drag_quad": 0.0}, stop=3.0)
    gust = fly(tmp_path, [(1.0, "gust_n", 5.0), (2.0, "gust_n", 0.0)], start={"drag_quad": 0.0}, stop=3.0)
    t = gust["time"]
    assert np.array_equal(gust["vx"][t <= 1.0], calm["vx"][t <= 1.0])
    assert gust["vx"][np.searchsorted(t, 2.0)] > 0.2 > 10 * abs(calm["vx"][np.searchsorted(t, 2.0)])
    turb = {"turbulence": 1.5, "turbulence_length": 2.0}  # at hover (1 m/s floor): a 2 s correlation time
    a, b = fly(tmp_path, start=turb, stop=60.0), fly(tmp_path, start=turb, stop=60.0)
    assert np.array_equal(a["turb_n"], b["turb_n"]) and np.array_equal(a["x"], b["x"])
    other = fly(tmp_path, start=turb, stop=60.0, seed=2)
    assert not np.array_equal(a["turb_n"], other["turb_n"])
    for k in ("turb_n", "turb_e", "turb_d"):
        assert 0.8 < np.std(a[k]) / 1.5 < 1.2  # the intensity (a seeded 60 s sample: ~30 correlation times)
    assert not np.array_equal(a["x"], fly(tmp_path, stop=60.0)["x"])  # it pushes the vehicle
    ground = {"z0": 0.0, "m1": 0.0, "m2": 0.0, "m3": 0.0, "m4": 0.0}
    still, windy = fly(tmp_path, start=ground, stop=2.0), fly(tmp_path, start={**ground, **turb}, stop=2.0)
    assert np.std(windy["turb_n"]) > 0.1
    for k in ("accel_x", "gyro_z", "mag_x", "baro_pressure", "gps_lat"):
        assert np.array_equal(still[k], windy[k]), k


def test_gps_loss_and_glitches(tmp_path):
    """gps_fail stops the GPS samples (gps_count holds, gps_fix 0) until it is cleared; an offset jumps
    the reported position, a drift ramps it."""
    r = fly(tmp_path, [(1.0, "gps_fail", 1.0), (2.0, "gps_fail", 0.0)], start=QUIET, stop=3.0)
    t, count = r["time"], r["gps_count"]
    lost = (t > 1.001) & (t < 2.001)  # set from the step at 1 s on, cleared from the step at 2 s
    assert np.all(r["gps_fix"][lost] == 0) and np.all(r["gps_fix"][~lost & (t > 0.1)] == 3)
    assert count[lost].min() == count[lost].max()  # no samples while lost
    assert count[-1] > count[lost].max()  # back after
    g = fly(tmp_path, [(1.0, "gps_offset_n", 10.0), (1.5, "gps_drift_e", 2.0)], start=QUIET, stop=3.0)
    north = (np.radians(g["gps_lat"] - 47.397742)) * 6378137.0 - g["x"]
    east = (np.radians(g["gps_lon"] - 8.545594)) * 6378137.0 * math.cos(math.radians(47.397742)) - g["y"]
    t = g["time"]
    assert np.allclose(north[t < 0.9], 0, atol=1e-6) and np.allclose(north[t > 1.1], 10.0, atol=1e-6)
    assert np.allclose(east[t < 1.5], 0, atol=1e-6) and abs(east[-1] - 3.0) < 1e-6  # 2 m/s from 1.5 s to 3 s


def test_sensor_drift_interference_and_bias_steps(tmp_path):
    quiet_rest = {**QUIET, "z0": 0.0, "m1": 0.0, "m2": 0.0, "m3": 0.0, "m4": 0.0}
    base = fly(tmp_path, start=quiet_rest, stop=2.0)
    f = fly(tmp_path, [(0.5, "baro_drift", 1.0), (1.0, "mag_offset_x", 0.3), (1.0, "accel_bias_z", 0.5),
                       (1.0, "gyro_bias_x", 0.02)], start=quiet_rest, stop=2.0)
    t = f["time"]
    assert np.array_equal(f["baro_pressure"][t < 0.5], base["baro_pressure"][t < 0.5])
    assert f["baro_pressure"][-1] < base["baro_pressure"][-1] - 0.1  # ~1.5 m higher than it is: lower pressure
    late = t > 1.1
    assert np.allclose(f["mag_x"][late] - base["mag_x"][late], 0.3)
    assert np.allclose(f["accel_z"][late] - base["accel_z"][late], 0.5)
    assert np.allclose(f["gyro_x"][late] - base["gyro_x"][late], 0.02)


def test_a_fault_out_of_range_ends_the_run_with_the_reason(tmp_path):
    from base.errors import SimulationError

    with pytest.raises(SimulationError, match="at t = 0.5 s: .*turbulence must be finite and >= 0"):
        fly(tmp_path, [(0.5, "turbulence", -1.0)], stop=1.0)
