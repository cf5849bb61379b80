"""Filters behind one protocol: ``predict(state, u, dt) -> Gaussian``, ``update(state, z) -> (Gaussian, Innovation)``.

Filters are stateless components (what they remember lives in the :class:`Gaussian` they return),
and every one runs a batch: a state with leading axes ``(B, ...)`` is B independent filters, with
results equal to B separate runs. A non-finite measurement or model output raises
:class:`EstimatorError` naming the filter and the step; a predicted covariance that is not positive
definite is repaired by :func:`estimators.gaussian.nearest_pd` before it is factored.

- :class:`EKF`: extended Kalman filter, Joseph-form update (analytic or central-difference Jacobians); its
  covariance algebra is compiled (``estimators.ekf_algebra``).
- :class:`UKF`: unscented Kalman filter, scaled sigma points (Wan & van der Merwe 2000; alpha, beta,
  kappa), sigma points redrawn from the predicted covariance for the update.
- :class:`CKF`: cubature Kalman filter (Arasaratnam & Haykin 2009): 2n points x + sqrt(n) S (+-e_i),
  weights 1/(2n), points redrawn from the predicted covariance (so Q reaches Pxz and Pzz).
- :class:`SRCKF`: square-root CKF ("CKF1", paper A eq. 11-15): propagates the Cholesky factor;
  factors of sums come from QR of the stacked weighted deviations and sqrt(Q), sqrt(R).
- :class:`AdaptiveCKF`: adaptive CKF ("CKF2", paper A eq. 16-19). The paper's formula is damaged;
  as SPEC.md decides, the fading factor is the standard alpha = max(1, tr(N)/tr(M)) with
  N = V - beta R (``soften`` beta >= 1, the strong-tracking softening factor), V the innovation
  covariance estimated with forgetting factor ``rho``
  (V_k = (rho V_{k-1} + nu nu^T) / (1 + rho), V_1 = nu nu^T) and M = the state part of the
  predicted measurement covariance; alpha inflates the predicted covariance (P-, Pxz and the state
  part of Pzz are scaled by alpha) before the gain is formed. The fading is gated: it acts only when
  the un-inflated innovation fails a chi-square test (NIS above the ``gate`` quantile, 0.99 by
  default; None fades whenever alpha > 1), so that adaptation does not disturb a filter whose model
  is right. Optional Sage-Husa estimation of Q (and/or R) with forgetting factor ``b``
  (d_k = (1 - b) / (1 - b^(k+1))), floored to stay positive definite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from base.errors import EstimatorError

from .ekf_algebra import (NOT_FINITE_COV, NOT_FINITE_MEAN, NOT_FINITE_Z, NOT_FINITE_Z_HAT, S_NOT_PD, first_error,
                          joseph_update, predict_cov, predict_differences)
from .gaussian import Gaussian, cholesky, nearest_pd, symmetrize
from .gaussian import transposed as _T
from .models import Model


@dataclass(frozen=True, eq=False)
class Innovation:
    residual: np.ndarray  # z - z_hat, (..., m)
    cov: np.ndarray  # its predicted covariance S, (..., m, m)
    nis: np.ndarray  # normalised innovation squared nu^T S^-1 nu, (...)

    @classmethod
    def trusted(cls, residual, cov, nis) -> "Innovation":
        """One a filter built (no dataclass __init__: a third of its cost on a single filter's step)."""
        i = object.__new__(cls)
        i.__dict__.update(residual=residual, cov=cov, nis=nis)
        return i


class Estimator(Protocol):
    name: str

    def predict(self, state: Gaussian, u=None, dt: float | None = None) -> Gaussian: ...

    def update(self, state: Gaussian, z) -> tuple[Gaussian, Innovation]: ...


def _finite(a: np.ndarray, name: str, step: int, what: str) -> np.ndarray:
    # one reduction: a NaN or an infinity anywhere makes the sum non-finite
    if not math.isfinite(np.add.reduce(a, axis=None)):
        if not np.all(np.isfinite(a)):
            raise EstimatorError(f"{name}: {what} is not finite at step {step}")
    return a


def _measurement(z, state: Gaussian, m: int, name: str, checked: bool = True) -> np.ndarray:
    """z as an array of the state's batch shape + (m,); ``checked``: finite, or an error naming the step."""
    z = np.asarray(z, dtype=float)
    if z.ndim == 0:
        z = z[None]
    if z.shape[-1] != m:
        raise EstimatorError(f"{name}: a measurement has {m} components, got shape {z.shape} at step {state.step}")
    shape = state.mean.shape[:-1] + (m,)
    if z.shape != shape:
        z = np.broadcast_to(z, shape)
    return _finite(z, name, state.step, "the measurement") if checked else z


def _solve_right(A: np.ndarray, S: np.ndarray) -> np.ndarray:
    """A S^-1 for symmetric positive definite S (batched)."""
    return _T(np.linalg.solve(S, _T(A)))


def _inv(S: np.ndarray) -> np.ndarray:
    """S^-1 (batched). 1 x 1 and 2 x 2 in closed form, batched or not, with the same arithmetic
    (a batch equals its separate runs bit for bit); numpy's inv spends ~3 us in its wrapper, a tenth
    of a small filter's step."""
    m = S.shape[-1]
    if m == 1:
        return 1.0 / S
    if m == 2:
        if S.ndim == 2:
            a, b, c, d = S.ravel().tolist()
            det = a * d - b * c
            if det != 0.0 and math.isfinite(det):
                return np.array([[d / det, -b / det], [-c / det, a / det]])
            return np.linalg.inv(S)
        a, b, c, d = S[..., 0, 0], S[..., 0, 1], S[..., 1, 0], S[..., 1, 1]
        det = a * d - b * c
        out = np.empty_like(S)
        out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = d / det, -b / det, -c / det, a / det
        return out
    return np.linalg.inv(S)


def _gain_update(x, P, nu, Pxz, Pzz, name, step):
    Si = _inv(Pzz)
    K = Pxz @ Si
    x_new = x + (K @ nu[..., None])[..., 0]
    P_new = symmetrize(P - K @ Pzz @ _T(K))
    nis = (nu[..., None, :] @ Si @ nu[..., None])[..., 0, 0]
    return _finite(x_new, name, step, "the updated mean"), P_new, K, nis


class EKF:
    """Extended Kalman filter, Joseph-form update."""

    name = "ekf"

    def __init__(self, model: Model):
        self.model = model

    def predict(self, state: Gaussian, u=None, dt: float | None = None) -> Gaussian:
        m = self.model
        if m.F is None:  # the model at x and its central-difference points in one call; F formed compiled
            fp, h = m.central_values_f(state.mean, u, dt)
            x, P, status = predict_differences(fp, h, state.cov, m.Q)
        else:
            x, F = m.value_and_jacobian_f(state.mean, u, dt)
            _finite(x, self.name, state.step, "the model output")
            P, status = predict_cov(F, state.cov, m.Q)
        self._check(status, state.step, "the model output", "the predicted covariance")
        return Gaussian.trusted(x, P, step=state.step + 1, memory=state.memory)

    def update(self, state: Gaussian, z) -> tuple[Gaussian, Innovation]:
        m = self.model
        z = _measurement(z, state, m.m, self.name, checked=False)  # the compiled update checks z and z_hat
        x, P = state.mean, state.cov
        z_hat = np.asarray(m.hx(x), dtype=float)
        x_new, P_new, nu, S, nis, status = joseph_update(x, P, m.jacobian_h(x), m.R, z, z_hat)
        self._check(status, state.step, "the updated mean")
        return Gaussian.trusted(x_new, P_new, step=state.step, memory=state.memory), Innovation.trusted(nu, S, nis)

    def _check(self, status, step: int, mean: str, cov: str = "the covariance") -> None:
        """A compiled step's status as the filter's error (a diverging filter is named here)."""
        status = first_error(status)
        if status:
            raise EstimatorError(f"{self.name}: {_STATUS[status].format(mean=mean, cov=cov)} at step {step}")


_STATUS = {NOT_FINITE_MEAN: "{mean} is not finite", NOT_FINITE_COV: "{cov} is not finite",
           S_NOT_PD: "the innovation covariance is not positive definite",
           NOT_FINITE_Z: "the measurement is not finite",
           NOT_FINITE_Z_HAT: "the measurement model output is not finite"}


class _PointFilter:
    """A deterministic-sampling filter: points ``mean + U S^T`` with weights (wm, wc)."""

    name = "points"

    def __init__(self, model: Model):
        self.model = model

    def rule(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _points(self, mean: np.ndarray, S: np.ndarray) -> np.ndarray:
        U, _, _ = self.rule(mean.shape[-1])
        return mean[..., None, :] + U @ _T(S)  # (..., L, n)

    def _propagate(self, state: Gaussian, u, dt: float | None) -> tuple[np.ndarray, np.ndarray]:
        """The points through fx: the predicted mean and covariance before Q is added."""
        m = self.model
        dt = m.dt if dt is None else dt
        S = cholesky(state.cov, f"{self.name} at step {state.step}")
        X = self._points(state.mean, S)
        uu = None if u is None else np.asarray(u, dtype=float)[..., None, :]
        Y = _finite(np.asarray(m.fx(X, uu, dt), dtype=float), self.name, state.step, "the model output")
        _, wm, wc = self.rule(state.n)
        x = wm @ Y
        dev = Y - x[..., None, :]
        return x, _T(dev * wc[:, None]) @ dev

    def predict(self, state: Gaussian, u=None, dt: float | None = None) -> Gaussian:
        x, P = self._propagate(state, u, dt)
        return Gaussian.trusted(x, symmetrize(P + self.model.Q), step=state.step + 1, memory=state.memory)

    def _cross(self, state: Gaussian):
        """Predicted measurement moments from points redrawn from the predicted covariance."""
        m = self.model
        S = cholesky(state.cov, f"{self.name} at step {state.step}")
        X = self._points(state.mean, S)
        Z = _finite(np.asarray(m.hx(X), dtype=float), self.name, state.step, "the measurement model output")
        _, wm, wc = self.rule(state.n)
        z_hat = wm @ Z
        dz = Z - z_hat[..., None, :]
        dzw = dz * wc[:, None]
        Pzz_state = _T(dzw) @ dz
        Pxz = _T(X - state.mean[..., None, :]) @ dzw
        return z_hat, Pzz_state, Pxz

    def predicted_measurement(self, state: Gaussian) -> tuple[np.ndarray, np.ndarray]:
        """E[h(x)] and Cov[h(x)] + R under x ~ state, by this filter's points (drawn from state.cov)."""
        z_hat, Pzz_state, _ = self._cross(state)
        return z_hat, symmetrize(Pzz_state + self._R(state))

    def _R(self, state: Gaussian) -> np.ndarray:
        """The measurement noise covariance the filter uses at this step (the model's R here)."""
        return self.model.R

    def update(self, state: Gaussian, z) -> tuple[Gaussian, Innovation]:
        m = self.model
        z = _measurement(z, state, m.m, self.name)
        z_hat, Pzz_state, Pxz = self._cross(state)
        Pzz = symmetrize(Pzz_state + m.R)
        nu = z - z_hat
        x, P, _, nis = _gain_update(state.mean, state.cov, nu, Pxz, Pzz, self.name, state.step)
        return Gaussian.trusted(x, P, step=state.step, memory=state.memory), Innovation(nu, Pzz, nis)


class UKF(_PointFilter):
    """Unscented Kalman filter with scaled sigma points (alpha, beta, kappa)."""

    name = "ukf"

    def __init__(self, model: Model, alpha: float = 1e-3, beta: float = 2.0, kappa: float = 0.0):
        super().__init__(model)
        if not alpha > 0:
            raise EstimatorError(f"ukf: alpha must be positive, got {alpha}")
        self.alpha, self.beta, self.kappa = alpha, beta, kappa
        self._cache: dict[int, tuple] = {}

    def rule(self, n: int):
        if n not in self._cache:
            lam = self.alpha**2 * (n + self.kappa) - n
            c = n + lam
            if not c > 0:
                raise EstimatorError(f"ukf: alpha^2 (n + kappa) must be positive, got {c}")
            U = np.vstack([np.zeros(n), math.sqrt(c) * np.eye(n), -math.sqrt(c) * np.eye(n)])
            wm = np.full(2 * n + 1, 1.0 / (2 * c))
            wc = wm.copy()
            wm[0] = lam / c
            wc[0] = lam / c + 1 - self.alpha**2 + self.beta
            self._cache[n] = (U, wm, wc)
        return self._cache[n]


class CKF(_PointFilter):
    """Cubature Kalman filter: the third-degree spherical-radial rule, 2n equally weighted points."""

    name = "ckf"

    def __init__(self, model: Model):
        super().__init__(model)
        self._cache: dict[int, tuple] = {}

    def rule(self, n: int):
        if n not in self._cache:
            U = math.sqrt(n) * np.vstack([np.eye(n), -np.eye(n)])
            w = np.full(2 * n, 1.0 / (2 * n))
            self._cache[n] = (U, w, w)
        return self._cache[n]


def _tria(A: np.ndarray) -> np.ndarray:
    """A lower-triangular S with S S^T = A A^T, from the QR factorisation of A^T (batched)."""
    R = np.linalg.qr(_T(A), mode="r")
    return _T(R)


class SRCKF(CKF):
    """Square-root cubature Kalman filter (Arasaratnam & Haykin 2009, paper A eq. 11-15)."""

    name = "srckf"

    def __init__(self, model: Model):
        super().__init__(model)
        self.SQ = np.linalg.cholesky(model.Q)
        self.SR = np.linalg.cholesky(model.R)

    def _sqrt(self, state: Gaussian) -> np.ndarray:
        return state.sqrt if state.sqrt is not None else cholesky(state.cov, f"{self.name} at step {state.step}")

    def predict(self, state: Gaussian, u=None, dt: float | None = None) -> Gaussian:
        m = self.model
        dt = m.dt if dt is None else dt
        n = state.n
        S = self._sqrt(state)
        X = self._points(state.mean, S)
        uu = None if u is None else np.asarray(u, dtype=float)[..., None, :]
        Y = _finite(np.asarray(m.fx(X, uu, dt), dtype=float), self.name, state.step, "the model output")
        x = Y.mean(axis=-2)
        chi = _T(Y - x[..., None, :]) / math.sqrt(2 * n)  # (..., n, 2n)
        SQ = np.broadcast_to(self.SQ, chi.shape[:-1] + (n,))
        S_new = _tria(np.concatenate([chi, SQ], axis=-1))
        return Gaussian.trusted(x, S_new @ _T(S_new), sqrt=S_new, step=state.step + 1, memory=state.memory)

    def update(self, state: Gaussian, z) -> tuple[Gaussian, Innovation]:
        m = self.model
        n, mm = state.n, m.m
        z = _measurement(z, state, mm, self.name)
        S = self._sqrt(state)
        X = self._points(state.mean, S)
        Zp = _finite(np.asarray(m.hx(X), dtype=float), self.name, state.step, "the measurement model output")
        z_hat = Zp.mean(axis=-2)
        Zc = _T(Zp - z_hat[..., None, :]) / math.sqrt(2 * n)  # (..., m, 2n)
        chi = _T(X - state.mean[..., None, :]) / math.sqrt(2 * n)  # (..., n, 2n)
        SR = np.broadcast_to(self.SR, Zc.shape[:-1] + (mm,))
        Szz = _tria(np.concatenate([Zc, SR], axis=-1))
        Pxz = chi @ _T(Zc)
        Pzz = Szz @ _T(Szz)
        K = _solve_right(Pxz, Pzz)
        nu = z - z_hat
        x = _finite(state.mean + (K @ nu[..., None])[..., 0], self.name, state.step, "the updated mean")
        KSR = K @ np.broadcast_to(self.SR, K.shape[:-2] + (mm, mm))
        S_new = _tria(np.concatenate([chi - K @ Zc, KSR], axis=-1))
        nis = (nu[..., None, :] @ np.linalg.solve(Pzz, nu[..., None]))[..., 0, 0]
        return (Gaussian.trusted(x, S_new @ _T(S_new), sqrt=S_new, step=state.step, memory=state.memory),
                Innovation(nu, Pzz, nis))


class AdaptiveCKF(CKF):
    """Adaptive CKF ("CKF2"): fading-memory factor from the innovations, optional Sage-Husa noise
    estimation (see the module docstring for the equations)."""

    name = "ackf"

    def __init__(self, model: Model, rho: float = 0.95, fading: bool = True, estimate: tuple[str, ...] = (),
                 b: float = 0.98, soften: float = 1.0, gate: float | None = 0.99):
        super().__init__(model)
        if not 0 <= rho < 1 or not 0 < b < 1 or not soften >= 1:
            raise EstimatorError(f"ackf: need 0 <= rho < 1, 0 < b < 1, soften >= 1; got rho={rho}, b={b}, "
                                 f"soften={soften}")
        if set(estimate) - {"Q", "R"}:
            raise EstimatorError(f"ackf: estimate takes 'Q' and/or 'R', got {estimate}")
        self.rho, self.fading, self.estimate, self.b, self.soften = rho, fading, tuple(estimate), b, soften
        if gate is not None and not 0 < gate < 1:
            raise EstimatorError(f"ackf: gate is a probability in (0, 1) or None, got {gate}")
        from scipy.stats import chi2

        # fade only when the un-inflated innovation fails a chi-square test at probability `gate`
        self.gate = None if gate is None else float(chi2.ppf(gate, model.m))

    def _Q(self, state: Gaussian) -> np.ndarray:
        return state.memory.get("Q", self.model.Q)

    def _R(self, state: Gaussian) -> np.ndarray:
        return state.memory.get("R", self.model.R)

    def predict(self, state: Gaussian, u=None, dt: float | None = None) -> Gaussian:
        x, P_model = self._propagate(state, u, dt)
        P_model = symmetrize(P_model)
        memory = dict(state.memory)
        memory["P_model"] = P_model  # the prediction without Q, for the Sage-Husa Q estimate
        return Gaussian.trusted(x, symmetrize(P_model + self._Q(state)), step=state.step + 1, memory=memory)

    def update(self, state: Gaussian, z) -> tuple[Gaussian, Innovation]:
        m = self.model
        z = _measurement(z, state, m.m, self.name)
        z_hat, Pzz_state, Pxz = self._cross(state)
        R = self._R(state)
        nu = z - z_hat
        memory = dict(state.memory)
        outer = nu[..., :, None] * nu[..., None, :]
        k = memory.get("k", 0)
        V = outer if k == 0 else (self.rho * memory["V"] + outer) / (1 + self.rho)
        P = state.cov
        alpha = np.ones(state.batch_shape)
        if self.fading:
            num = np.trace(V - self.soften * R, axis1=-2, axis2=-1)
            den = np.trace(Pzz_state, axis1=-2, axis2=-1)
            alpha = np.maximum(1.0, num / np.maximum(den, 1e-300))
            if self.gate is not None:
                S0 = symmetrize(Pzz_state + R)
                nis0 = (nu[..., None, :] @ np.linalg.solve(S0, nu[..., None]))[..., 0, 0]
                alpha = np.where(nis0 > self.gate, alpha, 1.0)
            a = alpha[..., None, None]
            P, Pxz, Pzz_state = a * P, a * Pxz, a * Pzz_state
        Pzz = symmetrize(Pzz_state + R)
        x, P_new, K, nis = _gain_update(state.mean, P, nu, Pxz, Pzz, self.name, state.step)
        d = (1 - self.b) / (1 - self.b ** (k + 2))
        if "Q" in self.estimate and "P_model" in memory:
            Kn = (K @ nu[..., None])
            Q_obs = Kn @ _T(Kn) + P_new - memory["P_model"]
            memory["Q"] = nearest_pd((1 - d) * self._Q(state) + d * Q_obs)
        if "R" in self.estimate:
            memory["R"] = nearest_pd((1 - d) * R + d * (outer - Pzz_state))
        memory.update(V=V, k=k + 1, alpha=alpha)
        return Gaussian.trusted(x, P_new, step=state.step, memory=memory), Innovation(nu, Pzz, nis)


FILTERS = {"ekf": EKF, "ukf": UKF, "ckf": CKF, "srckf": SRCKF, "ackf": AdaptiveCKF}
