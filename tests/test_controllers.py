"""The controllers available so far: waypoint sequencing and the joint PD (validated limits)."""

from __future__ import annotations

import math

import pytest

from controllers.pd import JointPD
from controllers.waypoints import WaypointMission


def test_waypoint_mission_sequences_and_holds_the_last():
    m = WaypointMission([(5.0, 0.0), (5.0, 5.0)], acceptance_radius=0.5)
    assert not m.finished
    assert m(0.0, (0.0, 0.0, 0.0)) == (5.0, 0.0)
    assert m(1.0, (4.8, 0.1, 0.0)) == (5.0, 5.0)  # within 0.5 m: next waypoint
    assert m(2.0, (5.0, 4.9, 0.0)) == (5.0, 5.0) and m.finished
    m.reset()
    assert m.index == 0 and not m.finished


@pytest.mark.parametrize("args, needle", [(([],), "at least one"), (([(1.0,)],), r"\[north, east\]"),
                                          (([(1.0, 2.0, 3.0, 4.0, 5.0)],), "yaw_deg"),
                                          (([(0.0, math.nan)],), "finite"), (([(0, 0)], 0.0), "positive")])
def test_waypoint_mission_validation(args, needle):
    with pytest.raises(ValueError, match=needle):
        WaypointMission(*args)


def test_a_waypoint_with_an_altitude_is_reached_there_and_a_yaw_is_held_not_waited_for():
    """base.waypoints: [north, east, altitude] is reached within the radius of the altitude too; a yaw is sent
    with its waypoint, and the mission goes on once the position is reached (the telemetry: north, east,
    yaw, altitude)."""
    m = WaypointMission([(2.0, 0.0, 5.0, 0.0), (2.0, 0.0, 7.0, 0.0), (2.0, 0.0, 7.0, 90.0)], acceptance_radius=0.3)
    assert m(0.0, (0.0, 0.0, 0.0, 5.0)) == (2.0, 0.0, 5.0, 0.0)
    assert m(1.0, (2.0, 0.1, 0.0, 5.1)) == (2.0, 0.0, 7.0, 0.0)  # there: the step up is next
    assert m(2.0, (2.0, 0.0, 0.0, 6.0)) == (2.0, 0.0, 7.0, 0.0) and not m.finished  # 1 m low: not yet
    assert m(3.0, (2.0, 0.0, 0.0, 6.8)) == (2.0, 0.0, 7.0, 90.0) and m.finished  # the yaw: sent, not waited for
    from base import waypoints

    assert waypoints.parse([[1, 2], [1, 2, 3], [1, 2, 3, 4]]) == ((1.0, 2.0), (1.0, 2.0, 3.0), (1.0, 2.0, 3.0, 4.0))
    assert waypoints.parse([[1]]) is None and waypoints.parse([[1, 2, 3, 4, 5]]) is None
    assert waypoints.parse([[True, 2]]) is None and waypoints.parse([]) is None
    assert not waypoints.reached((0.0, 0.0, 5.0), 0.0, 0.0, 4.5, 0.3) and waypoints.reached((0.0, 0.0), 0.0, 0.0, 4.5, 0.3)


def test_joint_pd_law_and_saturation():
    pd = JointPD([100.0, 50.0], [10.0, 5.0], [20.0, 30.0])
    tau = pd(0.0, [0.0, 0.0, 0.0, 0.0], [0.1, 0.2])
    assert tau == pytest.approx([10.0, 10.0])
    assert pd(0.0, [0.0, 0.0, -1.0, 0.0], [1.0, 1.0]) == [20.0, 30.0]  # clipped at the limits
    assert pd(0.0, [0.0, 0.0, 100.0, 0.0], [0.0, 0.0]) == [-20.0, 0.0]


@pytest.mark.parametrize("kw, needle", [(dict(kp=[1.0], kd=[1.0, 2.0]), "one length"),
                                        (dict(kp=[-1.0], kd=[1.0]), ">= 0"),
                                        (dict(kp=[1.0], kd=[1.0], limit=0.0), "positive")])
def test_joint_pd_validation(kw, needle):
    with pytest.raises(ValueError, match=needle):
        JointPD(**kw)


