"""The planar UAV (paper A eq. 29) as a filter model: RK4 over ``dt`` with the commands held.

State x = [px, py, psi, v, wz] (local NED: north, east, yaw), input u = [v_cmd, wz_cmd], measurement
z = [px, py, psi] (the GPS-like position and the heading). The wind is unknown to the filter
(process noise). Limits and time constants default to the ``uav`` FMU's.
"""

from __future__ import annotations

import numpy as np

from .gaussian import Gaussian
from .models import Model

H_UAV = np.array([[1.0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0], [0, 0, 1.0, 0, 0]])
# The wind model's noise in ``reproduce uav``: the wind a slow random walk; the measurement noise the
# FMU's (0.05 m on position, 0.01 rad on heading). The ``uav_guidance`` scenario's [estimator] writes
# the same Q, and R as the decimal literals 0.0025 and 1e-4 (0.05**2 differs from 0.0025 in the last bit).
WIND_Q = (1e-6, 1e-6, 1e-6, 1e-3, 1e-3, 1e-7, 1e-7)
WIND_R = (0.05**2, 0.05**2, 0.01**2)


def uav_model(dt: float, Q: np.ndarray, R: np.ndarray, tau_v: float = 0.5, tau_w: float = 0.2, v_max: float = 1.5,
              wz_max: float = 0.5, wind: bool = False) -> Model:
    """``wind=True`` adds the wind [wx, wy] as two more states (a random walk through Q), which
    makes the constant wind observable from the position track: x = [px, py, psi, v, wz, wx, wy]."""

    def rhs(x, u):
        v_cmd = np.clip(u[..., 0], 0.0, v_max)
        wz_cmd = np.clip(u[..., 1], -wz_max, wz_max)
        dpx, dpy = x[..., 3] * np.cos(x[..., 2]), x[..., 3] * np.sin(x[..., 2])
        rows = [dpx, dpy, x[..., 4], (v_cmd - x[..., 3]) / tau_v, (wz_cmd - x[..., 4]) / tau_w]
        if wind:
            zero = np.zeros_like(dpx)
            rows = [dpx + x[..., 5], dpy + x[..., 6]] + rows[2:] + [zero, zero]
        return np.stack(rows, axis=-1)

    def fx(x, u, h):
        u = np.zeros(x.shape[:-1] + (2,)) if u is None else np.broadcast_to(u, x.shape[:-1] + (2,))
        k1 = rhs(x, u)
        k2 = rhs(x + 0.5 * h * k1, u)
        k3 = rhs(x + 0.5 * h * k2, u)
        k4 = rhs(x + h * k3, u)
        return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

    H = np.hstack([H_UAV, np.zeros((3, 2))]) if wind else H_UAV
    return Model(fx=fx, hx=lambda x: x @ H.T, Q=Q, R=R, H=lambda x: H, dt=dt)


def wind_prior(x: float, y: float, psi: float) -> Gaussian:
    """The wind model's prior at pose (x, y, psi), at rest in still air: variances 0.1 m^2 on the
    position, 0.01 on the rest."""
    return Gaussian(np.array([x, y, psi, 0.0, 0.0, 0.0, 0.0]), np.diag([0.1, 0.1, 0.01, 0.01, 0.01, 0.01, 0.01]))
