"""The EKF's step algebra, compiled by numba: the prediction (F P F^T + Q, with F from central
differences or given) and the Joseph-form update, for one filter or a batch, one call each, with the
finiteness checks folded in.

On the small matrices of a single filter (n = 4, m = 2) numpy spends about a microsecond of call
overhead per operation, and an EKF step is some twenty operations: the algebra alone cost more than
filterpy's whole step minus its model. Here each half of the step is one compiled call (about a
microsecond). A batch (leading axes) loops over the same compiled per-filter function, so a batch
equals its separate runs bit for bit; no fast-math, so the arithmetic is IEEE's, in a fixed order.

Why numba rather than a C kernel through ctypes (as ``estimators.compiled`` does for whole runs):
handing a numpy array to ctypes costs about a microsecond per array, and an update takes eight.

- :func:`central_points`: x and its 2n central-difference neighbours (``Model.central_values_f``
  evaluates fx there).
- :func:`predict_differences`: fx at those points in, x- = f(x) and P- = F P F^T + Q out, with
  F[i, j] = (f_i(x + h_j e_j) - f_i(x - h_j e_j)) / 2 h_j (paper B eq. 22's EKF prediction with a
  numerical Jacobian).
- :func:`predict_cov`: P- = F P F^T + Q for an analytic F.
- :func:`joseph_update`: nu = z - z_hat, S = H P H^T + R, K = P H^T S^-1, x+ = x + K nu,
  P+ = (I - K H) P (I - K H)^T + K R K^T, NIS = nu^T S^-1 nu. S^-1 comes from S's Cholesky factor.

Covariances come out symmetrised (0.5 (A + A^T)). Each returns a status beside its values (an int for
one filter, an array for a batch): 0, or the first thing that went wrong: ``NOT_FINITE_MEAN`` (the
model output, or the updated mean), ``NOT_FINITE_COV`` (the predicted covariance: a diverging
filter), ``S_NOT_PD`` (the innovation covariance is not positive definite, so it is not inverted),
``NOT_FINITE_Z`` / ``NOT_FINITE_Z_HAT`` (the measurement / the measurement model's output).
"""

from __future__ import annotations

import math

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True)

NOT_FINITE_MEAN, NOT_FINITE_COV, S_NOT_PD, NOT_FINITE_Z, NOT_FINITE_Z_HAT = 1, 2, 3, 4, 5


@_jit
def _mm(A, B):
    """A B, the sum over k in order."""
    out = np.empty((A.shape[0], B.shape[1]))
    for i in range(A.shape[0]):
        for j in range(B.shape[1]):
            s = 0.0
            for k in range(A.shape[1]):
                s += A[i, k] * B[k, j]
            out[i, j] = s
    return out


@_jit
def _mmt(A, B):
    """A B^T, the sum over k in order."""
    out = np.empty((A.shape[0], B.shape[0]))
    for i in range(A.shape[0]):
        for j in range(B.shape[0]):
            s = 0.0
            for k in range(A.shape[1]):
                s += A[i, k] * B[j, k]
            out[i, j] = s
    return out


@_jit
def _symmetrised(A, out):
    """out = (A + A^T) / 2."""
    for i in range(A.shape[0]):
        for j in range(i + 1):
            v = 0.5 * (A[i, j] + A[j, i])
            out[i, j] = v
            out[j, i] = v


@_jit
def _finite(A):
    for v in A.ravel():
        if not math.isfinite(v):
            return False
    return True


@_jit
def _predict_one(F, P, Q, out):
    _symmetrised(_mmt(_mm(F, P), F) + Q, out)
    return 0 if _finite(out) else NOT_FINITE_COV


@_jit
def _central_points_one(x, rel, pts, h):
    n = x.shape[0]
    for j in range(n):
        h[j] = rel * max(1.0, abs(x[j]))
    for i in range(2 * n + 1):
        for j in range(n):
            pts[i, j] = x[j]
    for j in range(n):
        pts[1 + j, j] = x[j] + h[j]
        pts[1 + n + j, j] = x[j] - h[j]


@_jit
def _central_points_single(x, rel):
    n = x.shape[0]
    pts = np.empty((2 * n + 1, n))
    h = np.empty_like(x)
    _central_points_one(x, rel, pts, h)
    return pts, h


@_jit
def _central_points(x, rel):
    n = x.shape[1]
    pts = np.empty((x.shape[0], 2 * n + 1, n))
    h = np.empty_like(x)
    for b in range(x.shape[0]):
        _central_points_one(x[b], rel, pts[b], h[b])
    return pts, h


