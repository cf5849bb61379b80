"""Paper B's noise tuning (§2.4, §3.2): ``fmulink tune`` and ``fmulink reproduce pso``.

Data: closed-loop runs of experiment B (the arm scenario, FL + SMC + fuzzy with its EKF, see
:mod:`experiments.robot`), one per noise seed, recorded through the campaign runner (so on
Dask with ``workers``/``scheduler``). The tuned filter then re-filters those runs offline, as the
paper does: the paper's plain 4-state EKF on the nominal model, P0 = ones(4, 4), with diagonal
Q = diag(q1..q4) and R = diag(r1, r2); fitness = its position MSE (eq. 23) averaged over the K
training seeds (:class:`estimators.tuning.ArmNoise`, compiled and batched). Training seeds are
seed, seed + 1, ..., held-out seeds seed + 1000, ... (never trained on), seed being the scenario's.
Search box: log10 of each entry in [-10, 0] (fixed before any run: it holds the paper's Table 3
values). Scaling Q and R together barely changes the estimates (only P0 breaks the symmetry), so
the optimum is a ridge that meets the box's faces, and PSO and GA end on the same plateau to 0.1 %.

A scenario with its own ``[estimator]`` Q and R for the tuned model (``two_link_robot``) puts that
setting in the initial swarm (clipped into the box; ``in_box`` says whether it needed clipping), so
``tune`` never returns worse than it on the training seeds; it is reported beside
(``scenario_estimator``), on the held-out seeds too, where the tuned one may still lose.

Paper B's Table 1 prints its hand-picked Q and R with damaged exponents; the project reads them as
case 1: q = (1, 1, 1, 1), r = (1, 1); case 2: q = (0.2, 1e-4, 0.2, 1e-4), r = (1e-4, 1); case 3:
q = (1e-4, 1e-4, 0.2, 0.2), r = (1, 1e-4); case 4: q = 1e-4 each, r = (1, 1). Beside them the
project's own hand-tuned setting (experiment B's plain EKF: q = (1e-8, 1e-3, 1e-8, 1e-3), r = 1e-5).
"""

from __future__ import annotations

import json
import math
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np

from cosim.campaigns.runner import Runner, values
from estimators.tuning import METHODS, ArmNoise

BOX = (-10.0, 0.0)  # log10 range of every entry of the diagonals


def bounds(n: int = 4) -> list[tuple[float, float]]:
    """The search box of an n-state filter: n entries of Q and 2 of R (the paper's 6 for n = 4)."""
    return [BOX] * (n + 2)
MODEL_STATES = {"two_link": 4, "two_link_disturbance": 6}
HAND = {
    "case1": ([1.0, 1.0, 1.0, 1.0], [1.0, 1.0]),
    "case2": ([0.2, 1e-4, 0.2, 1e-4], [1e-4, 1.0]),
    "case3": ([1e-4, 1e-4, 0.2, 0.2], [1.0, 1e-4]),
    "case4": ([1e-4, 1e-4, 1e-4, 1e-4], [1.0, 1.0]),
}
PROJECT_HAND = ([1e-8, 1e-3, 1e-8, 1e-3], [1e-5, 1e-5])
BUDGETS = (5, 10, 50, 100)
PAPER = {"hand": {"case1": 1.6131, "case2": 3.3692e-6, "case3": 3.2587e-6, "case4": 3.1821e-6},
         "pso": {"5": 1.5401e-6, "10": 1.3712e-6, "50": 1.2049e-6, "100": 1.1637e-6},
         "ga": {"5": 7.4531e-6, "10": 6.2235e-6, "50": 2.7500e-6, "100": 2.4959e-6}}
METHOD_STREAM = {"pso": 1, "ga": 2}


