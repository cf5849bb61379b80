"""Paper B's experiment B: the two-link arm to q1 = 70 deg, q2 = 90 deg under model error and disturbance.

The ``two_link`` FMU (true parameters +10 % from nominal, disturbance d ~ uniform(0, 1) N m for
t > 2 s, process noise q = 1e-2, measurement noise r = 1e-5; SPEC experiment B) is stepped by the
co-simulation master at dt = 1 ms for 4 s, its torques driven by the loop below. Each step: the EKF
filters the measured angles, the controller computes the torque from the estimate, and the master
steps the plant. Variants: classical FL, FL + SMC (sign), FL + SMC + fuzzy gain (``controllers.robot``).

The EKF (nominal model) carries two extra states, a lumped joint-torque disturbance d (random walk,
``estimators.arm.two_link_model(disturbance=True)``), which every variant's torque cancels. This is
the project's addition to paper B: the paper's plain 4-state EKF is biased by the +10 % model error
and the unmodelled disturbance, which the switching term must then fight through a noisy velocity
estimate (measured, seed 1: FL+SMC 1.07 deg RMS with the plain EKF against 0.12 deg with the true
state). The plain EKF's results are reported beside (``plain_ekf``). P0 = ones(4, 4) on the arm
states as in the paper (not positive definite: repaired to the nearest positive definite matrix),
identity on d. Q, R: the arm's diag(1e-8, 1e-4, 1e-8, 1e-4), d's 1e-2 per step, R = 1e-5 (picked
from five settings on seed 1, checked on seeds 2-5).

Reported per variant: RMS and max joint tracking error after 1 s (degrees, true angles), torque total
variation sum_k |tau_k+1 - tau_k| over both joints (chattering), the EKF's position-estimate MSE.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from estimators import EKF
from estimators.arm import paper_prior, two_link_model

from controllers.robot import EXTRA, VARIANTS

DT = 1e-3
TARGET = (math.radians(70.0), math.radians(90.0))
EKF_Q = np.diag([1e-8, 1e-4, 1e-8, 1e-4, 1e-2, 1e-2])  # arm states, then the disturbance d1, d2
PLAIN_EKF_Q = np.diag([1e-8, 1e-3, 1e-8, 1e-3])  # the 4-state EKF without d (the paper's form)
EKF_R = 1e-5 * np.eye(2)


def scenario_for(seed: int, steps: int | None = 4000, scenario=None):
    """The arm scenario (default ``scenarios/two_link.toml``) with its torques left to the loop."""
    from cosim import scenario as sc

    base = scenario if scenario is not None else sc.load("two_link")
    spec = base.plants[0]
    sv = {k: v for k, v in spec.start_values.items() if k not in ("tau1", "tau2")}
    s = replace(base, plants=(replace(spec, start_values=sv),)).with_simulation(seed=seed)
    if steps is not None:
        s = s.with_simulation(stop_ns=s.simulation.start_ns + steps * s.simulation.step_ns)
    return s


def closed_loop(variant: str, scenario, disturbance: bool = True, ekf_q=None, ekf_r=None):
    """One closed-loop run: returns time (T+1,), true angles q (T+1, 2), measured angles z (T+1, 2),
    the EKF's estimates (T+1, n) and the torques (T, 2). ``ekf_q``, ``ekf_r``: the diagonals of the
    EKF's Q and R instead of the defaults."""
    from cosim.run import driven_session

    dt = scenario.simulation.step_ns / 1e9
    with driven_session(scenario, ["tau1", "tau2"]) as (session, plant, rec):
        iq = [plant.outputs.index(n) for n in ("q1_meas", "q2_meas")]
        controller = {**VARIANTS, **EXTRA}[variant]()
        Q = np.diag(ekf_q) if ekf_q is not None else (EKF_Q if disturbance else PLAIN_EKF_Q)
        R = np.diag(ekf_r) if ekf_r is not None else EKF_R
        ekf = EKF(two_link_model(dt, Q, R, disturbance=disturbance))
        est, _ = ekf.update(paper_prior(disturbance), plant.y[iq])
        estimates, torques, measured = [est.mean.copy()], [], [plant.y[iq].copy()]
        tau = np.zeros(2)
        while not session.done:
            tau = controller(session.t_ns / 1e9, est.mean, TARGET)
            plant.u[:] = tau
            session.step()
            measured.append(plant.y[iq].copy())
            est, _ = ekf.update(ekf.predict(est, tau), plant.y[iq])
            estimates.append(est.mean.copy())
            torques.append(tau.copy())
    r = rec.result()
    q = np.stack([r["q1"], r["q2"]], axis=-1)
    return r["time"], q, np.array(measured), np.array(estimates), np.array(torques)