@_jit
def _differences(fp, h, x_out, F):
    """x_out = fp[0], F from the central differences in fp[1:]; a status."""
    n = h.shape[0]
    for i in range(n):
        x_out[i] = fp[0, i]
        if not math.isfinite(x_out[i]):
            return NOT_FINITE_MEAN
    for i in range(n):
        for j in range(n):
            F[i, j] = (fp[1 + j, i] - fp[1 + n + j, i]) / (2.0 * h[j])
    return 0


@_jit
def _update_one(x, P, H, R, z, z_hat, nu, x_out, P_out, S_out, nis_out):
    n = x.shape[0]
    m = z.shape[0]
    for i in range(m):
        if not math.isfinite(z[i]):
            return NOT_FINITE_Z
        if not math.isfinite(z_hat[i]):
            return NOT_FINITE_Z_HAT
        nu[i] = z[i] - z_hat[i]
    PHt = _mmt(P, H)
    _symmetrised(_mm(H, PHt) + R, S_out)
    # S^-1 = L^-T L^-1 from the Cholesky factor L of S
    L = np.zeros((m, m))
    for j in range(m):
        d = S_out[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return S_NOT_PD
        L[j, j] = math.sqrt(d)
        for i in range(j + 1, m):
            s = S_out[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    Li = np.zeros((m, m))
    for j in range(m):
        Li[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, m):
            s = 0.0
            for k in range(j, i):
                s -= L[i, k] * Li[k, j]
            Li[i, j] = s / L[i, i]
    Si = _mm(Li.T, Li)
    K = _mm(PHt, Si)
    for i in range(n):
        s = 0.0
        for k in range(m):
            s += K[i, k] * nu[k]
        x_out[i] = x[i] + s
    IKH = np.eye(n) - _mm(K, H)
    _symmetrised(_mmt(_mm(IKH, P), IKH) + _mmt(_mm(K, R), K), P_out)  # the Joseph form
    nis = 0.0
    for i in range(m):
        s = 0.0
        for k in range(m):
            s += Si[i, k] * nu[k]
        nis += nu[i] * s
    nis_out[0] = nis
    return 0 if _finite(x_out) else NOT_FINITE_MEAN


@_jit
def _predict_batch(F, P, Q):
    out = np.empty_like(P)
    status = np.zeros(P.shape[0], dtype=np.int64)
    shared = Q.shape[0] == 1
    for b in range(P.shape[0]):
        status[b] = _predict_one(F[b], P[b], Q[0] if shared else Q[b], out[b])
    return out, status


@_jit
def _predict_differences_batch(fp, h, P, Q):
    n = h.shape[1]
    x = np.empty((P.shape[0], n))
    F = np.empty((n, n))
    out = np.empty_like(P)
    status = np.zeros(P.shape[0], dtype=np.int64)
    shared = Q.shape[0] == 1
    for b in range(P.shape[0]):
        status[b] = _differences(fp[b], h[b], x[b], F)
        if status[b] == 0:
            status[b] = _predict_one(F, P[b], Q[0] if shared else Q[b], out[b])
    return x, out, status


@_jit
def _update_batch(x, P, H, R, z, z_hat):
    x_out = np.empty_like(x)
    P_out = np.empty_like(P)
    nu = np.empty_like(z)
    S_out = np.empty((x.shape[0], z.shape[1], z.shape[1]))
    nis = np.empty(x.shape[0])
    status = np.zeros(x.shape[0], dtype=np.int64)
    shared_h = H.shape[0] == 1
    shared_r = R.shape[0] == 1
    for b in range(x.shape[0]):
        status[b] = _update_one(x[b], P[b], H[0] if shared_h else H[b], R[0] if shared_r else R[b], z[b], z_hat[b],
                                nu[b], x_out[b], P_out[b], S_out[b], nis[b:b + 1])
    return x_out, P_out, nu, S_out, nis, status


@_jit
def _predict_single(F, P, Q):
    out = np.empty_like(P)
    return out, _predict_one(F, P, Q, out)


@_jit
def _predict_differences_single(fp, h, P, Q):
    n = h.shape[0]
    x = np.empty(n)
    F = np.empty((n, n))
    out = np.empty_like(P)
    status = _differences(fp, h, x, F)
    if status == 0:
        status = _predict_one(F, P, Q, out)
    return x, out, status


@_jit
def _update_single(x, P, H, R, z, z_hat):
    x_out = np.empty_like(x)
    P_out = np.empty_like(P)
    nu = np.empty_like(z)
    S_out = np.empty((z.shape[0], z.shape[0]))
    nis = np.empty(1)
    status = _update_one(x, P, H, R, z, z_hat, nu, x_out, P_out, S_out, nis)
    return x_out, P_out, nu, S_out, nis[0], status


_c = np.ascontiguousarray


def _flat(a: np.ndarray, batch: tuple[int, ...], tail: tuple[int, ...]) -> np.ndarray:
    """a as a C-contiguous (B, *tail) array; one shared matrix stays (1, *tail), not copied B times."""
    if a.shape == tail:
        return _c(a).reshape((1,) + tail)
    return _c(np.broadcast_to(a, batch + tail)).reshape((-1,) + tail)


def central_points(x: np.ndarray, rel: float) -> tuple[np.ndarray, np.ndarray]:
    """(points (..., 2n + 1, n), h (..., n)): x, then x + h_j e_j, then x - h_j e_j, with
    h_j = rel max(1, |x_j|)."""
    if x.ndim == 1:
        return _central_points_single(_c(x, dtype=float), rel)
    n = x.shape[-1]
    pts, h = _central_points(_c(x, dtype=float).reshape(-1, n), rel)
    return pts.reshape(x.shape[:-1] + pts.shape[-2:]), h.reshape(x.shape)


def predict_differences(fp: np.ndarray, h: np.ndarray, P: np.ndarray, Q: np.ndarray):
    """(x-, P-, status) from f at the central-difference points: fp (..., 2n + 1, n), f(x) first,
    then x + h_j e_j, then x - h_j e_j; h (..., n); Q (n, n) or batched like P."""
    if P.ndim == 2 and Q.ndim == 2:
        return _predict_differences_single(_c(fp), _c(h), _c(P), _c(Q))
    n = P.shape[-1]
    batch = P.shape[:-2]
    fp = fp if fp.shape[:-2] == batch else np.broadcast_to(fp, batch + fp.shape[-2:])
    x, out, status = _predict_differences_batch(_c(fp).reshape((-1,) + fp.shape[-2:]), _c(h).reshape(-1, n),
                                                _c(P).reshape(-1, n, n), _flat(Q, batch, (n, n)))
    return x.reshape(batch + (n,)), out.reshape(P.shape), status


def predict_cov(F: np.ndarray, P: np.ndarray, Q: np.ndarray):
    """(F P F^T + Q, status); F and P (..., n, n), Q (n, n) or batched like P."""
    if P.ndim == 2 and Q.ndim == 2:
        return _predict_single(_c(F), _c(P), _c(Q))
    n = P.shape[-1]
    F = F if F.shape == P.shape else np.broadcast_to(F, P.shape)
    out, status = _predict_batch(_c(F).reshape(-1, n, n), _c(P).reshape(-1, n, n), _flat(Q, P.shape[:-2], (n, n)))
    return out.reshape(P.shape), status


def joseph_update(x: np.ndarray, P: np.ndarray, H: np.ndarray, R: np.ndarray, z: np.ndarray, z_hat: np.ndarray):
    """(x+, P+, nu, S, NIS, status) of the Joseph-form update with the innovation nu = z - z_hat,
    batched over x's leading axes (z and z_hat shaped like x's batch + (m,))."""
    if x.ndim == 1 and H.ndim == 2 and R.ndim == 2:
        return _update_single(_c(x), _c(P), _c(H), _c(R), _c(z), _c(z_hat))
    n, m = x.shape[-1], z.shape[-1]
    batch = x.shape[:-1]
    xo, Po, nu, So, nis, status = _update_batch(
        _c(x).reshape(-1, n), _c(P).reshape(-1, n, n), _flat(H, batch, (m, n)), _flat(R, batch, (m, m)),
        _c(z).reshape(-1, m), _c(np.broadcast_to(z_hat, batch + (m,))).reshape(-1, m))
    return (xo.reshape(x.shape), Po.reshape(P.shape), nu.reshape(batch + (m,)), So.reshape(batch + (m, m)),
            nis.reshape(batch), status)


def first_error(status) -> int:
    """The status of one filter, or the first non-zero status of a batch (0 if none)."""
    if type(status) is int:
        return status
    bad = np.flatnonzero(status)
    return int(status[bad[0]]) if len(bad) else 0
