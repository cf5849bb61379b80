"""The separation of a fleet's vehicles, measured from the recorded paths: the summary's ``"fleet"`` (the
minimum over the run, when and between whom, and every encounter closer than ``separation_radius``: its
start, end and closest distance); the same measure gives expectations their ``min_separation``
(:mod:`cosim.verdicts.expect`) and the plot its separation panel (:func:`cosim.observers.separation`)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from cosim.observers import separation

from bridge.fleet.spec import FleetSpec


def encounters(t: np.ndarray, best: np.ndarray, pair: np.ndarray, names: Sequence[str], radius: float) -> list[dict]:
    """Every stretch of samples with two vehicles closer than ``radius``: start, end, the closest distance and
    its pair."""
    out = []
    close = best < radius
    if not close.any():
        return out
    edges = np.flatnonzero(np.diff(np.concatenate([[0], close.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        k = a + int(np.argmin(best[a:b]))
        out.append({"from_s": float(t[a]), "to_s": float(t[b - 1]), "closest": float(best[k]),
                    "pair": [names[pair[k, 0]], names[pair[k, 1]]], "at_s": float(t[k])})
    return out

def fleet_summary(folder: Path, scenario) -> dict:
    """The summary's ``"fleet"``: vehicles, the minimum separation (when, whom) and the encounters."""
    from fmpy.util import read_csv

    fleet: FleetSpec = scenario.section("fleet")
    r = read_csv(folder / "results.csv")
    out = {"vehicles": len(fleet.vehicles), "separation_radius": fleet.separation_radius}
    if len(fleet.vehicles) < 2 or len(r) == 0:
        return out
    paths = np.stack([np.stack([r[c] for c in tr[:2]], axis=1) for tr in scenario.tracks], axis=1)
    best, pair = separation(paths)
    k = int(np.argmin(best))
    names = fleet.names
    out.update(min_separation=float(best[k]), min_separation_at_s=float(r["time"][k]),
               min_separation_pair=[names[pair[k, 0]], names[pair[k, 1]]],
               encounters=encounters(r["time"], best, pair, names, fleet.separation_radius))
    return out
