"""The Gaussian value the filters pass around, and the covariance numerics they share.

A :class:`Gaussian` is a mean (shape ``(..., n)``) and a covariance (``(..., n, n)``); leading axes
are a batch of independent estimates (Monte Carlo runs, tuning candidates), so every filter runs B
filters at once. Shapes and finiteness are checked when the value is built. ``sqrt`` optionally
carries a lower-triangular factor S with S S^T = cov (the square-root CKF propagates it); ``step``
counts predictions, so errors can name the step; ``memory`` carries what an adaptive filter
remembers between steps (its innovation covariance estimate, its noise estimates).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from scipy.linalg.lapack import dpotrf as _dpotrf

from base.errors import EstimatorError


@dataclass(frozen=True, eq=False)
class Gaussian:
    mean: np.ndarray
    cov: np.ndarray
    sqrt: np.ndarray | None = None
    step: int = 0
    memory: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self):
        mean = np.asarray(self.mean, dtype=float)
        cov = np.asarray(self.cov, dtype=float)
        if mean.ndim < 1:
            raise EstimatorError(f"Gaussian: the mean must be a vector (shape (..., n)), got shape {mean.shape}")
        n = mean.shape[-1]
        if cov.shape != mean.shape + (n,):
            raise EstimatorError(f"Gaussian: a mean of shape {mean.shape} needs a covariance of shape "
                                 f"{mean.shape + (n,)}, got {cov.shape}")
        if not np.all(np.isfinite(mean)) or not np.all(np.isfinite(cov)):
            raise EstimatorError(f"Gaussian: mean and covariance must be finite (step {self.step})")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "cov", cov)

    @classmethod
    def trusted(cls, mean: np.ndarray, cov: np.ndarray, sqrt=None, step: int = 0, memory=None) -> "Gaussian":
        """A value a filter built from checked arrays (its mean already checked finite): no re-check."""
        g = object.__new__(cls)
        g.__dict__.update(mean=mean, cov=cov, sqrt=sqrt, step=step, memory=memory if memory is not None else {})
        return g

    @property
    def n(self) -> int:
        return self.mean.shape[-1]

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self.mean.shape[:-1]


def transposed(a: np.ndarray) -> np.ndarray:
    """The last two axes swapped (batched matrix transpose); the method costs a quarter of
    np.swapaxes' call overhead on small arrays."""
    return a.swapaxes(-1, -2)


def symmetrize(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + transposed(P))


def nearest_pd(P: np.ndarray, floor: float = 1e-9) -> np.ndarray:
    """The symmetric positive definite matrix nearest to P (Higham 1988): symmetrize, then floor
    the eigenvalues at ``floor`` times the largest |eigenvalue| (at least 1e-12). This is how a
    non-positive-definite covariance (paper B's P0 = ones(4, 4)) is made usable."""
    S = symmetrize(P)
    w, V = np.linalg.eigh(S)
    lo = np.maximum(floor * np.max(np.abs(w), axis=-1, keepdims=True), 1e-12)
    w = np.maximum(w, lo)
    return symmetrize((V * w[..., None, :]) @ np.swapaxes(V, -1, -2))


def cholesky(P: np.ndarray, what: str) -> np.ndarray:
    """Lower Cholesky factor; a matrix that is not positive definite falls back to
    :func:`nearest_pd` first, and only a matrix that still fails raises. Both paths read the lower
    triangle only (P is symmetric by construction); one matrix goes straight to LAPACK's dpotrf,
    which costs a quarter of numpy's wrapper on the small matrices of a single filter."""
    if P.ndim == 2:
        L, info = _dpotrf(P, lower=1, clean=1)
        if info == 0:
            return L
    else:
        try:
            return np.linalg.cholesky(P)
        except np.linalg.LinAlgError:
            pass
    try:
        return np.linalg.cholesky(nearest_pd(P))
    except np.linalg.LinAlgError:
        raise EstimatorError(f"{what}: the covariance is not positive definite and cannot be repaired") from None


def check_pd(M: np.ndarray, what: str) -> np.ndarray:
    """A noise covariance must be symmetric positive definite: no silent repair for user input."""
    M = np.asarray(M, dtype=float)
    if M.ndim < 2 or M.shape[-1] != M.shape[-2]:
        raise EstimatorError(f"{what}: expected a square matrix, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise EstimatorError(f"{what}: not finite")
    if not np.allclose(M, np.swapaxes(M, -1, -2), rtol=1e-10, atol=1e-14):
        raise EstimatorError(f"{what}: not symmetric")
    try:
        np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        raise EstimatorError(f"{what}: not positive definite") from None
    return M
