"""Paper A's experiment A1: filtering the scalar stochastic system of eq. 1-2 (SPEC.md, plant 1).

The truth and the measurements come from the ``stochastic`` FMU stepped by the co-simulation master
(``scenarios/stochastic.toml``: r = 2, 650 samples, an unknown disturbance s = 1 for
300 <= k < 350), one run per seed. The filters know the model (a, b, c, omega, G, the input r) but
not s, and are given Qw / 4 (the A1 noise mismatch; ``matched=True`` gives them Qw). Every filter
runs all N seeds at once (one batched filter). Project decisions where the paper is silent: the
prior is x0_hat = x0 = 1 with P0 = 1; the filter predicts x[k] from x[k-1] with the known input of
sample k-1, then updates with y[k], for k = 1..650.

Reported per filter: RMSE_k = sqrt(mean over runs of (x_hat_k - x_k)^2) and
estRMSE_k = sqrt(mean over runs of P_k) at k = 1, 50, ..., 650, and their means over k = 1..650.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .filters import CKF, SRCKF, AdaptiveCKF
from .gaussian import Gaussian
from .models import Model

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


def plant_model(Q: float, R: float, a=0.3, b=1.0, c=0.8, omega=1.2) -> Model:
    """The filter's model of eq. 1-2; u = [r, k] (the known input and the sample index)."""

    def fx(x, u, dt):  # one sample per call: dt is not used
        r, k = u[..., :1], u[..., 1:2]
        return a * x + b * x / (1.0 + x * x) + c * np.cos(omega * k) + r

    def F(x, u, dt):
        return (a + b * (1.0 - x * x) / (1.0 + x * x) ** 2)[..., None]

    return Model(fx=fx, hx=lambda x: x * x / 20.0, Q=np.array([[Q]]), R=np.array([[R]]), F=F,
                 H=lambda x: (x / 10.0)[..., None])


def simulate(runs: int, seed0: int = 1, burst: bool = True):
    """Truth x (runs, 651) and measurements y (runs, 651) from the FMU, seeds seed0..seed0+runs-1
    (``burst=False`` leaves out the unknown disturbance: the filter's model is then exact)."""
    from dataclasses import replace

    from bridge import scenario as sc
    from bridge.observers import MemoryRecorder
    from bridge.run import build_master, checked_plants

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
    import fmpy

    from bridge.run import resolve_fmu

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


def reproduce(runs: int = 100, matched: bool = False, seed0: int = 1) -> dict:
    """Run A1; returns the JSON-ready result (see ``fmulink reproduce ckf``)."""
    x, y, p = simulate(runs, seed0)
    Q = p["Qw"] if matched else p["Qw"] / 4
    model = plant_model(Q, p["Rv"], p["a"], p["b"], p["c"], p["omega"])
    filters = {"ckf": CKF(model), "srckf": SRCKF(model), "ackf": AdaptiveCKF(model, **ACKF_A1)}
    results = {name: run_filter(f, y, r=p["r"], x0=p["x0"]) for name, f in filters.items()}
    out: dict = {"runs": runs, "matched": matched, "filters": {}}
    for name, res in results.items():
        rmse, est = res.rmse(x), res.est_rmse()
        out["filters"][name] = {"rmse": float(rmse[1:].mean()), "est_rmse": float(est[1:].mean()),
                                "rows": {"k": ROWS, "rmse": [float(rmse[k]) for k in ROWS],
                                         "est_rmse": [float(est[k]) for k in ROWS]}}
    out["filters"]["ckf3"] = None  # the closed loop: controllers.experiment_a1 adds it
    ck, sr = results["ckf"], results["srckf"]
    rel = np.abs(sr.x_hat - ck.x_hat) / np.maximum(np.abs(ck.x_hat), 1e-300)
    relP = np.abs(sr.P - ck.P) / np.maximum(np.abs(ck.P), 1e-300)
    out["srckf_vs_ckf_max_rel"] = float(max(rel.max(), relP.max()))
    out["ackf_vs_ckf"] = out["filters"]["ackf"]["rmse"] / out["filters"]["ckf"]["rmse"]
    out["targets"] = {"srckf_equals_ckf_1e-9": out["srckf_vs_ckf_max_rel"] <= 1e-9,
                      "ackf_vs_ckf": ("<= 1.02" if matched else "<= 0.8"),
                      "ackf_vs_ckf_met": out["ackf_vs_ckf"] <= (1.02 if matched else 0.8)}
    return out


def table(out: dict) -> str:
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
        lines.append(f"CKF3 (adaptive CKF + multistep predictive control): not run (controllers.experiment_a1 runs it); "
                     f"paper {PAPER['ckf3']['mean']}")
    t = out["targets"]
    lines.append(f"SR-CKF vs CKF, max relative difference: {out['srckf_vs_ckf_max_rel']:.2e} "
                 f"(target <= 1e-9: {'met' if t['srckf_equals_ckf_1e-9'] else 'NOT met'})")
    lines.append(f"adaptive CKF / CKF mean RMSE: {out['ackf_vs_ckf']:.3f} (target {t['ackf_vs_ckf']}: "
                 f"{'met' if t['ackf_vs_ckf_met'] else 'NOT met'})")
    return "\n".join(lines)
