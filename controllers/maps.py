"""The indoor maps of paper A's experiments A2-A4 and the reference trajectory through their waypoints.

A map (``scenarios/maps/NAME.toml``) holds five waypoints and circular obstacles on [-10 m, 10 m]^2.
The reference is a uniform Catmull-Rom spline through the waypoints (ends extended by reflection),
flown at the constant speed that covers it in ``duration``; its heading and turn rate come from the
spline's tangent.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import scenarios

DT = 0.05
DURATION = 400.0
MAPS = ("indoor1", "indoor2", "indoor3")


@dataclass(frozen=True)
class Map:
    name: str
    waypoints: np.ndarray  # (5, 2)
    obstacles: tuple[tuple[float, float, float], ...]  # (north, east, radius)


def load_map(name: str) -> Map:
    path = Path(scenarios.__file__).parent / "maps" / f"{name}.toml"
    raw = tomllib.loads(path.read_text())
    obs = tuple((float(o["center"][0]), float(o["center"][1]), float(o["radius"])) for o in raw["obstacles"])
    return Map(raw["name"], np.array(raw["waypoints"], dtype=float), obs)


def reference(m: Map, duration: float = DURATION, dt: float = DT, samples_per_segment: int = 400):
    """(t, x_r, y_r, psi_r, v_r, w_r) arrays on the run's time grid."""
    P = m.waypoints
    pts = np.vstack([2 * P[0] - P[1], P, 2 * P[-1] - P[-2]])
    curve = []
    for i in range(1, len(pts) - 2):
        p0, p1, p2, p3 = pts[i - 1], pts[i], pts[i + 1], pts[i + 2]
        u = np.linspace(0.0, 1.0, samples_per_segment, endpoint=False)[:, None]
        curve.append(0.5 * ((2 * p1) + (-p0 + p2) * u + (2 * p0 - 5 * p1 + 4 * p2 - p3) * u**2
                            + (-p0 + 3 * p1 - 3 * p2 + p3) * u**3))
    curve.append(P[-1][None])
    c = np.vstack(curve)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(c, axis=0).T))])
    t = np.arange(0.0, duration + dt / 2, dt)
    v_r = s[-1] / duration
    sr = np.minimum(v_r * t, s[-1])
    x = np.interp(sr, s, c[:, 0])
    y = np.interp(sr, s, c[:, 1])
    dx, dy = np.gradient(x, t), np.gradient(y, t)
    psi = np.unwrap(np.arctan2(dy, dx))
    w = np.gradient(psi, t)
    return t, x, y, psi, np.full_like(t, v_r), w


def clearance(m: Map, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Distance from each point to the nearest obstacle's edge (negative inside)."""
    d = [np.hypot(x - ox, y - oy) - r for ox, oy, r in m.obstacles]
    return np.min(np.array(d), axis=0)