# ---- paper B's controllers ---------------------------------------------------------------------

import numpy as np  # noqa: E402

from controllers.robot import FeedbackLinearization, FuzzyGain  # noqa: E402
from estimators.arm import accelerations  # noqa: E402


def test_fuzzy_gain_against_a_hand_computed_table():
    f = FuzzyGain(small=2.0, big=10.0, centre=1.0, width=0.5)
    for s in (-2.0, -1.0, -0.3, 0.0, 0.3, 1.0, 2.0):
        mu = [np.exp(-(((s - c) / 0.5) ** 2)) for c in (-1.0, 0.0, 1.0)]
        expected = (mu[0] * 10 + mu[1] * 2 + mu[2] * 10) / sum(mu)
        assert f(s) == pytest.approx(expected, rel=1e-12)
    assert f(0.0) < 2.5 and f(3.0) == pytest.approx(10.0, rel=1e-6)  # low near the surface, high far from it
    assert f(0.7) == pytest.approx(f(-0.7))  # symmetric rule base
    paper = FuzzyGain(small=2.0, big=10.0, centre=1.0, width=0.5, rule_base="paper")  # as paper B prints it
    for s in (-2.0, -0.3, 0.0, 0.3, 2.0):
        mu = [np.exp(-(((s - c) / 0.5) ** 2)) for c in (-1.0, 0.0, 1.0)]
        assert paper(s) == pytest.approx((mu[0] * 10 + mu[1] * 2 + mu[2] * 2) / sum(mu), rel=1e-12)
    assert paper(-3.0) == pytest.approx(10.0, rel=1e-6) and paper(3.0) == pytest.approx(2.0, rel=1e-6)
    with pytest.raises(ValueError, match="rule_base"):
        FuzzyGain(rule_base="mamdani")


def test_feedback_linearization_cancels_the_nominal_dynamics():
    """On the nominal model, FL's torque gives exactly the designed acceleration v."""
    fl = FeedbackLinearization(k0=200, k1=50)
    x = np.array([0.3, -0.2, 1.1, 0.4])
    ref = (1.0, 1.5)
    tau = fl(0.0, x, ref)
    qdd = accelerations(x, tau)
    e, de = np.array([x[0] - ref[0], x[2] - ref[1]]), np.array([x[1], x[3]])
    np.testing.assert_allclose(qdd, -50 * de - 200 * e, rtol=1e-10)


def test_sliding_condition_outside_the_boundary_layer():
    """Lyapunov: with the sign term on the nominal model, s * s' < 0 wherever |s| is away from 0."""
    fl = FeedbackLinearization(k0=200, k1=50, switching="sign", K=10, lam=5)
    g = np.random.default_rng(3)
    ref = (1.2, 1.6)
    for _ in range(200):
        x = g.uniform([-1, -3, -1, -3], [2, 3, 2, 3])
        s = fl.sliding_surface(x, ref)
        qdd = accelerations(x, fl(0.0, x, ref))
        e, de = np.array([x[0] - ref[0], x[2] - ref[1]]), np.array([x[1], x[3]])
        sdot = qdd + 5 * de
        # s' = -50 e' - 200 e - K sgn(s) + 5 e': the linear part is stable and the switch opposes s
        for i in range(2):
            if abs(s[i]) > 1e-6 and abs(-50 * de[i] - 200 * e[i] + 5 * de[i]) < 10:
                assert s[i] * sdot[i] < 0


def test_controller_validation_and_saturation():
    with pytest.raises(ValueError, match="switching"):
        FeedbackLinearization(switching="magic")
    with pytest.raises(ValueError, match="k0"):
        FeedbackLinearization(k0=-1)
    with pytest.raises(ValueError, match="torque limits"):
        FeedbackLinearization(limit=0)
    with pytest.raises(ValueError, match="rules"):
        FuzzyGain(rules=(1.0, 2.0))
    fl = FeedbackLinearization(limit=[5.0, 3.0])
    assert np.all(np.abs(fl(0.0, np.zeros(4), (3.0, 3.0))) <= [5.0, 3.0])