def seeds_for(seed: int, train: int, heldout: int) -> tuple[list[int], list[int]]:
    if train < 1 or heldout < 0 or train >= 1000:
        raise ValueError(f"need 1 <= seeds < 1000 and heldout >= 0, got {train} and {heldout}")
    return [seed + i for i in range(train)], [seed + 1000 + i for i in range(heldout)]


def _record(seed: int, scenario=None):
    from experiments.robot import record

    return record(seed, scenario=scenario, steps=None)


def record_runs(scenario, seeds, runner) -> list:
    """One recorded closed-loop run per seed on the campaign ``runner``; a failed run stops the tuning,
    naming its seed and error, since the fitness needs all of them."""
    return values(runner.map(partial(_record, scenario=scenario), seeds), "recording")


OBJECTIVES = ("estimate", "tracking")


def closed_loop_mse(item, scenario=None, variant: str = "fl_smc_fuzzy", objective: str = "estimate") -> float:
    """The closed-loop fitness of one candidate on one seed: experiment B's loop with the EKF
    (Q = diag(10^theta[:n]), R = diag(10^theta[n:])) in it; ``objective="estimate"``: the run's
    position-estimate MSE (paper B's fitness), ``"tracking"``: the mean squared tracking error of the
    true joint angles after 1 s (rad^2), what the controller is for."""
    from experiments.robot import TARGET, closed_loop, scenario_for

    theta, seed = item
    th = np.asarray(theta, dtype=float)
    n = len(th) - 2
    t, q, _, est, _ = closed_loop(variant, scenario_for(seed, None, scenario), disturbance=n == 6,
                                  ekf_q=10.0 ** th[:n], ekf_r=10.0 ** th[n:])
    if objective == "tracking":
        return float(np.mean((q[t > 1.0] - np.array(TARGET)) ** 2))
    return float(np.mean((est[:, [0, 2]] - q) ** 2))


class ClosedLoopArmNoise:
    """Fitness with the filter in the loop: every candidate flies experiment B on each seed (one
    co-simulation per candidate and seed, through the campaign runner ``runner``); the mean of the
    runs' position-estimate MSE. A run that fails (the filter diverged, the arm left the model's
    range) makes its candidate's fitness +inf."""

    def __init__(self, scenario, seeds, runner, n: int = 4, objective: str = "estimate"):
        self.scenario, self.seeds, self.runner, self.n, self.objective = scenario, list(seeds), runner, n, objective
        self.evaluations = 0

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        theta = np.atleast_2d(theta)
        items = [(tuple(float(v) for v in th), s) for th in theta for s in self.seeds]
        outcomes = self.runner.map(partial(closed_loop_mse, scenario=self.scenario, objective=self.objective), items)
        f = np.array([o.value if o.ok else np.inf for o in outcomes]).reshape(len(theta), len(self.seeds))
        self.evaluations += len(theta)
        return f.mean(axis=1)


def _theta(q, r) -> np.ndarray:
    return np.log10(np.concatenate([q, r]))[None]


