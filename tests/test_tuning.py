"""Noise tuning (PSO, GA), the compiled EKF kernel, campaigns (serial and Dask); issue 6."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

from cosim.campaigns.runner import campaign, values
from base.errors import EstimatorError, SimulationError
from estimators.tuning import ga, pso

from tests.conftest import assert_one_line_error

OPT = np.array([0.3, -1.2, 2.0])
BOUNDS = [(-5.0, 5.0)] * 3


def sphere(calls):
    def f(X):
        calls.append(X.copy())
        return ((X - OPT) ** 2).sum(axis=1)
    return f


@pytest.mark.parametrize("method, tol", [(pso, 1e-3), (ga, 0.3)])
def test_optimisers_find_a_known_optimum_inside_the_bounds(method, tol):
    calls = []
    res = method(sphere(calls), BOUNDS, iterations=150, rng=3)
    assert np.abs(res.x - OPT).max() < tol and res.f == pytest.approx(((res.x - OPT) ** 2).sum())
    assert len(res.history) == 150 and all(b <= a for a, b in zip(res.history, res.history[1:]))  # best never worsens
    X = np.concatenate(calls)
    assert X.min() >= -5.0 and X.max() <= 5.0  # every candidate evaluated lies in the box
    assert res.evaluations == len(X)


def test_an_optimum_on_the_boundary_is_reached():
    res = pso(lambda X: np.abs(X - 7.0).sum(axis=1), BOUNDS, iterations=60, rng=0)
    assert np.allclose(res.x, 5.0)


@pytest.mark.parametrize("method", [pso, ga])
def test_same_seed_same_result_other_seed_other_path(method):
    a = method(sphere([]), BOUNDS, iterations=20, rng=11)
    b = method(sphere([]), BOUNDS, iterations=20, rng=11)
    c = method(sphere([]), BOUNDS, iterations=20, rng=12)
    assert np.array_equal(a.x, b.x) and a.history == b.history
    assert a.history != c.history


@pytest.mark.parametrize("method", [pso, ga])
def test_a_start_candidate_is_in_the_first_swarm_and_clipped_to_the_box(method):
    calls = []
    res = method(sphere(calls), BOUNDS, iterations=2, rng=4, start=[OPT, np.full(len(OPT), 9.0)])
    assert np.array_equal(calls[0][0], OPT) and np.all(calls[0][1] == 5.0)  # the second clipped onto the face
    assert res.f == 0.0 and np.array_equal(res.x, OPT)
    plain = method(sphere([]), BOUNDS, iterations=2, rng=4)
    assert plain.f > 0.0  # from random candidates alone the optimum is not hit
    with pytest.raises(EstimatorError, match="start must be"):
        method(sphere([]), BOUNDS, iterations=2, start=np.zeros((1, len(OPT) + 1)))


def test_optimiser_input_validation():
    with pytest.raises(EstimatorError, match="bounds"):
        pso(sphere([]), [(1.0, 0.0)], iterations=3)
    with pytest.raises(EstimatorError, match="iterations"):
        pso(sphere([]), BOUNDS, iterations=0)
    with pytest.raises(EstimatorError, match="returned 1 values"):
        ga(lambda X: np.zeros(1), BOUNDS, iterations=2)


# -- the compiled, batched EKF: the same filter as estimators.EKF -----------------------------------

@pytest.fixture(scope="module")
def arm_run():
    from experiments.robot import record

    return record(7, steps=1500)


def test_compiled_ekf_equals_the_python_ekf(arm_run):
    from estimators import EKF, Gaussian
    from estimators.arm import two_link_model
    from estimators.compiled import ekf_arm_mse

    q = np.array([[1e-8, 1e-3, 1e-8, 1e-3], [1e-6, 1e-2, 1e-5, 1e-1]])
    r = np.array([[1e-5, 1e-5], [1e-3, 1e-4]])
    mse, status, xhat = ekf_arm_mse(arm_run, q, r, np.ones((4, 4)), estimates=True, threads=2)
    assert list(status) == [0, 0]
    for b in range(2):
        ekf = EKF(two_link_model(arm_run.dt, np.diag(q[b]), np.diag(r[b])))
        s, _ = ekf.update(Gaussian(np.zeros(4), np.ones((4, 4))), arm_run.z[0])
        xs = [s.mean]
        for k in range(arm_run.tau.shape[0]):
            s, _ = ekf.update(ekf.predict(s, arm_run.tau[k]), arm_run.z[k + 1])
            xs.append(s.mean)
        xs = np.array(xs)
        assert np.abs(xs - xhat[b]).max() < 1e-7
        assert mse[b] == pytest.approx(np.mean((xs[:, [0, 2]] - arm_run.truth) ** 2), rel=1e-7)
    one, _ = ekf_arm_mse(arm_run, q[1:], r[1:], np.ones((4, 4)), threads=1)
    assert one[0] == mse[1]  # batch position and thread count do not change a filter's result


def test_compiled_ekf_reports_a_failing_filter_and_rejects_bad_input(arm_run):
    from estimators.compiled import ArmRun, ekf_arm_mse

    mse, status = ekf_arm_mse(arm_run, np.array([[1e-8, 1e-3, 1e-8, 1e-3], [1e300, 1e300, 1e300, 1e300]]),
                              np.array([[1e-5, 1e-5], [1e-300, 1e-300]]), np.ones((4, 4)))
    assert status[0] == 0 and np.isfinite(mse[0]) and status[1] > 0 and np.isnan(mse[1])
    with pytest.raises(EstimatorError, match=r"q_diag must be \(B, 4\)"):
        ekf_arm_mse(arm_run, np.ones((2, 3)), np.ones((2, 2)), np.ones((4, 4)))
    with pytest.raises(EstimatorError, match="> 0"):
        ekf_arm_mse(arm_run, -np.ones((1, 4)), np.ones((1, 2)), np.ones((4, 4)))
    with pytest.raises(EstimatorError, match="z must have shape"):
        ArmRun(arm_run.tau, arm_run.z[:-1], arm_run.truth, arm_run.dt)


def test_arm_noise_fitness_averages_over_runs_and_makes_failures_infinite(arm_run):
    from estimators.tuning import ArmNoise

    fit = ArmNoise([arm_run, arm_run])
    theta = np.array([np.log10([1e-8, 1e-3, 1e-8, 1e-3, 1e-5, 1e-5]), [300, 300, 300, 300, -300, -300]])
    f = fit(theta)
    assert np.isfinite(f[0]) and f[0] == ArmNoise([arm_run])(theta[:1])[0] and f[1] == np.inf


# -- campaigns: serial and on a local Dask cluster ------------------------------------------------

def stochastic_run(seed: int) -> list[float]:
    """A cheap co-simulation: the stochastic FMU's open-loop run for one seed."""
    from bridge import scenario as sc
    from cosim.observers import MemoryRecorder
    from cosim.run import build_master, checked_plants

    s = sc.load("stochastic").with_simulation(seed=seed, stop_ns=100 * 1_000_000_000)
    with checked_plants(s) as plants:
        rec = MemoryRecorder()
        build_master(s, plants).run([rec])
    return rec.result()["x"].tolist()


