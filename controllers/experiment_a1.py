"""Paper A's experiment A1 with its closed loop, "CKF3": adaptive CKF + multistep predictive control.

``fmulink reproduce ckf`` runs the open-loop filters of :mod:`estimators.a1` (CKF, SR-CKF, adaptive
CKF on the recorded FMU runs) and then, per seed, this closed loop through the co-simulation master:
the ``stochastic`` FMU's input r is driven by a :class:`controllers.predictive.PredictiveController`
planning on the adaptive CKF's (same settings as CKF2) predicted mean and covariance; the disturbance
burst s stays unknown to filter and controller. Each sample k: r_k = mpc(k, estimate), the master
steps the plant, the filter predicts with r_k and updates with y_{k+1}.

Project decisions (paper A is silent or damaged; SPEC.md "Controllers"):
- Objective: hold x at 4 (the middle of the open-loop range [1.3, 5.8], where the output y = x^2/20
  is informative: dy/dx = x/10), inputs r in [-2, 6] (r = 2 +- 4), outputs y in [0.2, 1.8]
  (x in [2, 6]) with probability 1 - p, p = 0.05, horizon 5. These were fixed before any run.
- The "feedback" against the unknown disturbance: an estimate d_hat, the integral of the filter's
  corrections d_hat += gamma (x_hat[k|k] - x_hat[k|k-1]), gamma = 0.3, enters filter and controller
  as a known input next to r (offset-free predictive control with an integrating disturbance model).
  gamma was picked from {0, 0.3, 0.5} on seeds 1-10 (0 leaves x 1.2 away from 4 during the burst and
  ~5 % of the plans infeasible).
- CKF3's RMSE is the filter's error on the closed-loop trajectory, which is not the open-loop one:
  the controller keeps x where the measurement is informative, which is how it helps the estimate.

Reported besides RMSE/estRMSE: the share of samples whose measured y lies outside [0.2, 1.8]
(against p), the plans the controller reported infeasible, and the tracking error.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from estimators import Gaussian
from estimators import a1
from estimators.filters import AdaptiveCKF

from .predictive import PredictiveController

# one SQP iteration per sample (the plan re-linearised around the last one each sample): on seeds 1-20
# two iterations give RMSE 0.20947 against 0.20946 and flag 1 plan infeasible instead of 20 of 13000,
# at twice the time
MPC_A1 = dict(horizon=5, u_min=-2.0, u_max=6.0, y_min=0.2, y_max=1.8, p=0.05, iterations=1)
X_REF = 4.0
GAMMA = 0.3  # gain of the disturbance estimate


def run(seed: int, matched: bool = False, gamma: float = GAMMA) -> dict:
    """One closed-loop run; returns the arrays (k = 0..650) and the controller's counts."""
    from bridge import scenario as sc
    from bridge.run import driven_session

    base = sc.load("stochastic")
    spec = base.plants[0]
    sv = {k: v for k, v in spec.start_values.items() if k != "r"}
    s = replace(base, plants=(replace(spec, start_values=sv),)).with_simulation(seed=seed)
    p = a1.plants_params(base)
    model = a1.plant_model(p["Qw"] if matched else p["Qw"] / 4, p["Rv"], p["a"], p["b"], p["c"], p["omega"])
    ackf = AdaptiveCKF(model, **a1.ACKF_A1)
    d_hat = np.zeros(1)

    def inputs(v, t, i):  # the model's input [r + d_hat, k] at step i of the horizon from sample t
        return np.concatenate([v + d_hat, np.full(v.shape[:-1] + (1,), t + i)], axis=-1)

    mpc = PredictiveController(ackf, C=[[1.0]], u_nominal=p["r"], inputs=inputs, **MPC_A1)
    with driven_session(s, ["r"]) as (session, plant, rec):
        iy = plant.outputs.index("y")
        est = Gaussian(np.array([p["x0"]]), np.array([[1.0]]))
        x_hat, P, r_applied = [est.mean[0]], [est.cov[0, 0]], []
        k = 0
        while not session.done:
            r = float(mpc(float(k), est, X_REF)[0])
            plant.u[:] = [r]
            session.step()
            prior = ackf.predict(est, np.array([r + d_hat[0], float(k)]))
            est, _ = ackf.update(prior, plant.y[iy:iy + 1])
            d_hat += gamma * (est.mean - prior.mean)
            x_hat.append(est.mean[0])
            P.append(est.cov[0, 0])
            r_applied.append(r)
            k += 1
    res = rec.result()
    return {"x": res["x"], "y": res["y"], "x_hat": np.array(x_hat), "P": np.array(P), "r": np.array(r_applied),
            "infeasible": mpc.infeasible_steps, "plans": mpc.calls}