def record(seed: int, variant: str = "fl_smc_fuzzy", scenario=None, steps: int | None = 4000):
    """The data noise tuning filters offline (paper B §2.4): one closed-loop run of ``variant`` on the
    arm scenario with noise seed ``seed``, as an :class:`estimators.compiled.ArmRun`."""
    from estimators.compiled import ArmRun

    s = scenario_for(seed, steps, scenario)
    _, q, z, _, tau = closed_loop(variant, s)
    return ArmRun(tau=tau, z=z, truth=q, dt=s.simulation.step_ns / 1e9)


def run(variant: str, seed: int = 1, steps: int = 4000, plot_dir=None, disturbance: bool = True) -> dict:
    t, q, _, est, tau = closed_loop(variant, scenario_for(seed, steps), disturbance)
    err = np.degrees(q - np.array(TARGET))
    after = t > 1.0
    e_after = err[after]
    if plot_dir is not None:
        _plot(plot_dir, variant, t, q, est, tau)
    return {
        "rms_deg": float(np.sqrt(np.mean(e_after**2))),
        "max_deg": float(np.abs(e_after).max()),
        "rms_after_2s_deg": float(np.sqrt(np.mean(err[t > 2.0] ** 2))),
        "torque_tv": float(np.abs(np.diff(tau, axis=0)).sum()),
        "torque_tv_after_2s": float(np.abs(np.diff(tau[t[1:] > 2.0], axis=0)).sum()),
        "est_mse": float(np.mean((est[:, [0, 2]] - q) ** 2)),
        "final_deg": [float(x) for x in np.degrees(q[-1])],
    }


def _plot(plot_dir, variant: str, t, q, est, tau) -> None:
    """Joint angles (true, estimated, target), tracking errors and torques, as the paper's Figs. 3, 4, 6."""
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 2, figsize=(10, 7.5), sharex=True)
    for j in range(2):
        axes[0][j].plot(t, np.degrees(q[:, j]), lw=1.0, label="true")
        axes[0][j].plot(t, np.degrees(est[:, 2 * j]), lw=0.8, ls="--", label="EKF estimate")
        axes[0][j].axhline(np.degrees(TARGET[j]), color="k", lw=0.6, label="target")
        axes[0][j].set_ylabel(f"q{j + 1} [deg]")
        axes[1][j].plot(t, np.degrees(q[:, j] - TARGET[j]), lw=0.8)
        axes[1][j].set_ylabel(f"error q{j + 1} [deg]")
        axes[2][j].plot(t[1:], tau[:, j], lw=0.6)
        axes[2][j].set_ylabel(f"tau{j + 1} [N m]")
        axes[2][j].set_xlabel("time [s]")
        for a in axes[:, j]:
            a.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"experiment B: {variant}")
    fig.tight_layout()
    path = Path(plot_dir) / f"{variant}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _ratios(item) -> tuple[float, float]:
    """(fuzzy / SMC torque TV, fuzzy / SMC RMS after 1 s) on one seed: a campaign item."""
    smc, fuzzy = run("fl_smc", item), run("fl_smc_fuzzy", item)
    return fuzzy["torque_tv"] / smc["torque_tv"], fuzzy["rms_deg"] / smc["rms_deg"]


def over_seeds(seeds, workers=None, scheduler=None) -> dict:
    """The fuzzy-vs-SMC ratios on each seed (the campaign runner), their mean and worst."""
    from cosim.campaigns.runner import campaign

    outcomes = campaign(_ratios, list(seeds), workers, scheduler)
    ok = [(o.item, *o.value) for o in outcomes if o.ok]
    tv, rms = [r[1] for r in ok], [r[2] for r in ok]
    return {"seeds": [r[0] for r in ok], "fuzzy_tv_vs_smc": tv, "fuzzy_rms_vs_smc": rms,
            "tv_mean": float(np.mean(tv)) if ok else None, "tv_worst": max(tv) if ok else None,
            "rms_mean": float(np.mean(rms)) if ok else None, "rms_worst": max(rms) if ok else None,
            "seeds_meeting_both": sum(1 for a, b in zip(tv, rms) if a <= 0.5 and b <= 1.1),
            "failed": [{"seed": o.item, "error": o.error} for o in outcomes if not o.ok]}


