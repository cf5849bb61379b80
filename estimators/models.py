"""Models for the filters: transition ``fx(x, u, dt)``, measurement ``hx(x)``, noise Q and R, Jacobians.

``fx`` and ``hx`` act on the last axis and must accept any leading axes (a batch, and the sigma or
cubature points the filters push through them): ``x`` has shape ``(..., n)``, ``u`` broadcasts
against it (``(..., p)`` or None), ``dt`` is the step (the model's ``dt`` unless a filter's
``predict`` is given another). Analytic Jacobians ``F(x, u, dt) -> (..., n, n)`` and
``H(x) -> (..., m, n)`` are optional (a Jacobian that does not depend on x may be returned as the one
(n, n) or (m, n) matrix: it broadcasts over the batch); without them the EKF uses central
differences.
Q (n x n) and R (m x m) may also carry the batch axes, e.g. one Q per tuning candidate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .ekf_algebra import central_points
from .gaussian import check_pd
from .gaussian import transposed as _T

Fn = Callable[..., np.ndarray]


@dataclass(frozen=True, eq=False)
class Model:
    fx: Fn  # fx(x, u, dt) -> x_next, shape (..., n)
    hx: Fn  # hx(x) -> z, shape (..., m)
    Q: np.ndarray  # process noise covariance (..., n, n)
    R: np.ndarray  # measurement noise covariance (..., m, m)
    F: Fn | None = None  # dfx/dx (x, u, dt) -> (..., n, n)
    H: Fn | None = None  # dhx/dx (x) -> (..., m, n)
    dt: float = 1.0  # the step fx takes by default

    def __post_init__(self):
        object.__setattr__(self, "Q", check_pd(self.Q, "model Q"))
        object.__setattr__(self, "R", check_pd(self.R, "model R"))

    @property
    def n(self) -> int:
        return self.Q.shape[-1]

    @property
    def m(self) -> int:
        return self.R.shape[-1]

    def jacobian_f(self, x: np.ndarray, u, dt: float | None = None) -> np.ndarray:
        dt = self.dt if dt is None else dt
        if self.F is not None:
            return np.asarray(self.F(x, u, dt), dtype=float)
        return numerical_jacobian(lambda v: self.fx(v, _expand(u), dt), x)

    def central_values_f(self, x: np.ndarray, u, dt: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(fp, h): fx at x and its 2n central-difference neighbours x + h_j e_j, then x - h_j e_j, in
        one call (fp (..., 2n + 1, n), fx(x) first), with the steps h = 1e-6 max(1, |x|) (..., n)."""
        dt = self.dt if dt is None else dt
        pts, h = central_points(np.asarray(x), _RELSTEP)
        return np.asarray(self.fx(pts, _expand(u), dt), dtype=float), h

    def value_and_jacobian_f(self, x: np.ndarray, u, dt: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(fx(x, u, dt), its Jacobian): without an analytic F, one call of fx on x and the 2n
        central-difference points together (:meth:`central_values_f`)."""
        if self.F is not None:
            dt = self.dt if dt is None else dt
            return np.asarray(self.fx(x, u, dt), dtype=float), np.asarray(self.F(x, u, dt), dtype=float)
        fp, h = self.central_values_f(x, u, dt)
        return fp[..., 0, :], _difference(fp[..., 1:, :], h)

    def jacobian_h(self, x: np.ndarray) -> np.ndarray:
        if self.H is not None:
            return np.asarray(self.H(x), dtype=float)
        return numerical_jacobian(self.hx, x)


def _expand(u):
    """u broadcast against the 2n perturbed states of numerical_jacobian (one more axis)."""
    if u is None:
        return None
    u = np.asarray(u, dtype=float)
    return u[..., None, :] if u.ndim >= 1 else u


def _difference(fp: np.ndarray, h: np.ndarray) -> np.ndarray:
    """The Jacobian (..., m, n) from f at x + h_j e_j then x - h_j e_j (fp, (..., 2n, m))."""
    n = h.shape[-1]
    return _T(fp[..., :n, :] - fp[..., n:, :]) / (2.0 * h)[..., None, :]


_RELSTEP = 1e-6


def numerical_jacobian(f: Fn, x: np.ndarray, rel: float = _RELSTEP) -> np.ndarray:
    """Central differences d f / d x at x (..., n) -> (..., m, n), step rel * max(1, |x_i|)."""
    pts, h = central_points(np.asarray(x), rel)
    return _difference(np.asarray(f(pts[..., 1:, :]), dtype=float), h)  # the neighbours, without x itself


def linear(A: np.ndarray, C: np.ndarray, Q: np.ndarray, R: np.ndarray, B: np.ndarray | None = None) -> Model:
    """x' = A x + B u, z = C x: the linear-Gaussian model (analytic Jacobians A and C; A is the
    transition over one step, whatever dt)."""
    A, C = np.asarray(A, dtype=float), np.asarray(C, dtype=float)
    Bm = None if B is None else np.asarray(B, dtype=float)

    def fx(x, u, dt):
        out = x @ A.T
        if Bm is not None and u is not None:
            out = out + np.asarray(u) @ Bm.T
        return out

    return Model(fx=fx, hx=lambda x: x @ C.T, Q=Q, R=R, F=lambda x, u, dt: A, H=lambda x: C)