def failing_on_three(seed: int) -> list[float]:
    if seed == 3:
        raise SimulationError("plant exploded at t = 1.5 s")
    return stochastic_run(seed)


def test_campaign_is_identical_serial_and_on_a_local_dask_cluster_and_reports_failures():
    seeds = [1, 2, 3, 4]
    serial = campaign(failing_on_three, seeds)
    done = []
    dask = campaign(failing_on_three, seeds, workers=2, progress=lambda n, total: done.append((n, total)))
    assert [o.item for o in dask] == seeds and done[-1] == (4, 4)
    for a, b in zip(serial, dask):
        assert a.ok == b.ok and a.value == b.value  # bit for bit: the run depends on its seed alone
    bad = [o for o in dask if not o.ok]
    assert [o.item for o in bad] == [3] and "plant exploded at t = 1.5 s" in bad[0].error
    assert all(len(o.value) == 101 for o in dask if o.ok)  # the others completed
    with pytest.raises(SimulationError, match=r"1 of 4 runs failed: run 3: plant exploded"):
        values(dask)


def test_campaign_rejects_bad_options(monkeypatch):
    import cosim.campaigns.runner

    monkeypatch.setattr(cosim.campaigns.runner, "CONNECT_TIMEOUT", "1s")
    with pytest.raises(SimulationError, match="not both"):
        campaign(stochastic_run, [1], workers=2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(SimulationError, match="positive integer"):
        campaign(stochastic_run, [1], workers=0)
    with pytest.raises(SimulationError, match="cannot reach the Dask scheduler"):
        campaign(stochastic_run, [1], scheduler="tcp://127.0.0.1:9")


# -- the commands ----------------------------------------------------------------------------------

def test_tune_cli_writes_a_fragment_a_scenario_includes(cli, tmp_path):
    out = tmp_path / "tuned"
    proc = cli("tune", "two_link", "--method", "pso", "--iterations", "3", "--swarm", "4", "--seeds", "1",
               "--heldout", "1", "--out", str(out), "--json", timeout=300)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["seeds"] == [1] and res["heldout_seeds"] == [1001]  # held out: never trained on
    assert res["evaluations"] == 4 * 4 and len(res["history"]) == 3
    assert 0 < res["train_mse"] < 1e-3 and 0 < res["heldout_mse"] < 1e-3
    assert (out / "convergence.png").is_file() and json.loads((out / "result.json").read_text())["q"] == res["q"]
    frag = tomllib.loads((out / "tuned.toml").read_text())["estimator"]
    assert frag["filter"] == "ekf" and frag["q"] == res["q"] and frag["r"] == res["r"]
    # a scenario includes it and runs with it (its [estimator] is then reported as the baseline)
    from bridge import scenario as sc

    scen = tmp_path / "arm.toml"
    scen.write_text('include = ["tuned/tuned.toml"]\n' + sc.builtin_path("two_link").read_text())
    loaded = sc.load(scen)
    est = loaded.section("estimator")
    assert est.q == tuple(res["q"]) and est.r == tuple(res["r"])


def test_tune_cli_bad_input(cli, tmp_path):
    assert_one_line_error(cli("tune", "stochastic", "--iterations", "2"), "tunes the arm's EKF", "tau1")
    assert_one_line_error(cli("tune", "two_link", "--swarm", "1"), "--swarm must be at least 2")
    assert_one_line_error(cli("tune", "two_link", "--seeds", "1000"), "below 1000")
    assert_one_line_error(cli("tune", "two_link", "--objective", "tracking"), "needs --fitness closed-loop")


def test_reproduce_pso_short():
    from experiments import pso as ep

    out = ep.reproduce(seeds=1, heldout=1, budgets=(2, 4))
    assert set(out["hand"]) == {"case1", "case2", "case3", "case4"}
    assert set(out["pso"]) == set(out["ga"]) == {"2", "4"}
    assert all(0 < v < 1e-3 for m in ("pso", "ga") for v in out[m].values())
    assert set(out["heldout"]) >= {"hand_best", "pso", "ga"} and out["wall_s"] > 0
    assert out["heldout_seeds"] == [1001] and "Table 3" in ep.table(out)


@pytest.mark.slow
def test_reproduce_pso_cli(cli):
    # a swarm of 8 (paper B: 20): every budget of its tables, the held-out check, in a third of the filters
    proc = cli("reproduce", "pso", "--swarm", "8", "--seeds", "1", "--heldout", "2", "--json", timeout=600)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert set(out["pso"]) == {"5", "10", "50", "100"} and set(out["ga"]) == {"5", "10", "50", "100"}
    assert out["swarm"] == 8 and "swarm 8" in proc.stdout
    # the tuned filter beats the best of the paper's hand-picked cases on seeds it never saw
    assert out["heldout"]["pso"] < out["heldout"]["hand_best"]
    assert "paper" in proc.stdout and "held-out" in proc.stdout


@pytest.mark.parametrize("objective", ["estimate", "tracking"])
@pytest.mark.slow
def test_tune_with_the_filter_in_the_loop(cli, tmp_path, objective):
    """--fitness closed-loop: each candidate's EKF flies experiment B (one co-simulation per candidate
    and seed); its result on a seed equals that co-simulation run on its own."""
    from experiments.pso import closed_loop_mse

    proc = cli("tune", "two_link", "--fitness", "closed-loop", "--objective", objective, "--iterations", "2",
               "--swarm", "3", "--seeds", "1", "--heldout", "1", "--out", str(tmp_path), "--json", timeout=300)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["fitness"] == "closed-loop" and res["objective"] == objective and res["evaluations"] == 3 * 3
    assert res["heldout_mse"] == closed_loop_mse((tuple(res["log10"]), 1001), objective=objective)
    assert proc.stderr == ""  # no floating-point warnings from candidates that diverge


def test_campaign_on_an_existing_dask_cluster_by_its_scheduler_address():
    """--scheduler tcp://HOST:PORT: a cluster started elsewhere (here: in this process, on loopback)."""
    import logging

    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR) as cluster:
        remote = campaign(stochastic_run, [5, 6], scheduler=cluster.scheduler_address)
    assert [o.value for o in remote] == [stochastic_run(5), stochastic_run(6)]


