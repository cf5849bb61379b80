"""Paper A's experiments A2-A4: the UAV flies a reference trajectory through five waypoints on three
indoor maps (``scenarios/maps/indoor{1,2,3}.toml``), 400 s each.

The reference is a uniform Catmull-Rom spline through the waypoints (ends extended by reflection),
flown at the constant speed that covers it in 400 s; its heading and turn rate come from the
spline's tangent. The ``uav`` FMU (its drawn wind, GPS-like noise) is stepped by the co-simulation
master at 0.05 s with its commands driven by the loop: a CKF (``estimators.uav``, with the wind as two
states) filters the noisy position and heading, and the air-velocity guidance
(``controllers.guidance``) turns the estimate and the reference into speed and turn-rate commands
within 1.5 m/s and 0.5 rad/s. The reference speed (about 0.1 m/s over 400 s) is no faster than the
wind (0.02-0.1 m/s), so the vehicle must fly relative to the air: a plain pose-tracking law
(Kanayama's, also in ``controllers.guidance``) drifts downwind, to a mean error of about 0.37 m.

Reported per map: mean and max position error of the true vehicle against the reference at the
same time, the filter's x/y standard deviation (mean over the run), the minimum clearance from the
obstacles' edges (of the vehicle's true position) and the number of steps inside an obstacle.
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np

from base.clock import to_ns
from controllers.guidance import AirVelocityGuidance
from controllers.maps import DT, DURATION, MAPS, Map, clearance, load_map, reference
from cosim import scenario as sc
from cosim.campaigns.runner import campaign
from cosim.run import driven_session
from estimators import CKF
from estimators.uav import WIND_Q, WIND_R, uav_model, wind_prior

PAPER_MEAN_ERR = {"indoor1": 0.81, "indoor2": 0.32, "indoor3": 0.10}  # paper A, Table 5


def run(map_name: str, seed: int = 1, duration: float = DURATION, plot_dir: Path | None = None,
        series: bool = False) -> dict:
    """One 400 s flight on ``map_name`` with noise and wind seed ``seed``; ``series=True`` adds the
    time series the plot needs (``_series``), ``plot_dir`` writes the plot here."""
    m = load_map(map_name)
    t, xr, yr, psir, vr, wr = reference(m, duration)
    base = sc.load("uav_open_loop")
    spec = replace(base.plants[0], start_values={"px0": float(xr[0]), "py0": float(yr[0]), "psi0": float(psir[0])})
    s = replace(base, plants=(spec,), events=(), plot=None).with_simulation(
        stop_ns=to_ns(duration, "duration"), step_ns=to_ns(DT, "step"), seed=seed)
    with driven_session(s, ["v_cmd", "wz_cmd"]) as (session, plant, rec):
        iz = [plant.outputs.index(n) for n in ("px_meas", "py_meas", "psi_meas")]
        # the wind is estimated as two states, a slow random walk
        f = CKF(uav_model(DT, np.diag(WIND_Q), np.diag(WIND_R), wind=True))
        law = AirVelocityGuidance()
        est = wind_prior(xr[0], yr[0], psir[0])
        est, _ = f.update(est, plant.y[iz])
        stds = []
        k = 0
        while not session.done:
            cmd = law(t[k], est.mean, (xr[k], yr[k], psir[k], vr[k], wr[k]))
            plant.u[:] = cmd
            session.step()
            k += 1
            est, _ = f.update(f.predict(est, np.array(cmd)), plant.y[iz])
            stds.append((math.sqrt(est.cov[0, 0]), math.sqrt(est.cov[1, 1])))
    r = rec.result()
    px, py = r["px"], r["py"]
    err = np.hypot(px - xr[: len(px)], py - yr[: len(py)])
    clear = clearance(m, px, py)
    stds = np.array(stds)
    if plot_dir is not None:
        _plot(Path(plot_dir) / f"{map_name}.png", m, t[: len(px)], xr, yr, px, py, err, stds)
    out = {"name": map_name, "seed": seed, "mean_err_m": float(err.mean()), "max_err_m": float(err.max()),
           "min_clearance_m": float(clear.min()), "collisions": int(np.sum(clear < 0)),
           "std_x_m": float(stds[:, 0].mean()), "std_y_m": float(stds[:, 1].mean()),
           "ref_clearance_m": float(clearance(m, xr, yr).min()), "paper_mean_err_m": PAPER_MEAN_ERR[map_name]}
    if series:
        out["_series"] = (t[: len(px)], xr, yr, px, py, err, stds)
    return out


def _flight(item, duration: float = DURATION, plot_seed: int | None = None) -> dict:
    """One campaign item (map, seed); the plot's series come back for ``plot_seed``."""
    name, seed = item
    return run(name, seed, duration, series=seed == plot_seed)


