"""tune: the full PSO of paper B (swarm 20 x 100 iterations x 4000 EKF steps) against pyswarms + filterpy.

Both sides tune the same thing on the same data: log10 of the diagonals of Q and R of the arm's
plain EKF (P0 = ones(4, 4)), fitness = position MSE over one recorded closed-loop run of
experiment B (4000 steps, seed 1). Ours: ``estimators.tuning.pso`` with the compiled, batched
evaluation (``estimators.tuning.ArmNoise``), 20 + 20 x 100 = 2020 filter runs. Anchor: pyswarms'
GlobalBestPSO (c1 = 1.5, c2 = 2, w = 0.65, the same bounds) with an objective that runs filterpy's
ExtendedKalmanFilter once per particle (the model's central-difference Jacobian, as ours). The
anchor runs a scaled-down budget (``--steps`` iterations, default 1: 20 filter runs) and its time is
extrapolated linearly to the 2020 filter runs of the full PSO; the output says so. The same fitness
is computed by both for one candidate as a check (``anchor_fitness_rel_diff``).

Ratio: ``pso_speedup_vs_pyswarms_filterpy`` = the anchor's (extrapolated) time / ours (target >= 100).
"""

from __future__ import annotations

import statistics
import time

import numpy as np

ITERATIONS, SWARM = 100, 20


def data():
    from experiments.robot import record

    return record(1)


def filterpy_mse(run, q, r) -> float:
    from filterpy.kalman import ExtendedKalmanFilter

    from estimators.arm import H_ARM, two_link_model

    m = two_link_model(run.dt, np.diag(q), np.diag(r))
    H = H_ARM  # z = [q1, q2]
    f = ExtendedKalmanFilter(4, 2)
    f.x, f.P, f.Q, f.R = np.zeros((4, 1)), np.ones((4, 4)), m.Q, m.R
    f.update(run.z[0][:, None], lambda x: H, lambda x: H @ x)
    err = [(f.x[[0, 2], 0] - run.truth[0])]
    for k in range(run.tau.shape[0]):
        u = run.tau[k]
        f.F = m.jacobian_f(f.x[:, 0], u)
        f.x = m.fx(f.x[:, 0], u, run.dt)[:, None]
        f.P = f.F @ f.P @ f.F.T + f.Q
        f.update(run.z[k + 1][:, None], lambda x: H, lambda x: H @ x)
        err.append(f.x[[0, 2], 0] - run.truth[k + 1])
    e = np.array(err)
    return float(np.mean(e ** 2)) if np.all(np.isfinite(e)) else float("inf")


def ours(run) -> tuple[float, int, float]:
    from experiments.pso import bounds
    from estimators.tuning import ArmNoise, pso

    fit = ArmNoise([run])
    t0 = time.perf_counter()
    res = pso(fit, bounds(), iterations=ITERATIONS, swarm=SWARM, rng=1)
    return time.perf_counter() - t0, fit.evaluations, res.f


def anchor(run, iterations: int) -> tuple[float, int]:
    import contextlib
    import tempfile

    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):  # pyswarms writes report.log into the cwd
        return _anchor(run, iterations)


def _anchor(run, iterations: int) -> tuple[float, int]:
    import pyswarms as ps

    from experiments.pso import bounds

    lo, hi = np.array(bounds()).T
    count = [0]

    def cost(X):
        out = []
        for th in X:
            out.append(filterpy_mse(run, 10.0 ** th[:4], 10.0 ** th[4:]))
            count[0] += 1
        return np.array(out)

    opt = ps.single.GlobalBestPSO(n_particles=SWARM, dimensions=6, options={"c1": 1.5, "c2": 2.0, "w": 0.65},
                                  bounds=(lo, hi))
    t0 = time.perf_counter()
    opt.optimize(cost, iters=iterations, verbose=False)
    return time.perf_counter() - t0, count[0]


def run(rounds: int = 1, steps: int = 1) -> dict:
    from estimators.compiled import ekf_arm_mse

    import logging

    logging.getLogger("pyswarms").setLevel(logging.ERROR)
    data_run = data()
    q, r = np.array([1e-8, 1e-3, 1e-8, 1e-3]), np.array([1e-5, 1e-5])
    ref = filterpy_mse(data_run, q, r)
    mine = float(ekf_arm_mse(data_run, q[None], r[None], np.ones((4, 4)))[0][0])
    t_ours, t_anchor, per_anchor = [], [], []
    evals = anchor_evals = 0
    best = None
    for _ in range(rounds):
        t, evals, best = ours(data_run)
        t_ours.append(t)
        ta, anchor_evals = anchor(data_run, steps)
        t_anchor.append(ta)
        per_anchor.append(ta / anchor_evals)
    ours_s = statistics.median(t_ours)
    anchor_full = statistics.median(per_anchor) * evals
    return {"bench": "tune", "rounds": rounds,
            "ours_s": ours_s, "ours_filter_runs": evals, "ours_best_mse": best,
            "anchor_s_measured": statistics.median(t_anchor), "anchor_filter_runs_measured": anchor_evals,
            "anchor_s_extrapolated": anchor_full,
            "anchor_note": f"pyswarms + filterpy ran {anchor_evals} filter runs ({steps} iteration(s)); "
                           f"extrapolated linearly to {evals}",
            "anchor_fitness_rel_diff": abs(mine - ref) / ref,
            "ratios": {"pso_speedup_vs_pyswarms_filterpy": anchor_full / ours_s},
            "targets": {"pso_speedup_vs_pyswarms_filterpy": ">= 100"}}


def table(r: dict) -> str:
    ratio = r["ratios"]["pso_speedup_vs_pyswarms_filterpy"]
    return "\n".join([
        f"tune: PSO swarm {SWARM} x {ITERATIONS} iterations x 4000 EKF steps ({r['ours_filter_runs']} filter runs)",
        f"  fmulink (compiled, batched):   {r['ours_s']:8.2f} s   best MSE {r['ours_best_mse']:.4g}",
        f"  pyswarms + filterpy:           {r['anchor_s_extrapolated']:8.1f} s   ({r['anchor_note']}: "
        f"{r['anchor_s_measured']:.1f} s measured)",
        f"  same fitness on both sides: relative difference {r['anchor_fitness_rel_diff']:.1e}",
        f"  pso_speedup_vs_pyswarms_filterpy {ratio:.0f} (target >= 100: {'met' if ratio >= 100 else 'NOT met'})"])
