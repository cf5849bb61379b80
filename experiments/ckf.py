"""Paper A's experiment A1 (``fmulink reproduce ckf``): filtering the scalar stochastic system of
eq. 1-2 (SPEC.md, plant 1) open loop, and its closed loop "CKF3": adaptive CKF + multistep
predictive control.

Open loop (:func:`open_loop`). The truth and the measurements come from the ``stochastic`` FMU stepped by the co-simulation master
(``scenarios/stochastic.toml``: r = 2, 650 samples, an unknown disturbance s = 1 for
300 <= k < 350), one run per seed. The filters know the model (a, b, c, omega, G, the input r) but
not s, and are given Qw / 4 (the A1 noise mismatch; ``matched=True`` gives them Qw). Every filter
runs all N seeds at once (one batched filter). Project decisions where the paper is silent: the
prior is x0_hat = x0 = 1 with P0 = 1; the filter predicts x[k] from x[k-1] with the known input of
sample k-1, then updates with y[k], for k = 1..650.

Reported per filter: RMSE_k = sqrt(mean over runs of (x_hat_k - x_k)^2) and
estRMSE_k = sqrt(mean over runs of P_k) at k = 1, 50, ..., 650, and their means over k = 1..650.

Closed loop (:func:`closed_loop`, CKF3). After the open-loop filters, ``fmulink reproduce ckf`` runs, per seed, this closed loop through the co-simulation master:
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

from dataclasses import dataclass, replace
from functools import partial

import fmpy
import numpy as np

from controllers.predictive import PredictiveController
from cosim import scenario as sc
from cosim.campaigns.runner import campaign
from cosim.observers import MemoryRecorder
from cosim.run import build_master, checked_plants, driven_session, resolve_fmu
from estimators import CKF, SRCKF, AdaptiveCKF, Gaussian
from estimators.stochastic import stochastic_model

STEPS = 650
# The adaptive CKF's settings for A1: gated fading (chi-square 0.99), softening 2, Sage-Husa Q with
# forgetting 0.9. Chosen on seeds 1-100 from a grid over rho, softening, Q estimation, b and the gate
# (21 settings met both targets); checked on held-out seeds 1001-1100: 0.770x the CKF mismatched,
# 0.997x matched.
ACKF_A1 = dict(rho=0.95, soften=2.0, estimate=("Q",), b=0.9, gate=0.99)
ROWS = [1] + list(range(50, STEPS + 1, 50))

# The paper's published values (paper A, Table 2: the plain CKF; Table 4: CKF1, CKF2, CKF3), at ROWS.
PAPER = {
    "ckf": {"rmse": [1.4814, 0.2615, 0.5401, 0.3772, 0.1766, 0.8398, 0.1108, 0.5101, 0.2061, 0.1329, 0.8315,
                     0.0792, 0.4848, 0.8426],
            "est_rmse": [0.4266, 0.3123, 0.2632, 0.3267, 0.2483, 0.3103, 0.3307, 0.2606, 0.3203, 0.2519, 0.3078,
                         0.3370, 0.2577, 0.3133]},
    "srckf": {"rmse": [0.8949, 0.4418, 0.4727, 0.2284, 0.1624, 0.8017, 0.1343, 0.4913, 0.2013, 0.1259, 0.8189,
                       0.0801, 0.4830, 0.8362], "mean": 0.404},
    "ackf": {"rmse": [1.3408, 0.3354, 0.3370, 0.3228, 0.1701, 0.4356, 0.1117, 0.2035, 0.2175, 0.1299, 0.3337,
                      0.0757, 1.3408, 0.3354], "mean": 0.3344},
    "ckf3": {"rmse": [1.1951, 0.1829, 0.2069, 0.3042, 0.1746, 0.2242, 0.1212, 0.1005, 0.2187, 0.1340, 0.2297,
                      0.0914, 1.1951, 0.1829], "mean": 0.2654},
}
LABELS = {"ckf": "CKF", "srckf": "SR-CKF (CKF1)", "ackf": "adaptive CKF (CKF2)", "ckf3": "CKF3 (ACKF + MPC)"}


def simulate(runs: int, seed0: int = 1, burst: bool = True):
    """Truth x (runs, 651) and measurements y (runs, 651) from the FMU, seeds seed0..seed0+runs-1
    (``burst=False`` leaves out the unknown disturbance: the filter's model is then exact)."""
    base = sc.load("stochastic")
    if not burst:
        base = replace(base, events=())
    xs, ys = [], []
    with checked_plants(base) as plants:
        for i in range(runs):
            s = base.with_simulation(seed=seed0 + i)
            rec = MemoryRecorder()
            build_master(s, plants).run([rec])
            r = rec.result()
            xs.append(r["x"])
            ys.append(r["y"])
    return np.array(xs), np.array(ys), plants_params(base)


def plants_params(scenario) -> dict:
    md = fmpy.read_model_description(str(resolve_fmu(scenario.plants[0].fmu, scenario.plants[0].base_dir)))
    return {v.name: float(v.start) for v in md.modelVariables if v.causality in ("parameter", "input")}


@dataclass
class FilterResult:
    x_hat: np.ndarray  # (runs, 651)
    P: np.ndarray  # (runs, 651)

    def rmse(self, x: np.ndarray) -> np.ndarray:
        return np.sqrt(np.mean((self.x_hat - x) ** 2, axis=0))

    def est_rmse(self) -> np.ndarray:
        return np.sqrt(np.mean(self.P, axis=0))


def run_filter(f, y: np.ndarray, r: float = 2.0, x0: float = 1.0, P0: float = 1.0) -> FilterResult:
    runs = y.shape[0]
    s = Gaussian(np.full((runs, 1), x0), np.full((runs, 1, 1), P0))
    x_hat, P = [s.mean[:, 0]], [s.cov[:, 0, 0]]
    for k in range(1, y.shape[1]):
        u = np.broadcast_to(np.array([r, k - 1.0]), (runs, 2))
        s, _ = f.update(f.predict(s, u), y[:, k:k + 1])
        x_hat.append(s.mean[:, 0])
        P.append(s.cov[:, 0, 0])
    return FilterResult(np.array(x_hat).T, np.array(P).T)


def open_loop(runs: int = 100, matched: bool = False, seed0: int = 1) -> dict:
    """A1's open-loop filters; the JSON-ready result (see ``fmulink reproduce ckf``)."""
    x, y, p = simulate(runs, seed0)
    Q = p["Qw"] if matched else p["Qw"] / 4
    model = stochastic_model(Q, p["Rv"], p["a"], p["b"], p["c"], p["omega"])
    filters = {"ckf": CKF(model), "srckf": SRCKF(model), "ackf": AdaptiveCKF(model, **ACKF_A1)}
    results = {name: run_filter(f, y, r=p["r"], x0=p["x0"]) for name, f in filters.items()}
    out: dict = {"runs": runs, "matched": matched, "filters": {}}
    for name, res in results.items():
        rmse, est = res.rmse(x), res.est_rmse()
        out["filters"][name] = {"rmse": float(rmse[1:].mean()), "est_rmse": float(est[1:].mean()),
                                "rows": {"k": ROWS, "rmse": [float(rmse[k]) for k in ROWS],
                                         "est_rmse": [float(est[k]) for k in ROWS]}}
    out["filters"]["ckf3"] = None  # the closed loop: closed_loop() adds it
    ck, sr = results["ckf"], results["srckf"]
    rel = np.abs(sr.x_hat - ck.x_hat) / np.maximum(np.abs(ck.x_hat), 1e-300)
    relP = np.abs(sr.P - ck.P) / np.maximum(np.abs(ck.P), 1e-300)
    out["srckf_vs_ckf_max_rel"] = float(max(rel.max(), relP.max()))
    out["ackf_vs_ckf"] = out["filters"]["ackf"]["rmse"] / out["filters"]["ckf"]["rmse"]
    out["targets"] = {"srckf_equals_ckf_1e-9": out["srckf_vs_ckf_max_rel"] <= 1e-9,
                      "ackf_vs_ckf": ("<= 1.02" if matched else "<= 0.8"),
                      "ackf_vs_ckf_met": out["ackf_vs_ckf"] <= (1.02 if matched else 0.8)}
    return out


def open_loop_table(out: dict) -> str:
    lines = [f"paper A, experiment A1: {out['runs']} runs, filters given "
             f"{'the true Qw' if out['matched'] else 'Qw/4 (mismatch)'}; RMSE at k (ours | paper | ours/paper)"]
    names = [n for n in ("ckf", "srckf", "ackf", "ckf3") if out["filters"].get(n)]
    head = f"{'k':>5} " + " ".join(f"{LABELS[n][:30]:>30}" for n in names) + f" {'CKF estRMSE ours|paper':>24}"
    lines.append(head)
    for i, k in enumerate(ROWS):
        cells = []
        for n in names:
            ours, paper = out["filters"][n]["rows"]["rmse"][i], PAPER[n]["rmse"][i]
            cells.append(f"{ours:>9.4f} | {paper:>6.4f} | {ours / paper:>5.2f}")
        est = out["filters"]["ckf"]["rows"]["est_rmse"][i]
        lines.append(f"{k:>5} " + " ".join(f"{c:>30}" for c in cells) + f" {est:>11.4f} | {PAPER['ckf']['est_rmse'][i]:.4f}")
    lines.append("mean  " + " ".join(
        f"{out['filters'][n]['rmse']:>9.4f} | {PAPER[n].get('mean', np.mean(PAPER[n]['rmse'])):>6.4f} | "
        f"{out['filters'][n]['rmse'] / PAPER[n].get('mean', np.mean(PAPER[n]['rmse'])):>5.2f}".rjust(30) for n in names))
    if not out["filters"].get("ckf3"):
        lines.append(f"CKF3 (adaptive CKF + multistep predictive control): not run (experiments.ckf.closed_loop runs it); "
                     f"paper {PAPER['ckf3']['mean']}")
    t = out["targets"]
    lines.append(f"SR-CKF vs CKF, max relative difference: {out['srckf_vs_ckf_max_rel']:.2e} "
                 f"(target <= 1e-9: {'met' if t['srckf_equals_ckf_1e-9'] else 'NOT met'})")
    lines.append(f"adaptive CKF / CKF mean RMSE: {out['ackf_vs_ckf']:.3f} (target {t['ackf_vs_ckf']}: "
                 f"{'met' if t['ackf_vs_ckf_met'] else 'NOT met'})")
    return "\n".join(lines)


# one SQP iteration per sample (the plan re-linearised around the last one each sample): on seeds 1-20
# two iterations give RMSE 0.20947 against 0.20946 and flag 1 plan infeasible instead of 20 of 13000,
# at twice the time
MPC_A1 = dict(horizon=5, u_min=-2.0, u_max=6.0, y_min=0.2, y_max=1.8, p=0.05, iterations=1)
X_REF = 4.0
GAMMA = 0.3  # gain of the disturbance estimate


def run(seed: int, matched: bool = False, gamma: float = GAMMA) -> dict:
    """One closed-loop run; returns the arrays (k = 0..650) and the controller's counts."""
    base = sc.load("stochastic")
    spec = base.plants[0]
    sv = {k: v for k, v in spec.start_values.items() if k != "r"}
    s = replace(base, plants=(replace(spec, start_values=sv),)).with_simulation(seed=seed)
    p = plants_params(base)
    model = stochastic_model(p["Qw"] if matched else p["Qw"] / 4, p["Rv"], p["a"], p["b"], p["c"], p["omega"])
    ackf = AdaptiveCKF(model, **ACKF_A1)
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
    outcomes = campaign(partial(run, matched=matched), [seed0 + i for i in range(runs)], workers, scheduler)
    failed = [{"seed": o.item, "error": o.error} for o in outcomes if not o.ok]
    results = [o.value for o in outcomes if o.ok]
    if not results:
        return {"rmse": None, "est_rmse": None, "failed": failed}
    x = np.array([r["x"] for r in results])
    y = np.array([r["y"] for r in results])
    fr = FilterResult(np.array([r["x_hat"] for r in results]), np.array([r["P"] for r in results]))
    rmse, est = fr.rmse(x), fr.est_rmse()
    outside = (y[:, 1:] < MPC_A1["y_min"]) | (y[:, 1:] > MPC_A1["y_max"])
    return {"rmse": float(rmse[1:].mean()), "est_rmse": float(est[1:].mean()),
            "rows": {"k": ROWS, "rmse": [float(rmse[k]) for k in ROWS],
                     "est_rmse": [float(est[k]) for k in ROWS]},
            "output_violation_rate": float(outside.mean()), "p": MPC_A1["p"],
            "infeasible_plans": int(sum(r["infeasible"] for r in results)),
            "plans": int(sum(r["plans"] for r in results)),
            "tracking_rms": float(np.sqrt(np.mean((x[:, 1:] - X_REF) ** 2))),
            "settings": {**MPC_A1, "x_ref": X_REF, "gamma": GAMMA}, "runs": len(results), "failed": failed}


def reproduce(runs: int = 100, matched: bool = False, seed0: int = 1, workers: int | None = None,
              scheduler: str | None = None) -> dict:
    """``fmulink reproduce ckf``: the open-loop filters of A1 and CKF3."""
    out = open_loop(runs, matched, seed0)
    c3 = out["filters"]["ckf3"] = closed_loop(runs, matched, seed0, workers, scheduler)
    out["failed"] = c3["failed"]
    if c3["rmse"] is None:
        return out
    out["ckf3_vs_ackf"] = c3["rmse"] / out["filters"]["ackf"]["rmse"]
    out["targets"].update({"ckf3_below_ackf": c3["rmse"] < out["filters"]["ackf"]["rmse"],
                           "ckf3_violations_within_p": c3["output_violation_rate"] <= c3["p"]})
    return out


def table(out: dict) -> str:
    lines = [open_loop_table(out)]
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