def _plot(path: Path, m: Map, t, xr, yr, px, py, err, stds) -> None:
    """The map (obstacles, waypoints, reference, flown path), the error and the filter's std over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.8))
    for ox, oy, r in m.obstacles:  # plotted east (x axis) against north (y axis)
        a.add_patch(plt.Circle((oy, ox), r, color="0.7"))
    a.plot(yr, xr, "o", ms=2, color="tab:orange", alpha=0.3, label="reference")
    a.plot(py, px, color="tab:blue", lw=1.0, label="flown")
    a.plot(m.waypoints[:, 1], m.waypoints[:, 0], "k+", ms=12, mew=2, label="waypoints")
    a.set(xlim=(-10, 10), ylim=(-10, 10), aspect="equal", xlabel="east [m]", ylabel="north [m]", title=m.name)
    a.legend(loc="lower left", fontsize=8)
    b.plot(t, err, lw=0.8, label="position error [m]")
    b.plot(t[1:], stds[:, 0], lw=0.8, label="filter std x [m]")
    b.plot(t[1:], stds[:, 1], lw=0.8, label="filter std y [m]")
    b.set(xlabel="time [s]", ylim=(0, max(0.15, float(np.percentile(err, 99)) * 1.2)))
    b.legend(fontsize=8)
    b.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def reproduce(seed: int = 1, duration: float = DURATION, plot_dir: Path | None = None, seeds: int = 1,
              workers: int | None = None, scheduler: str | None = None) -> dict:
    """A2-A4 over seeds seed..seed+seeds-1 (one flight per map and seed, through the campaign runner).
    With several seeds each map reports the mean over seeds of the mean error, the largest max
    error, the smallest clearance and the total collisions; ``per_seed`` keeps each flight."""
    items = [(name, seed + i) for name in MAPS for i in range(seeds)]
    plot_seed = seed if plot_dir is not None else None
    outcomes = campaign(partial(_flight, duration=duration, plot_seed=plot_seed), items, workers, scheduler)
    failed = [{"seed": o.item[1], "map": o.item[0], "error": o.error} for o in outcomes if not o.ok]
    envs = []
    for name in MAPS:
        runs = [o.value for o in outcomes if o.ok and o.item[0] == name]
        for r in runs:
            series = r.pop("_series", None)
            if series is not None:
                _plot(Path(plot_dir) / f"{name}.png", load_map(name), *series)
        if not runs:
            continue
        if len(runs) == 1 and seeds == 1:
            envs.append(runs[0])
            continue
        envs.append({"name": name, "seeds": len(runs),
                     "mean_err_m": float(np.mean([r["mean_err_m"] for r in runs])),
                     "mean_err_m_worst_seed": max(r["mean_err_m"] for r in runs),
                     "max_err_m": max(r["max_err_m"] for r in runs),
                     "min_clearance_m": min(r["min_clearance_m"] for r in runs),
                     "collisions": sum(r["collisions"] for r in runs),
                     "std_x_m": float(np.mean([r["std_x_m"] for r in runs])),
                     "std_y_m": float(np.mean([r["std_y_m"] for r in runs])),
                     "ref_clearance_m": runs[0]["ref_clearance_m"], "paper_mean_err_m": PAPER_MEAN_ERR[name],
                     "per_seed": runs})
    return {"environments": envs, "seeds": list(range(seed, seed + seeds)), "failed": failed,
            "target": "mean_err_m <= 0.10 and collisions == 0",
            "target_met": len(envs) == len(MAPS) and all(e["mean_err_m"] <= 0.10 and e["collisions"] == 0
                                                         for e in envs)}


def table(out: dict) -> str:
    n = len(out.get("seeds", [1]))
    lines = ["paper A, experiments A2-A4: UAV on three indoor maps, CKF + tracking law"
             + (f"; {n} seeds (mean error: mean over seeds; max, clearance: worst seed)" if n > 1 else ""),
             f"  {'map':<10}{'mean err m':>11}{'max err m':>11}{'paper mean':>11}{'std x m':>9}{'std y m':>9}"
             f"{'clearance m':>12}{'collisions':>11}"]
    for e in out["environments"]:
        lines.append(f"  {e['name']:<10}{e['mean_err_m']:>11.4f}{e['max_err_m']:>11.4f}{e['paper_mean_err_m']:>11.2f}"
                     f"{e['std_x_m']:>9.4f}{e['std_y_m']:>9.4f}{e['min_clearance_m']:>12.3f}{e['collisions']:>11}")
    lines.append(f"  target (mean error <= 0.10 m, zero collisions): {'met' if out['target_met'] else 'NOT met'}")
    return "\n".join(lines)