def closed_loop(runs: int = 100, matched: bool = False, seed0: int = 1, workers: int | None = None,
                scheduler: str | None = None) -> dict:
    """CKF3 over seeds seed0..seed0+runs-1, as the ``ckf3`` entry of ``reproduce ckf``'s JSON: one
    closed-loop co-simulation per seed through the campaign runner (in this process, or on Dask with
    ``workers`` / ``scheduler``). Statistics cover the runs that completed; ``failed`` lists the others."""
    from functools import partial

    from bridge.campaign import campaign

    outcomes = campaign(partial(run, matched=matched), [seed0 + i for i in range(runs)], workers, scheduler)
    failed = [{"seed": o.item, "error": o.error} for o in outcomes if not o.ok]
    results = [o.value for o in outcomes if o.ok]
    if not results:
        return {"rmse": None, "est_rmse": None, "failed": failed}
    x = np.array([r["x"] for r in results])
    y = np.array([r["y"] for r in results])
    fr = a1.FilterResult(np.array([r["x_hat"] for r in results]), np.array([r["P"] for r in results]))
    rmse, est = fr.rmse(x), fr.est_rmse()
    outside = (y[:, 1:] < MPC_A1["y_min"]) | (y[:, 1:] > MPC_A1["y_max"])
    return {"rmse": float(rmse[1:].mean()), "est_rmse": float(est[1:].mean()),
            "rows": {"k": a1.ROWS, "rmse": [float(rmse[k]) for k in a1.ROWS],
                     "est_rmse": [float(est[k]) for k in a1.ROWS]},
            "output_violation_rate": float(outside.mean()), "p": MPC_A1["p"],
            "infeasible_plans": int(sum(r["infeasible"] for r in results)),
            "plans": int(sum(r["plans"] for r in results)),
            "tracking_rms": float(np.sqrt(np.mean((x[:, 1:] - X_REF) ** 2))),
            "settings": {**MPC_A1, "x_ref": X_REF, "gamma": GAMMA}, "runs": len(results), "failed": failed}


def reproduce(runs: int = 100, matched: bool = False, seed0: int = 1, workers: int | None = None,
              scheduler: str | None = None) -> dict:
    """``fmulink reproduce ckf``: the open-loop filters of A1 and CKF3."""
    out = a1.reproduce(runs, matched, seed0)
    c3 = out["filters"]["ckf3"] = closed_loop(runs, matched, seed0, workers, scheduler)
    out["failed"] = c3["failed"]
    if c3["rmse"] is None:
        return out
    out["ckf3_vs_ackf"] = c3["rmse"] / out["filters"]["ackf"]["rmse"]
    out["targets"].update({"ckf3_below_ackf": c3["rmse"] < out["filters"]["ackf"]["rmse"],
                           "ckf3_violations_within_p": c3["output_violation_rate"] <= c3["p"]})
    return out


def table(out: dict) -> str:
    lines = [a1.table(out)]
    c3 = out["filters"]["ckf3"]
    for f in out.get("failed", []):
        lines.append(f"CKF3 run with seed {f['seed']} FAILED: {f['error']}")
    if c3["rmse"] is None:
        return "\n".join(lines)
    t = out["targets"]
    lines.append(f"CKF3 / adaptive CKF mean RMSE: {out['ckf3_vs_ackf']:.3f} (target < 1: "
                 f"{'met' if t['ckf3_below_ackf'] else 'NOT met'}); measured y outside "
                 f"[{c3['settings']['y_min']}, {c3['settings']['y_max']}] on {100 * c3['output_violation_rate']:.2f} % "
                 f"of samples (p = {c3['p']}: {'met' if t['ckf3_violations_within_p'] else 'NOT met'}); "
                 f"{c3['infeasible_plans']} of {c3['plans']} plans infeasible (least-violation input applied); "
                 f"tracking RMS |x - {c3['settings']['x_ref']}| = {c3['tracking_rms']:.3f}")
    return "\n".join(lines)
