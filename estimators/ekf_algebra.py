"""The EKF's step algebra, compiled by numba: the prediction (F P F^T + Q, with F from central
differences or given) and the Joseph-form update, for one filter or a batch, one call each, with the
finiteness checks folded in.

On the small matrices of a single filter (n = 4, m = 2) numpy spends about a microsecond of call
overhead per operation, and an EKF step is some twenty operations: the algebra alone cost more than
filterpy's whole step minus its model. Here each half of the step is one compiled call (about a
microsecond). A batch (leading axes) loops over the same compiled per-filter function, so a batch
equals its separate runs bit for bit; no fast-math, so the arithmetic is IEEE's, in a fixed order.
The per-filter temporaries live in one scratch workspace per call, reused across the batch.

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
def _mm_to(A, B, out):
    """out = A B, the sum over k in order."""
    for i in range(A.shape[0]):
        for j in range(B.shape[1]):
            s = 0.0
            for k in range(A.shape[1]):
                s += A[i, k] * B[k, j]
            out[i, j] = s


@_jit
def _mmt_to(A, B, out):
    """out = A B^T, the sum over k in order."""
    for i in range(A.shape[0]):
        for j in range(B.shape[0]):
            s = 0.0
            for k in range(A.shape[1]):
                s += A[i, k] * B[j, k]
            out[i, j] = s


@_jit
def _symmetrised_sum(A, B, out):
    """out = (M + M^T) / 2 with M = A + B."""
    for i in range(A.shape[0]):
        for j in range(i + 1):
            v = 0.5 * ((A[i, j] + B[i, j]) + (A[j, i] + B[j, i]))
            out[i, j] = v
            out[j, i] = v


@_jit
def _finite(A):
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            if not math.isfinite(A[i, j]):
                return False
    return True


@_jit
def _workspace(n, m):
    """Scratch for one filter's step, reused across a batch: 11 square blocks of the larger size."""
    d = max(n, m)
    return np.empty((11, d, d))


@_jit
def _predict_one(F, P, Q, out, W):
    n = P.shape[0]
    FP, M = W[0, :n, :n], W[1, :n, :n]
    _mm_to(F, P, FP)
    _mmt_to(FP, F, M)
    _symmetrised_sum(M, Q, out)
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
def _update_one(x, P, H, R, z, z_hat, nu, x_out, P_out, S_out, nis_out, W):
    n = x.shape[0]
    m = z.shape[0]
    for i in range(m):
        if not math.isfinite(z[i]):
            return NOT_FINITE_Z
        if not math.isfinite(z_hat[i]):
            return NOT_FINITE_Z_HAT
        nu[i] = z[i] - z_hat[i]
    PHt, HPHt, L, Li, Si, K = W[0, :n, :m], W[1, :m, :m], W[2, :m, :m], W[3, :m, :m], W[4, :m, :m], W[5, :n, :m]
    IKH, A, M1, KR, M2 = W[6, :n, :n], W[7, :n, :n], W[8, :n, :n], W[9, :n, :m], W[10, :n, :n]
    _mmt_to(P, H, PHt)
    _mm_to(H, PHt, HPHt)
    _symmetrised_sum(HPHt, R, S_out)
    # S^-1 = L^-T L^-1 from the Cholesky factor L of S
    L[:, :] = 0.0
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
    Li[:, :] = 0.0
    for j in range(m):
        Li[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, m):
            s = 0.0
            for k in range(j, i):
                s -= L[i, k] * Li[k, j]
            Li[i, j] = s / L[i, i]
    _mm_to(Li.T, Li, Si)
    _mm_to(PHt, Si, K)
    for i in range(n):
        s = 0.0
        for k in range(m):
            s += K[i, k] * nu[k]
        x_out[i] = x[i] + s
    _mm_to(K, H, IKH)
    for i in range(n):
        for j in range(n):
            IKH[i, j] = (1.0 if i == j else 0.0) - IKH[i, j]
    _mm_to(IKH, P, A)
    _mmt_to(A, IKH, M1)
    _mm_to(K, R, KR)
    _mmt_to(KR, K, M2)
    _symmetrised_sum(M1, M2, P_out)  # the Joseph form
    nis = 0.0
    for i in range(m):
        s = 0.0
        for k in range(m):
            s += Si[i, k] * nu[k]
        nis += nu[i] * s
    nis_out[0] = nis
    for i in range(n):
        if not math.isfinite(x_out[i]):
            return NOT_FINITE_MEAN
    return 0


@_jit
def _predict_batch(F, P, Q):
    out = np.empty_like(P)
    status = np.zeros(P.shape[0], dtype=np.int64)
    shared = Q.shape[0] == 1
    W = _workspace(P.shape[1], 0)
    for b in range(P.shape[0]):
        status[b] = _predict_one(F[b], P[b], Q[0] if shared else Q[b], out[b], W)
    return out, status


@_jit
def _predict_differences_batch(fp, h, P, Q):
    n = h.shape[1]
    x = np.empty((P.shape[0], n))
    F = np.empty((n, n))
    out = np.empty_like(P)
    status = np.zeros(P.shape[0], dtype=np.int64)
    shared = Q.shape[0] == 1
    W = _workspace(n, 0)
    for b in range(P.shape[0]):
        status[b] = _differences(fp[b], h[b], x[b], F)
        if status[b] == 0:
            status[b] = _predict_one(F, P[b], Q[0] if shared else Q[b], out[b], W)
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
    W = _workspace(x.shape[1], z.shape[1])
    for b in range(x.shape[0]):
        status[b] = _update_one(x[b], P[b], H[0] if shared_h else H[b], R[0] if shared_r else R[b], z[b], z_hat[b],
                                nu[b], x_out[b], P_out[b], S_out[b], nis[b:b + 1], W)
    return x_out, P_out, nu, S_out, nis, status


@_jit
def _predict_single(F, P, Q):
    out = np.empty_like(P)
    return out, _predict_one(F, P, Q, out, _workspace(P.shape[0], 0))


@_jit
def _predict_differences_single(fp, h, P, Q):
    n = h.shape[0]
    x = np.empty(n)
    F = np.empty((n, n))
    out = np.empty_like(P)
    status = _differences(fp, h, x, F)
    if status == 0:
        status = _predict_one(F, P, Q, out, _workspace(n, 0))
    return x, out, status


@_jit
def _update_single(x, P, H, R, z, z_hat):
    x_out = np.empty_like(x)
    P_out = np.empty_like(P)
    nu = np.empty_like(z)
    S_out = np.empty((z.shape[0], z.shape[0]))
    nis = np.empty(1)
    status = _update_one(x, P, H, R, z, z_hat, nu, x_out, P_out, S_out, nis, _workspace(x.shape[0], z.shape[0]))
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
    batch = P.shape[:-2]  # fp and h have it too: they come from the state's mean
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