@pytest.mark.slow
def test_reproduce_robot_cli(cli, tmp_path):
    import json

    proc = cli("reproduce", "robot", "--out", str(tmp_path), "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    v = out["variants"]
    assert set(v) == {"fl", "fl_smc", "fl_smc_fuzzy"} and out["fuzzy_paper_rules"]["rms_deg"] < 0.5
    for r in v.values():  # every variant holds the targets to a fraction of a degree after the disturbance
        assert r["rms_after_2s_deg"] < 0.5 and r["est_mse"] < 1e-5
    assert v["fl_smc"]["rms_deg"] < v["fl"]["rms_deg"]  # the robust term helps under the model error
    # the fuzzy gain halves the chattering at nearly the same tracking error (issue 4's targets)
    assert out["fuzzy_tv_vs_smc"] <= 0.5 and out["fuzzy_rms_vs_smc"] <= 1.1
    # the disturbance states are what makes the difference: the plain EKF's loop tracks far worse
    assert out["plain_ekf"]["fl_smc"]["rms_deg"] > 3 * v["fl_smc"]["rms_deg"]
    assert all((tmp_path / f"{name}.png").is_file() for name in v)
    # over seeds, through the campaign runner: its seed 1 is this single-seed run's, to the bit
    from experiments import robot as eb

    o = eb.over_seeds([1, 2])
    assert o["seeds"] == [1, 2] and o["failed"] == []
    assert o["fuzzy_tv_vs_smc"][0] == out["fuzzy_tv_vs_smc"] and o["fuzzy_rms_vs_smc"][0] == out["fuzzy_rms_vs_smc"]
    assert o["tv_worst"] == max(o["fuzzy_tv_vs_smc"]) and 0 <= o["seeds_meeting_both"] <= 2


# ---- UAV guidance (paper A, A2-A4) ---------------------------------------------------------------

from controllers import maps  # noqa: E402
from experiments import uav as experiment_uav  # noqa: E402
from controllers.guidance import AirVelocityGuidance, TrackingLaw  # noqa: E402


def test_maps_and_reference_clear_the_obstacles():
    for name in maps.MAPS:
        m = maps.load_map(name)
        assert m.waypoints.shape == (5, 2) and np.all(np.abs(m.waypoints) <= 10)
        t, x, y, psi, v, w = maps.reference(m)
        assert t[-1] == pytest.approx(400.0) and np.hypot(x[0] - m.waypoints[0, 0], y[0] - m.waypoints[0, 1]) < 1e-9
        assert np.hypot(x[-1] - m.waypoints[-1, 0], y[-1] - m.waypoints[-1, 1]) < 1e-6
        assert maps.clearance(m, x, y).min() > 0.5  # the reference clears every obstacle
        assert v[0] <= 1.5 and np.abs(w).max() <= 0.5  # and is within the vehicle's limits


def test_guidance_laws_respect_the_limits():
    air = AirVelocityGuidance()
    v, w = air(0.0, (0, 0, 0, 0, 0, 0.0, 0.0), (10.0, 10.0, 0.0, 0.1, 0.0))
    assert 0 <= v <= 1.5 and abs(w) <= 0.5
    v, w = air(0.0, (0, 0, 0, 0, 0, 0.1, 0.0), (0.0, 0.0, 0.0, 0.1, 0.0))  # wind = reference: no air speed
    assert v == 0.0
    v, w = air(0.0, (0, 0, 0, 0, 0, 0.2, 0.0), (0.0, 0.0, 0.0, 0.1, 0.0))  # faster tailwind: turn round
    assert v == 0.0 and abs(w) == 0.5
    k = TrackingLaw()
    assert k(0.0, (0, 0, 0), (5.0, 0.0, 0.0, 1.0, 0.0))[0] == 1.5
    with pytest.raises(ValueError, match="kp"):
        AirVelocityGuidance(kp=0)


def test_uav_experiment_short(tmp_path):
    """60 s of each map through the master: centimetre tracking against the wind, no collision."""
    out = experiment_uav.reproduce(seed=1, duration=60.0, plot_dir=tmp_path)
    for e in out["environments"]:
        assert e["mean_err_m"] < 0.05 and e["collisions"] == 0 and e["std_x_m"] < 0.05, e
        assert (tmp_path / f"{e['name']}.png").is_file()


# -- multistep predictive control (paper A eq. 24-28) --------------------------------------------
from controllers.predictive import PredictiveController  # noqa: E402
from estimators import EKF, Gaussian, linear  # noqa: E402


def _scalar_mpc(**kw):
    """x+ = 0.9 x + u, y = x, Q = 0.01, R = 0.04: linear, so the linearised QP is the exact problem."""
    model = linear(np.array([[0.9]]), np.array([[1.0]]), np.array([[0.01]]), np.array([[0.04]]), B=np.array([[1.0]]))
    args = dict(horizon=2, u_min=-1.0, u_max=1.0, y_min=-math.inf, y_max=2.0, p=0.1, C=[[1.0]], w_du=0.5,
                u_nominal=0.0, inputs=lambda v, t, i: v)
    args.update(kw)
    return PredictiveController(EKF(model), **args)


def test_predictive_qp_matches_brute_force_on_a_small_case():
    from scipy.stats import norm

    mpc = _scalar_mpc()
    est = Gaussian(np.array([1.5]), np.array([[0.05]]))
    u = mpc(0.0, est, 3.0)
    # brute force over a fine grid of (v0, v1) on the exact problem
    z = norm.ppf(1 - 0.1 / 2)
    g = np.linspace(-1, 1, 801)
    v0, v1 = np.meshgrid(g, g, indexing="ij")
    m1 = 0.9 * 1.5 + v0
    m2 = 0.9 * m1 + v1
    P1 = 0.81 * 0.05 + 0.01
    P2 = 0.81 * P1 + 0.01
    ok = (m1 + z * math.sqrt(P1 + 0.04) <= 2.0 + 1e-9) & (m2 + z * math.sqrt(P2 + 0.04) <= 2.0 + 1e-9)
    cost = (m1 - 3) ** 2 + (m2 - 3) ** 2 + 0.5 * (v0 ** 2 + (v1 - v0) ** 2)
    cost = np.where(ok, cost, np.inf)
    i = np.unravel_index(np.argmin(cost), cost.shape)
    assert mpc.status.feasible and mpc.status.slack <= 1e-9
    assert abs(mpc.plan[0, 0] - g[i[0]]) < 5e-3 and abs(mpc.plan[1, 0] - g[i[1]]) < 5e-3
    best = cost[i]
    m1, m2 = 0.9 * 1.5 + mpc.plan[0, 0], 0.9 * (0.9 * 1.5 + mpc.plan[0, 0]) + mpc.plan[1, 0]
    ours = (m1 - 3) ** 2 + (m2 - 3) ** 2 + 0.5 * (mpc.plan[0, 0] ** 2 + (mpc.plan[1, 0] - mpc.plan[0, 0]) ** 2)
    assert ours <= best + 1e-6  # at least as good as the best grid point
    assert u[0] == mpc.plan[0, 0] and -1 <= u[0] <= 1


def test_predictive_reports_infeasibility_and_applies_the_least_violating_input():
    mpc = _scalar_mpc(y_max=0.5)
    est = Gaussian(np.array([3.0]), np.array([[0.05]]))  # 0.9 * 3 - 1 = 1.7 > 0.5 whatever the input
    u = mpc(0.0, est, 0.0)
    assert not mpc.status.feasible and mpc.status.slack > 0.5 and mpc.infeasible_steps == 1
    assert u[0] == pytest.approx(-1.0, abs=1e-6)  # pushes down as hard as the box allows
    mpc.reset()
    assert mpc.infeasible_steps == 0 and mpc.status is None


@pytest.mark.parametrize("kw, needle", [(dict(horizon=0), "horizon"), (dict(u_min=1.0, u_max=1.0), "u_min < u_max"),
                                        (dict(y_min=2.0, y_max=1.0), "y_min < y_max"), (dict(p=0.0), "probability"),
                                        (dict(C=[[1.0, 0.0]]), "columns"), (dict(w_du=-1.0), ">= 0")])
def test_predictive_validation(kw, needle):
    with pytest.raises(ValueError, match=needle):
        _scalar_mpc(**kw)


@pytest.mark.slow
def test_uav_experiment_over_seeds_on_a_local_dask_cluster(tmp_path):
    """Several seeds per map through the campaign runner on two Dask workers: the aggregate is built
    from the same flights as in this process (seed 2 alone equals its per-seed entry)."""
    out = experiment_uav.reproduce(seed=1, duration=60.0, seeds=2, workers=2, plot_dir=tmp_path)
    assert out["failed"] == [] and out["seeds"] == [1, 2]
    alone = experiment_uav.reproduce(seed=2, duration=60.0)
    for e, a in zip(out["environments"], alone["environments"]):
        assert e["seeds"] == 2 and [r["seed"] for r in e["per_seed"]] == [1, 2]
        assert e["per_seed"][1] == a  # bit for bit, whichever process flew it
        assert e["mean_err_m"] == pytest.approx(np.mean([r["mean_err_m"] for r in e["per_seed"]]))
        assert e["max_err_m"] == max(r["max_err_m"] for r in e["per_seed"]) and e["collisions"] == 0
        assert (tmp_path / f"{e['name']}.png").is_file()


def test_predictive_control_flies_the_uav_fmu_to_a_point_beside_a_wall():
    """The same controller on the uav (two inputs, box limits of the vehicle) with a CKF in the loop,
    sent to a point behind a wall at east = 2.5 m: it reaches the wall beside the target and never
    crosses it, its measured east position beyond it no more often than p. Afterwards the plant's
    wind (unknown to the filter) pushes it along the wall: with a 0.8 s horizon the unicycle cannot see
    the gain of turning into the wind (a 6 s turn), so where it is at the end depends on round-off and
    is not checked; the approach and the wall are."""
    from dataclasses import replace

    from bridge import scenario as sc
    from cosim.run import driven_session
    from estimators import CKF
    from estimators.uav import uav_model

    dt = 0.1
    base = sc.load("uav_open_loop")
    s = replace(base, events=(), plot=None).with_simulation(stop_ns=25_000_000_000, step_ns=100_000_000, seed=3)
    model = uav_model(dt, np.diag([1e-4, 1e-4, 1e-5, 1e-3, 1e-3]), np.diag([0.05**2, 0.05**2, 0.01**2]))
    ckf = CKF(model)
    mpc = PredictiveController(ckf, horizon=8, u_min=[0.0, -0.5], u_max=[1.5, 0.5],
                               y_max=[math.inf, 2.5, math.inf], p=0.05, C=np.eye(2, 5), w_du=0.1,
                               u_nominal=[0.0, 0.0])
    with driven_session(s, ["v_cmd", "wz_cmd"]) as (session, plant, rec):
        iz = [plant.outputs.index(n) for n in ("px_meas", "py_meas", "psi_meas")]
        est, _ = ckf.update(Gaussian(np.zeros(5), np.diag([0.01, 0.01, 0.01, 0.01, 0.01])), plant.y[iz])
        cmds, east = [], []
        while not session.done:
            u = mpc(session.t_ns / 1e9, est, (3.0, 3.0))
            plant.u[:] = u
            session.step()
            est, _ = ckf.update(ckf.predict(est, u), plant.y[iz])
            cmds.append(u)
            east.append(plant.y[iz][1])
    r = rec.result()
    cmds = np.array(cmds)
    assert np.all(cmds[:, 0] >= -1e-9) and np.all(cmds[:, 0] <= 1.5 + 1e-9) and np.all(np.abs(cmds[:, 1]) <= 0.5 + 1e-9)
    px, py = np.asarray(r["px"]), np.asarray(r["py"])
    assert np.hypot(px - 3.0, py - 2.5).min() < 0.3  # as close as the wall lets it (0.16 m here)
    assert 2.2 < py.max() < 2.5  # pressed against the wall, never beyond it (true position)
    assert np.mean(np.array(east) > 2.5) <= 0.05
    assert mpc.infeasible_steps < 0.05 * mpc.calls  # the few plans that cannot keep off the wall are counted