def reproduce(seed: int = 1, plot_dir=None, seeds: int = 1, workers=None, scheduler=None) -> dict:
    """Experiment B on ``seed`` (the JSON's ``variants``); with ``seeds`` > 1 also the fuzzy-vs-SMC
    ratios on seeds seed..seed+seeds-1 (``over_seeds``), through the campaign runner."""
    out = {"variants": {name: run(name, seed, plot_dir=plot_dir) for name in VARIANTS}, "ekf": "disturbance states",
           "plain_ekf": {name: run(name, seed, disturbance=False) for name in VARIANTS},
           "fuzzy_paper_rules": run("fl_smc_fuzzy_paper_rules", seed)}
    v = out["variants"]
    out["fuzzy_tv_vs_smc"] = v["fl_smc_fuzzy"]["torque_tv"] / v["fl_smc"]["torque_tv"]
    out["fuzzy_rms_vs_smc"] = v["fl_smc_fuzzy"]["rms_deg"] / v["fl_smc"]["rms_deg"]
    out["fuzzy_tv_vs_smc_after_2s"] = v["fl_smc_fuzzy"]["torque_tv_after_2s"] / v["fl_smc"]["torque_tv_after_2s"]
    out["fuzzy_rms_vs_smc_after_2s"] = v["fl_smc_fuzzy"]["rms_after_2s_deg"] / v["fl_smc"]["rms_after_2s_deg"]
    out["targets"] = {"fuzzy_tv_vs_smc <= 0.5": out["fuzzy_tv_vs_smc"] <= 0.5,
                      "fuzzy_rms_vs_smc <= 1.1": out["fuzzy_rms_vs_smc"] <= 1.1,
                      "after 2 s: fuzzy_tv_vs_smc <= 0.5": out["fuzzy_tv_vs_smc_after_2s"] <= 0.5,
                      "after 2 s: fuzzy_rms_vs_smc <= 1.1": out["fuzzy_rms_vs_smc_after_2s"] <= 1.1}
    if seeds > 1:
        out["over_seeds"] = over_seeds(range(seed, seed + seeds), workers, scheduler)
        out["failed"] = out["over_seeds"]["failed"]
    return out


def table(out: dict) -> str:
    lines = ["paper B, experiment B: two-link arm to (70, 90) deg, +10 % model error, disturbance after 2 s, "
             "EKF with disturbance states",
             f"  {'variant':<16}{'RMS>1s deg':>11}{'max>1s deg':>11}{'RMS>2s deg':>11}{'torque TV':>11}{'est MSE':>11}"]
    for name, r in out["variants"].items():
        lines.append(f"  {name:<16}{r['rms_deg']:>11.4f}{r['max_deg']:>11.4f}{r['rms_after_2s_deg']:>11.4f}"
                     f"{r['torque_tv']:>11.1f}{r['est_mse']:>11.3g}")
    r = out["fuzzy_paper_rules"]
    lines.append(f"  {'fuzzy (paper)':<16}{r['rms_deg']:>11.4f}{r['max_deg']:>11.4f}{r['rms_after_2s_deg']:>11.4f}"
                 f"{r['torque_tv']:>11.1f}{r['est_mse']:>11.3g}   (N -> big, Z -> small, P -> small, as printed)")
    lines.append("  the paper's plain 4-state EKF instead (no disturbance states), for comparison:")
    for name, r in out["plain_ekf"].items():
        lines.append(f"  {name:<16}{r['rms_deg']:>11.4f}{r['max_deg']:>11.4f}{r['rms_after_2s_deg']:>11.4f}"
                     f"{r['torque_tv']:>11.1f}{r['est_mse']:>11.3g}")
    met = lambda ok: "met" if ok else "NOT met"  # noqa: E731
    t = out["targets"]
    lines.append(f"  fuzzy / SMC after 1 s: torque TV {out['fuzzy_tv_vs_smc']:.3f} (target <= 0.5, "
                 f"{met(t['fuzzy_tv_vs_smc <= 0.5'])}), RMS {out['fuzzy_rms_vs_smc']:.3f} (target <= 1.1, "
                 f"{met(t['fuzzy_rms_vs_smc <= 1.1'])})")
    lines.append(f"  fuzzy / SMC after 2 s (disturbance on): torque TV {out['fuzzy_tv_vs_smc_after_2s']:.3f} ("
                 f"{met(t['after 2 s: fuzzy_tv_vs_smc <= 0.5'])}), RMS {out['fuzzy_rms_vs_smc_after_2s']:.3f} ("
                 f"{met(t['after 2 s: fuzzy_rms_vs_smc <= 1.1'])})")
    o = out.get("over_seeds")
    if o and o["seeds"]:
        lines.append(f"  over seeds {o['seeds'][0]}-{o['seeds'][-1]}: fuzzy / SMC torque TV mean {o['tv_mean']:.3f} "
                     f"(worst {o['tv_worst']:.3f}), RMS mean {o['rms_mean']:.3f} (worst {o['rms_worst']:.3f}); "
                     f"{o['seeds_meeting_both']} of {len(o['seeds'])} seeds meet both targets")
    return "\n".join(lines)
