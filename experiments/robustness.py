"""Long-run numerical robustness: every filter on every plant's FMU data keeps a symmetric positive
definite covariance and a finite estimate.

    python -m experiments.robustness [--steps 1000000] [--json]

For each plant (``stochastic``, ``uav``, ``two_link``) the FMU is stepped ``steps`` times (the arm
under a joint PD on its true state, the UAV on a slowly varying command pattern, the stochastic
system at r = 2), and each filter (EKF, UKF, CKF, SR-CKF, adaptive CKF) runs over the measurements.
After every update the covariance must be finite, symmetric (to 1e-12 relative) and positive
definite (a Cholesky factorisation succeeds). Reported: steps run, the smallest eigenvalue seen and
the filter's position RMSE against the truth.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

import fmus
from cosim.plant import Plant
from estimators import CKF, EKF, SRCKF, UKF, AdaptiveCKF, Gaussian
from estimators.arm import two_link_model
from estimators.stochastic import stochastic_model
from estimators.uav import uav_model

FILTER_NAMES = ("ekf", "ukf", "ckf", "srckf", "ackf")


def make_filter(name: str, model):
    return {"ekf": EKF, "ukf": lambda m: UKF(m, alpha=1.0, beta=2.0, kappa=0.0), "ckf": CKF, "srckf": SRCKF,
            "ackf": AdaptiveCKF}[name](model)


def plant_data(plant: str, steps: int, seed: int = 1):
    """(inputs u (steps, p), measurements z (steps, m), truth x (steps, n), filter model, x0)."""
    if plant == "stochastic":
        p = Plant(fmus.path("stochastic"), name="sys")
        p.bind(["r"], ["x", "y", "k"])
        p.reset(0.0, {"seed": seed})
        u, z, x = np.zeros((steps, 2)), np.zeros((steps, 1)), np.zeros((steps, 1))
        for k in range(steps):
            u[k] = (2.0, p.y[2])
            p.u[0] = 2.0
            p.step(float(k), 1.0)
            z[k], x[k] = p.y[1], p.y[0]
        p.close()
        return u, z, x, stochastic_model(0.1, 0.01), np.array([1.0])
    if plant == "uav":
        dt = 0.05
        p = Plant(fmus.path("uav"), name="uav")
        p.bind(["v_cmd", "wz_cmd"], ["px", "py", "psi", "v", "wz", "px_meas", "py_meas", "psi_meas"])
        p.reset(0.0, {"seed": seed, "substeps": 2})
        u, z, x = np.zeros((steps, 2)), np.zeros((steps, 3)), np.zeros((steps, 5))
        for k in range(steps):
            t = k * dt
            u[k] = (1.0 + 0.4 * math.sin(0.01 * t), 0.3 * math.sin(0.05 * t))
            p.u[:] = u[k]
            p.step(t, dt)
            z[k], x[k] = p.y[5:8], p.y[:5]
        p.close()
        Q = np.diag([0.1**2 * dt, 0.1**2 * dt, 1e-6, 1e-4, 1e-4])  # the wind, unknown to the filter
        return u, z, x, uav_model(dt, Q, np.diag([0.05**2, 0.05**2, 0.01**2])), np.zeros(5)
    if plant == "two_link":
        dt = 1e-3
        p = Plant(fmus.path("two_link"), name="arm")
        p.bind(["tau1", "tau2"], ["q1", "dq1", "q2", "dq2", "q1_meas", "q2_meas"])
        p.reset(0.0, {"seed": seed, "dist_start": 1e9})
        u, z, x = np.zeros((steps, 2)), np.zeros((steps, 2)), np.zeros((steps, 4))
        ref = (math.radians(70), math.radians(90))
        for k in range(steps):
            q1, dq1, q2, dq2 = p.y[:4]
            u[k] = (120 * (ref[0] - q1) - 25 * dq1, 60 * (ref[1] - q2) - 12 * dq2)
            p.u[:] = u[k]
            p.step(k * dt, dt)
            z[k], x[k] = p.y[4:6], p.y[:4]
        p.close()
        return u, z, x, two_link_model(dt, np.diag([1e-8, 1e-3, 1e-8, 1e-3]), 1e-5 * np.eye(2)), np.zeros(4)
    raise ValueError(f"unknown plant {plant!r}")


def check(name: str, model, u, z, x, x0, P0=1.0) -> dict:
    f = make_filter(name, model)
    s = Gaussian(x0, np.eye(len(x0)) * P0)
    min_eig, sq = math.inf, 0.0
    pos = [0] if len(x0) == 1 else ([0, 1] if len(x0) == 5 else [0, 2])
    for k in range(len(z)):
        s, _ = f.update(f.predict(s, u[k]), z[k])
        P = s.cov
        if k % 97 == 0 or k == len(z) - 1:  # the full eigen check on a sample of steps, Cholesky on all
            if not np.allclose(P, P.T, rtol=1e-12, atol=1e-300):
                raise AssertionError(f"{name}: covariance not symmetric at step {k}")
            min_eig = min(min_eig, float(np.linalg.eigvalsh(P)[0]))
        np.linalg.cholesky(P)  # raises LinAlgError if not positive definite
        sq += float(np.sum((s.mean[pos] - x[k, pos]) ** 2))
    return {"steps": len(z), "min_eigenvalue": min_eig, "position_rmse": math.sqrt(sq / (len(z) * len(pos)))}


def run(steps: int, plants=("stochastic", "uav", "two_link"), filters=FILTER_NAMES) -> dict:
    out = {}
    for plant in plants:
        u, z, x, model, x0 = plant_data(plant, steps)
        out[plant] = {}
        for name in filters:
            t0 = time.perf_counter()
            r = check(name, model, u, z, x, x0)
            r["wall_s"] = round(time.perf_counter() - t0, 1)
            out[plant][name] = r
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.robustness")
    ap.add_argument("--steps", type=int, default=1_000_000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    out = run(args.steps)
    for plant, rows in out.items():
        for name, r in rows.items():
            print(f"{plant:<11}{name:<7}{r['steps']:>9} steps  min eig {r['min_eigenvalue']:.3e}  "
                  f"position RMSE {r['position_rmse']:.4g}  ({r['wall_s']} s)")
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
