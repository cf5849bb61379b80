"""A sliding-mode observer for the two-link arm (paper B's comparison with the EKF; Slotine,
Hedrick & Misawa 1987).

Per joint i, with the measured angle q_i and e_i = q_i - q_hat_i:

    q_hat_i'  = dq_hat_i + l1 e_i + k1 sat(e_i / phi)
    dq_hat_i' = f_i(q_hat, dq_hat, tau) + l2 e_i + k2 sat(e_i / phi)

f the nominal arm's accelerations (``estimators.arm``), integrated by forward Euler at ``dt``;
sat the unit saturation, a boundary layer of width ``phi`` (phi = 0 is the pure sign function of the
classical observer, which chatters). The paper's best gains are k1 = 5, k2 = 75 (its Table 2,
case 4); l1 = l2 = 0 gives the paper's purely switching observer.

Behind the filter protocol: ``update(state, z)`` computes the sliding terms from the measurement and
keeps them in the state's memory; ``predict(state, u)`` integrates the observer one step with them.
The observer is deterministic: the covariance it carries is zeros (not an uncertainty), and its
Innovation's covariance is the measurement noise R.
"""

from __future__ import annotations

import numpy as np

from base.errors import EstimatorError

from .arm import NOMINAL, accelerations
from .filters import Innovation, _finite, _measurement
from .gaussian import Gaussian


class SlidingModeObserver:
    name = "smo"

    def __init__(self, dt: float, k1: float = 5.0, k2: float = 75.0, phi: float = 0.0, l1: float = 0.0,
                 l2: float = 0.0, R: np.ndarray | None = None, params: dict | None = None):
        if not dt > 0 or min(k1, k2, phi, l1, l2) < 0:
            raise EstimatorError(f"smo: dt must be positive and the gains and phi >= 0 (dt={dt}, k1={k1}, k2={k2}, "
                                 f"phi={phi}, l1={l1}, l2={l2})")
        self.dt, self.k1, self.k2, self.phi, self.l1, self.l2 = dt, k1, k2, phi, l1, l2
        self.R = np.eye(2) * 1e-5 if R is None else np.asarray(R, dtype=float)
        self.params = dict(NOMINAL, **(params or {}))

    def _switch(self, e: np.ndarray) -> np.ndarray:
        return np.sign(e) if self.phi == 0 else np.clip(e / self.phi, -1.0, 1.0)

    def predict(self, state: Gaussian, u=None, dt: float | None = None) -> Gaussian:
        x = state.mean
        dt = self.dt if dt is None else dt
        tau = np.zeros(x.shape[:-1] + (2,)) if u is None else np.broadcast_to(np.asarray(u, dtype=float),
                                                                                x.shape[:-1] + (2,))
        e = state.memory.get("e", np.zeros(x.shape[:-1] + (2,)))
        s = self._switch(e)
        a = accelerations(x, tau, self.params)
        dq1 = x[..., 1] + self.l1 * e[..., 0] + self.k1 * s[..., 0]
        dq2 = x[..., 3] + self.l1 * e[..., 1] + self.k1 * s[..., 1]
        ddq1 = a[..., 0] + self.l2 * e[..., 0] + self.k2 * s[..., 0]
        ddq2 = a[..., 1] + self.l2 * e[..., 1] + self.k2 * s[..., 1]
        x_new = x + dt * np.stack([dq1, ddq1, dq2, ddq2], axis=-1)
        _finite(x_new, self.name, state.step, "the observer state")
        return Gaussian.trusted(x_new, state.cov, step=state.step + 1, memory=state.memory)

    def update(self, state: Gaussian, z) -> tuple[Gaussian, Innovation]:
        z = _measurement(z, state, 2, self.name)
        e = z - state.mean[..., [0, 2]]
        memory = dict(state.memory, e=e)
        S = np.broadcast_to(self.R, e.shape[:-1] + (2, 2))
        nis = (e[..., None, :] @ np.linalg.solve(S, e[..., None]))[..., 0, 0]
        return Gaussian.trusted(state.mean, state.cov, step=state.step, memory=memory), Innovation(e, S, nis)