def test_compiled_ekf_with_the_disturbance_states_equals_the_python_ekf(arm_run):
    from estimators import EKF, Gaussian
    from estimators.arm import two_link_model
    from estimators.compiled import ekf_arm_mse

    q, r = np.array([1e-8, 1e-4, 1e-8, 1e-4, 1e-2, 1e-2]), np.array([1e-5, 1e-5])
    P0 = np.eye(6)
    P0[:4, :4] = 1.0
    mse, status, xhat = ekf_arm_mse(arm_run, q[None], r[None], P0, estimates=True)
    ekf = EKF(two_link_model(arm_run.dt, np.diag(q), np.diag(r), disturbance=True))
    s, _ = ekf.update(Gaussian(np.zeros(6), P0), arm_run.z[0])
    xs = [s.mean]
    for k in range(arm_run.tau.shape[0]):
        s, _ = ekf.update(ekf.predict(s, arm_run.tau[k]), arm_run.z[k + 1])
        xs.append(s.mean)
    # equal to rounding, relative to the state's size (the disturbance estimate reaches -8.6 in the transient
    # from the singular P0, where rounding in the central differences is amplified most)
    assert status[0] == 0 and (np.abs(np.array(xs) - xhat[0]) / np.maximum(1.0, np.abs(xhat[0]))).max() < 1e-7


def test_tune_the_disturbance_ekf_of_the_mavlink_robot_scenario(cli, tmp_path):
    """two_link_robot's [estimator] is the 6-state filter: tune searches its 8 entries and writes them
    back with the model, and reports the scenario's own Q, R beside."""
    proc = cli("tune", "two_link_robot", "--iterations", "2", "--swarm", "3", "--seeds", "1", "--heldout", "1",
               "--out", str(tmp_path), "--json", timeout=300)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["model"] == "two_link_disturbance" and len(res["q"]) == 6 and len(res["log10"]) == 8
    own = res["scenario_estimator"]
    assert own["train_mse"] > 0 and own["in_box"]
    assert res["train_mse"] <= own["train_mse"]  # the scenario's own setting starts in the swarm
    frag = tomllib.loads((tmp_path / "tuned.toml").read_text())["estimator"]
    assert frag["model"] == "two_link_disturbance" and len(frag["q"]) == 6