def optimise(method: str, fitness: ArmNoise, iterations: int, swarm: int, seed: int, bar: bool = False, start=None):
    """One optimiser run with its own stream (seed, method); a progress bar on a terminal; ``start``:
    known candidates (log10) in the initial swarm."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    rng = np.random.default_rng([seed, METHOD_STREAM[method]])
    progress = None
    if bar and sys.stderr.isatty():
        from tqdm import tqdm

        pbar = tqdm(total=iterations, desc=method, unit="it", file=sys.stderr, leave=False)

        def progress(i, best):
            pbar.update(1)
            pbar.set_postfix(mse=f"{best:.3g}")
    size = {"pso": {"swarm": swarm}, "ga": {"population": swarm}}[method]
    try:
        return METHODS[method](fitness, bounds(fitness.n), iterations=iterations, rng=rng, progress=progress,
                               start=start, **size)
    finally:
        if progress is not None:
            pbar.close()


def _qr_dict(theta) -> dict:
    t = np.ravel(theta)
    q, r = 10.0 ** t[:-2], 10.0 ** t[-2:]
    return {"q": [float(v) for v in q], "r": [float(v) for v in r], "log10": [float(v) for v in t]}


def tune(scenario, method: str = "pso", iterations: int = 100, swarm: int = 20, seeds: int = 3, heldout: int = 5,
         workers=None, scheduler=None, bar: bool = True, fitness: str = "offline", objective: str = "estimate") -> dict:
    """``fmulink tune``: the JSON-ready result (see the module docstring). ``fitness="closed-loop"``
    puts each candidate's EKF in experiment B's loop instead of re-filtering recorded runs (one
    co-simulation per candidate and seed per iteration: use ``workers``/``scheduler``)."""
    if fitness not in ("offline", "closed-loop") or objective not in OBJECTIVES:
        raise ValueError(f"fitness must be offline or closed-loop and objective one of {OBJECTIVES}, got "
                         f"{fitness!r} and {objective!r}")
    if objective == "tracking" and fitness != "closed-loop":
        from base.errors import ScenarioError

        raise ScenarioError("tune: --objective tracking needs --fitness closed-loop (the tracking depends on the "
                            "filter in the loop; recorded runs cannot show it)")
    t0 = time.perf_counter()
    seed = scenario.simulation.seed if scenario.simulation.seed is not None else 1
    train_seeds, held_seeds = seeds_for(seed, seeds, heldout)
    estimator = scenario.section("estimator")
    model = (estimator.model if estimator is not None else "") or "two_link"
    if model not in MODEL_STATES:
        from base.errors import ScenarioError

        raise ScenarioError(f"{scenario.source}: estimator.model: tune tunes the arm's EKF ("
                            f"{', '.join(MODEL_STATES)}), got {model!r}")
    n = MODEL_STATES[model]
    with Runner(workers, scheduler) as runner:
        if fitness == "offline":
            runs = record_runs(scenario, train_seeds + held_seeds, runner)
            train, held = ArmNoise(runs[:seeds], n=n), ArmNoise(runs[seeds:], n=n) if heldout else None
        else:
            train = ClosedLoopArmNoise(scenario, train_seeds, runner, n, objective)
            held = ClosedLoopArmNoise(scenario, held_seeds, runner, n, objective) if heldout else None
        t1 = time.perf_counter()
        own = None  # the scenario's own Q, R (log10): one of the initial candidates, and reported beside
        if estimator is not None and len(estimator.q) == n and len(estimator.r) == 2:
            own = _theta(estimator.q, estimator.r)
        res = optimise(method, train, iterations, swarm, seed, bar, start=own)
        t2 = time.perf_counter()
        held_mse = float(held(res.x[None])[0]) if held else None
        baseline = None
        if own is not None:
            baseline = {"train_mse": float(train(own)[0]), "heldout_mse": float(held(own)[0]) if held else None,
                        "in_box": bool(np.all((own >= BOX[0]) & (own <= BOX[1])))}
    out = {"scenario": scenario.name, "method": method, "fitness": fitness, "objective": objective, "model": model,
           "iterations": iterations,
           "swarm": swarm,
           "seeds": train_seeds, "heldout_seeds": held_seeds, **_qr_dict(res.x),
           "train_mse": res.f, "heldout_mse": held_mse,
           "history": res.history, "evaluations": res.evaluations,
           "record_s": t1 - t0, "optimise_s": t2 - t1, "wall_s": time.perf_counter() - t0}
    if baseline is not None:
        out["scenario_estimator"] = baseline
    return out


def fragment(out: dict, command: str) -> str:
    """The tuned Q and R as a TOML fragment (an ``[estimator]`` table) a scenario can include."""
    lines = [f"# written by: {command}",
             f"# {out.get('fitness', 'offline')} fitness, objective {out.get('objective', 'estimate')}: "
             f"training MSE {out['train_mse']:.4g} on seeds {out['seeds'][0]}-{out['seeds'][-1]}"
             + (f"; held-out MSE {out['heldout_mse']:.4g} on seeds {out['heldout_seeds'][0]}-{out['heldout_seeds'][-1]}"
                if out["heldout_mse"] is not None else ""),
             "[estimator]", 'filter = "ekf"', f'model = "{out.get("model", "two_link")}"',
             "q = [" + ", ".join(repr(v) for v in out["q"]) + "]",
             "r = [" + ", ".join(repr(v) for v in out["r"]) + "]"]
    return "\n".join(lines) + "\n"


def convergence_plot(path: Path, histories: dict[str, list[float]], title: str,
                     ylabel: str = "best fitness: position MSE [rad^2]") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, h in histories.items():
        ax.semilogy(np.arange(1, len(h) + 1), h, label=name)
    ax.set_xlabel("iteration")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_outputs(out: dict, folder: Path, command: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "tuned.toml").write_text(fragment(out, command))
    (folder / "result.json").write_text(json.dumps(out, indent=1) + "\n")
    convergence_plot(folder / "convergence.png", {out["method"]: out["history"]},
                     f"fmulink tune {out['scenario']}: {out['method']}, swarm {out['swarm']}, {len(out['seeds'])} seeds")


def tune_table(out: dict) -> str:
    what = "tracking MSE [rad^2]" if out["objective"] == "tracking" else "position MSE"
    lines = [f"tuned {out['scenario']}'s {out['model']} EKF by {out['method']} ({out['fitness']} fitness, {what}): "
             f"{out['iterations']} iterations x "
             f"{out['swarm']} candidates "
             f"x {len(out['seeds'])} seeds ({out['evaluations']} evaluations of {len(out['seeds'])} runs) in "
             f"{out['optimise_s']:.2f} s (+ {out['record_s']:.2f} s setting up)",
             "  Q diag: " + ", ".join(f"{v:.3g}" for v in out["q"]),
             "  R diag: " + ", ".join(f"{v:.3g}" for v in out["r"]),
             f"  {what}: training {out['train_mse']:.4g}"
             + (f", held-out {out['heldout_mse']:.4g} (seeds never trained on)" if out["heldout_mse"] is not None else "")]
    if "scenario_estimator" in out:
        se = out["scenario_estimator"]
        lines.append(f"  the scenario's own [estimator] Q, R (an initial candidate): training {se['train_mse']:.4g}"
                     + (f", held-out {se['heldout_mse']:.4g}" if se["heldout_mse"] is not None else ""))
    if "folder" in out:
        lines.append(f"  wrote {out['folder']}/tuned.toml, convergence.png, result.json")
    return "\n".join(lines)


def reproduce(seed: int = 1, seeds: int = 3, heldout: int = 5, swarm: int = 20, budgets=BUDGETS, workers=None,
              scheduler=None, plot_dir=None) -> dict:
    """``fmulink reproduce pso``: Tables 1, 3 and 4 of paper B, measured, and the held-out check."""
    from cosim import scenario as sc

    t0 = time.perf_counter()
    base = sc.load("two_link")
    train_seeds, held_seeds = seeds_for(seed, seeds, heldout)
    with Runner(workers, scheduler) as runner:
        runs = record_runs(base, train_seeds + held_seeds, runner)
    train, held = ArmNoise(runs[:seeds]), ArmNoise(runs[seeds:])
    hand = {name: float(train(_theta(q, r))[0]) for name, (q, r) in HAND.items()}
    best = min(hand, key=hand.get)
    out: dict = {"hand": hand, "pso": {}, "ga": {}, "settings": {}, "histories": {}}
    results = {}
    for method in ("pso", "ga"):
        for n in budgets:
            res = optimise(method, train, n, swarm, seed, bar=True)
            out[method][str(n)] = res.f
            out["settings"][f"{method}_{n}"] = _qr_dict(res.x)
            results[(method, n)] = res
        out["histories"][method] = results[(method, max(budgets))].history
    top = max(budgets)
    out["heldout"] = {"hand_best": float(held(_theta(*HAND[best]))[0]), "hand_best_case": best,
                      "project_hand": float(held(_theta(*PROJECT_HAND))[0]),
                      "pso": float(held(results[("pso", top)].x[None])[0]),
                      "ga": float(held(results[("ga", top)].x[None])[0])}
    out["project_hand"] = float(train(_theta(*PROJECT_HAND))[0])
    out["seeds"], out["heldout_seeds"], out["swarm"] = train_seeds, held_seeds, swarm
    h = out["heldout"]
    out["pso_vs_hand_best_heldout"] = h["pso"] / h["hand_best"]
    out["pso_vs_project_hand_heldout"] = h["pso"] / h["project_hand"]
    out["targets"] = {"heldout pso <= 0.5 x best hand case": out["pso_vs_hand_best_heldout"] <= 0.5,
                      "pso <= ga at every budget": all(out["pso"][str(n)] <= out["ga"][str(n)] for n in budgets),
                      "heldout pso <= ga": h["pso"] <= h["ga"]}
    out["wall_s"] = time.perf_counter() - t0
    if plot_dir is not None:
        convergence_plot(Path(plot_dir) / "convergence.png", out["histories"],
                         f"paper B: PSO and GA, population {swarm}, {seeds} seeds")
    return out


def table(out: dict) -> str:
    def row(label, ours, paper):
        ratio = f"{ours / paper:>8.2f}" if paper and math.isfinite(ours) else f"{'':>8}"
        return f"  {label:<22}{ours:>12.4g}{paper:>12.4g}{ratio}"

    lines = [f"paper B, noise tuning of the arm's EKF: training seeds {out['seeds'][0]}-{out['seeds'][-1]}, "
             f"held-out seeds {out['heldout_seeds'][0]}-{out['heldout_seeds'][-1]}; position MSE [rad^2]",
             f"  {'':<22}{'ours':>12}{'paper':>12}{'ratio':>8}", "  Table 1 (hand-picked Q, R):"]
    for k, v in out["hand"].items():
        lines.append(row(k, v, PAPER["hand"][k]))
    lines.append(f"  {'project hand-tuned':<22}{out['project_hand']:>12.4g}")
    for method, label in (("pso", "Table 3 (PSO)"), ("ga", "Table 4 (GA)")):
        lines.append(f"  {label}, swarm {out['swarm']}:")
        for n, v in out[method].items():
            lines.append(row(f"{n} iterations", v, PAPER[method].get(n, float('nan'))))
    h = out["heldout"]
    lines.append(f"  held-out: best hand case ({h['hand_best_case']}) {h['hand_best']:.4g}, project hand-tuned "
                 f"{h['project_hand']:.4g}, PSO {h['pso']:.4g}, GA {h['ga']:.4g}")
    t = out["targets"]
    lines.append(f"  held-out PSO / best hand case: {out['pso_vs_hand_best_heldout']:.3f} (target <= 0.5: "
                 f"{'met' if t['heldout pso <= 0.5 x best hand case'] else 'NOT met'}); PSO / project hand-tuned "
                 f"{out['pso_vs_project_hand_heldout']:.3f}")
    lose = [n for n in out["pso"] if out["pso"][n] > out["ga"][n]]
    lines.append(f"  PSO <= GA at every budget (training): {'met' if t['pso <= ga at every budget'] else 'NOT met'}"
                 + (f" (GA lower at {', '.join(lose)} iterations by "
                    + ", ".join(f"{100 * (out['pso'][n] / out['ga'][n] - 1):.2f} %" for n in lose) + ")" if lose else "")
                 + f"; held-out PSO <= GA: {'met' if t['heldout pso <= ga'] else 'NOT met'}; wall time {out['wall_s']:.1f} s")
    return "\n".join(lines)
