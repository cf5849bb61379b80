"""Multi-node information fusion (paper A eq. 20-23): sensor nodes that each run a cubature filter
and fuse their neighbours' information vectors and matrices.

Node i has its own sensor (``hx_i``, ``R_i``) and its own estimate. After each node's cubature
prediction, node i computes, at its own prior (x_i-, P_i-), the statistically linearised
measurement matrix H_i = (P_i-^-1 Pxz_i)^T (Arasaratnam & Haykin's cubature information filter)
and its information contribution

    c_i = H_i^T R_i^-1 (nu_i + H_i x_i-),   C_i = H_i^T R_i^-1 H_i        (eq. 20-21)

(for a linear sensor, c_i = H^T R^-1 y and C_i = H^T R^-1 H exactly). Node i then fuses its own
and its neighbours' contributions into its prior information:

    Y_i = P_i-^-1 + sum_j C_j,   y_i = P_i-^-1 x_i- + sum_j c_j,   P_i = Y_i^-1,  x_i = P_i y_i   (eq. 22-23)

over j in {i} and its neighbours. With every node connected to every other this is the centralised
filter on all measurements at once; with no neighbours each node is a local CKF.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from base.errors import EstimatorError

from .filters import CKF, _finite, _measurement, _T
from .gaussian import Gaussian, check_pd, symmetrize
from .models import Model


@dataclass(frozen=True, eq=False)
class Sensor:
    hx: Callable[[np.ndarray], np.ndarray]
    R: np.ndarray


class FusionNetwork:
    """Nodes sharing a transition model (fx, Q), each with a sensor, fusing over ``neighbours``."""

    name = "fusion"

    def __init__(self, fx, Q: np.ndarray, sensors: Sequence[Sensor], neighbours: Sequence[Sequence[int]],
                 dt: float = 1.0):
        if len(neighbours) != len(sensors):
            raise EstimatorError(f"fusion: {len(sensors)} sensors but {len(neighbours)} neighbour lists")
        for i, nb in enumerate(neighbours):
            bad = [j for j in nb if not 0 <= j < len(sensors) or j == i]
            if bad:
                raise EstimatorError(f"fusion: node {i} has invalid neighbours {bad}")
        self.nodes = [CKF(Model(fx=fx, hx=s.hx, Q=Q, R=check_pd(s.R, f"sensor {i} R"), dt=dt))
                      for i, s in enumerate(sensors)]
        self.neighbours = [tuple(nb) for nb in neighbours]

    def predict(self, states: Sequence[Gaussian], u=None, dt: float | None = None) -> list[Gaussian]:
        return [node.predict(s, u, dt) for node, s in zip(self.nodes, states)]

    def contribution(self, i: int, state: Gaussian, z) -> tuple[np.ndarray, np.ndarray]:
        """(c_i, C_i) of node i at its prior ``state`` for its measurement ``z``."""
        node = self.nodes[i]
        R = node.model.R
        z = _measurement(z, state, node.model.m, f"fusion node {i}")
        z_hat, _, Pxz = node._cross(state)
        H = _T(np.linalg.solve(state.cov, Pxz))  # (..., m, n)
        Ri = np.linalg.inv(R)
        HtRi = _T(H) @ Ri
        pseudo = (z - z_hat) + (H @ state.mean[..., None])[..., 0]
        return (HtRi @ pseudo[..., None])[..., 0], HtRi @ H

    def update(self, states: Sequence[Gaussian], zs: Sequence) -> list[Gaussian]:
        contributions = [self.contribution(i, s, z) for i, (s, z) in enumerate(zip(states, zs))]
        out = []
        for i, s in enumerate(states):
            Y = np.linalg.inv(s.cov)
            y = (Y @ s.mean[..., None])[..., 0]
            for j in (i, *self.neighbours[i]):
                c, C = contributions[j]
                y, Y = y + c, Y + C
            P = symmetrize(np.linalg.inv(Y))
            x = _finite((P @ y[..., None])[..., 0], f"fusion node {i}", s.step, "the fused mean")
            out.append(Gaussian.trusted(x, P, step=s.step, memory=s.memory))
        return out
