"""The two-link arm (paper B eq. 26-33) as a filter model: forward-Euler discretisation at ``dt``.

State x = [q1, q1', q2, q2'], input u = [tau1, tau2], measurement z = [q1, q2]. ``fx`` is batched
over leading axes, like every model; the measurement is linear (analytic H), the transition's
Jacobian comes from central differences.
Parameters default to SPEC's nominal values (the controller and filter use nominal; the plant
carries the +10 % error).

``disturbance=True`` appends two states d = [d1, d2], a lumped joint-torque disturbance (random walk,
its process noise in Q[4:, 4:]) acting as q'' = M^-1 (tau + d - C q' - G): it absorbs the unknown
disturbance and the model error, so the filter's velocity estimate is not biased by them and a
controller can cancel d (``controllers.robot.FeedbackLinearization`` does when the estimate has six
entries). Measurement z = [q1, q2] in both forms.
"""

from __future__ import annotations

import numpy as np

from base.errors import EstimatorError

from .gaussian import Gaussian
from .models import Model

NOMINAL = dict(m1=1.0, m2=1.0, l1=0.5, lc1=0.25, lc2=0.25, I1=0.1, I2=0.1, g=9.81)
H_ARM = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])


def dynamics_terms(q1, dq1, q2, dq2, p: dict = NOMINAL, cos=np.cos, sin=np.sin):
    """The terms of M(q) q'' + C(q, q') q' + G(q) = tau (SPEC plant 3), written once for the filter
    model (numpy, batched) and the controller (``math`` on floats): M11, M12, M22, the Coriolis terms
    (C q')_1, (C q')_2 and the gravity terms G1 = G1a + G1b, G2 = G1b."""
    m1, m2, l1, lc1, lc2, I1, I2, g = (p[k] for k in ("m1", "m2", "l1", "lc1", "lc2", "I1", "I2", "g"))
    c2, s2 = cos(q2), sin(q2)
    M11 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + I1 + I2
    M12 = m2 * (lc2**2 + l1 * lc2 * c2) + I2
    M22 = m2 * lc2**2 + I2
    h = -m2 * l1 * lc2 * s2
    Cq1 = h * dq2 * dq1 + h * (dq1 + dq2) * dq2
    Cq2 = -h * dq1 * dq1
    G1a = (m1 * lc1 + m2 * l1) * g * cos(q1)
    G1b = m2 * lc2 * g * cos(q1 + q2)
    return M11, M12, M22, Cq1, Cq2, G1a, G1b


def accelerations(x: np.ndarray, tau: np.ndarray, p: dict = NOMINAL) -> np.ndarray:
    """q'' = M(q)^-1 (tau - C(q, q') q' - G(q)), batched; returns (..., 2)."""
    M11, M12, M22, Cq1, Cq2, G1a, G1b = dynamics_terms(x[..., 0], x[..., 1], x[..., 2], x[..., 3], p)
    b1 = tau[..., 0] - Cq1 - (G1a + G1b)
    b2 = tau[..., 1] - Cq2 - G1b
    det = M11 * M22 - M12 * M12
    return np.stack([(M22 * b1 - M12 * b2) / det, (-M12 * b1 + M11 * b2) / det], axis=-1)


def paper_prior(disturbance: bool = False) -> Gaussian:
    """Paper B's prior: x = 0, P0 = ones(4, 4) on the arm states (not positive definite: the first
    prediction's Q makes it so, and the point filters repair it, ``estimators.gaussian.cholesky``),
    identity on the disturbance states if any."""
    n = 6 if disturbance else 4
    P0 = np.eye(n)
    P0[:4, :4] = np.ones((4, 4))
    return Gaussian(np.zeros(n), P0)


def two_link_model(dt: float, Q: np.ndarray, R: np.ndarray, params: dict | None = None,
                   disturbance: bool = False) -> Model:
    p = dict(NOMINAL, **(params or {}))
    H = H_ARM if not disturbance else np.hstack([H_ARM, np.zeros((2, 2))])
    n = H.shape[1]

    def fx(x, u, h):
        tau = np.zeros(x.shape[:-1] + (2,)) if u is None else np.broadcast_to(u, x.shape[:-1] + (2,))
        if disturbance:
            tau = tau + x[..., 4:6]
        a = accelerations(x, tau, p)
        dx = [x[..., 1], a[..., 0], x[..., 3], a[..., 1]]
        if disturbance:
            dx += [np.zeros_like(a[..., 0])] * 2
        return x + h * np.stack(dx, axis=-1)

    if np.shape(Q)[-1] != n:
        raise EstimatorError(f"two_link_model: Q must be {n} x {n} (disturbance={disturbance}), got {np.shape(Q)}")
    return Model(fx=fx, hx=lambda x: x @ H.T, Q=Q, R=R, H=lambda x: H, dt=dt)
