"""campaign: 64 co-simulation runs, serial in this process against a local Dask cluster of 2 workers.

Each run is one closed-loop co-simulation of paper A's CKF3 (``experiments.ckf.run``: the
``stochastic`` FMU through the master, adaptive CKF + predictive controller, 650 steps), one seed
each, through ``cosim.campaigns.runner.campaign``. The Dask time includes starting and closing the
cluster, as a user of ``--workers 2`` waits for it. Both give the same result per seed (checked:
``identical``). Ratio ``campaign_speedup_2workers`` = serial time / Dask time (target >= 1.6 on 2
cores).
"""

from __future__ import annotations

import statistics
import time

import numpy as np

RUNS = 64


def rmse(seed: int) -> float:
    from experiments.ckf import run

    r = run(seed)
    return float(np.sqrt(np.mean((r["x_hat"] - r["x"]) ** 2)))


def run(rounds: int = 1, steps: int = RUNS) -> dict:
    from cosim.campaigns.runner import campaign, values

    seeds = list(range(1, steps + 1))
    serial, dask = [], []
    same = True
    for _ in range(rounds):
        t0 = time.perf_counter()
        a = values(campaign(rmse, seeds))
        t1 = time.perf_counter()
        b = values(campaign(rmse, seeds, workers=2))
        t2 = time.perf_counter()
        serial.append(t1 - t0)
        dask.append(t2 - t1)
        same &= a == b
    s, d = statistics.median(serial), statistics.median(dask)
    return {"bench": "campaign", "rounds": rounds, "runs": steps, "serial_s": s, "workers2_s": d, "identical": same,
            "ratios": {"campaign_speedup_2workers": s / d}, "targets": {"campaign_speedup_2workers": ">= 1.6"}}


def table(r: dict) -> str:
    ratio = r["ratios"]["campaign_speedup_2workers"]
    return "\n".join([
        f"campaign: {r['runs']} closed-loop co-simulations (CKF3, 650 steps each)",
        f"  serial, this process:        {r['serial_s']:7.1f} s",
        f"  local Dask cluster, 2 workers: {r['workers2_s']:5.1f} s (cluster start and stop included)",
        f"  identical results per seed: {r['identical']}",
        f"  campaign_speedup_2workers {ratio:.2f} (target >= 1.6: {'met' if ratio >= 1.6 else 'NOT met'})"])
