"""Compiled kernels: C sources in ``estimators/kernels/``, built by the machine's C compiler into
fmulink's cache (as the plant FMUs are, keyed by a hash of source and compiler) and called through
ctypes. ctypes releases the GIL during a call, so a batch is split over threads, one per core.

:func:`ekf_arm_mse` runs B extended Kalman filters for the two-link arm over one recorded run (the
same filter as ``estimators.EKF`` on ``estimators.arm.two_link_model``; equal to it to rounding,
tested) and returns each filter's position MSE: the fitness of noise tuning
(``estimators.tuning``), where one PSO run evaluates 20 x 100 filters of 4000 steps.
"""

from __future__ import annotations

import ctypes
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from base.errors import EstimatorError

from .arm import NOMINAL

KERNELS = Path(__file__).parent / "kernels"
_LIBS: dict[str, ctypes.CDLL] = {}
_D = ctypes.POINTER(ctypes.c_double)
_I = ctypes.POINTER(ctypes.c_int)


def library(name: str) -> ctypes.CDLL:
    """The kernel NAME (``kernels/NAME.c``), compiled on first use and cached."""
    if name not in _LIBS:
        from fmus.build import shared_library

        _LIBS[name] = ctypes.CDLL(str(shared_library(KERNELS / f"{name}.c")))
    return _LIBS[name]


def _threads() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class ArmRun:
    """One recorded run of the arm: torques (T, 2) over each step, measured angles (T + 1, 2) and
    true angles (T + 1, 2) at each sample, the step dt."""

    tau: np.ndarray
    z: np.ndarray
    truth: np.ndarray
    dt: float

    def __post_init__(self):
        T = self.tau.shape[0]
        for name, a, rows in (("tau", self.tau, T), ("z", self.z, T + 1), ("truth", self.truth, T + 1)):
            if a.shape != (rows, 2):
                raise EstimatorError(f"ArmRun: {name} must have shape ({rows}, 2), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise EstimatorError(f"ArmRun: {name} is not finite")


def ekf_arm_mse(run: ArmRun, q_diag: np.ndarray, r_diag: np.ndarray, P0: np.ndarray, x0=None,
                params: dict | None = None, threads: int | None = None, estimates: bool = False):
    """Position MSE of B EKFs (diagonal Q ``q_diag`` (B, n), R ``r_diag`` (B, 2)) over ``run``; n = 4
    is ``two_link_model``, n = 6 the same with ``disturbance=True``.

    Returns ``(mse (B,), status (B,))``, status 0 or the failing sample + 1 (mse NaN there), and with
    ``estimates=True`` also the estimates (B, T + 1, n).
    """
    lib = library("ekf_arm")
    q = np.ascontiguousarray(np.atleast_2d(q_diag), dtype=float)
    r = np.ascontiguousarray(np.atleast_2d(r_diag), dtype=float)
    B, n = q.shape
    if n not in (4, 6) or r.shape != (B, 2):
        raise EstimatorError(f"ekf_arm_mse: q_diag must be (B, 4) or (B, 6) and r_diag (B, 2), got {q.shape} and "
                             f"{r.shape}")
    if not (np.all(q > 0) and np.all(r > 0) and np.all(np.isfinite(q)) and np.all(np.isfinite(r))):
        raise EstimatorError("ekf_arm_mse: noise variances must be finite and > 0")
    p = dict(NOMINAL, **(params or {}))
    par = np.array([p[k] for k in ("m1", "m2", "l1", "lc1", "lc2", "I1", "I2", "g")], dtype=float)
    x0 = np.zeros(n) if x0 is None else np.ascontiguousarray(x0, dtype=float)
    P0 = np.ascontiguousarray(P0, dtype=float)
    if x0.shape != (n,) or P0.shape != (n, n):
        raise EstimatorError(f"ekf_arm_mse: x0 must be ({n},) and P0 ({n}, {n}), got {x0.shape} and {P0.shape}")
    tau, z, truth = (np.ascontiguousarray(a, dtype=float) for a in (run.tau, run.z, run.truth))
    T = tau.shape[0]
    mse = np.empty(B)
    status = np.zeros(B, dtype=np.intc)
    xhat = np.empty((B, T + 1, n)) if estimates else None
    fn = lib.ekf_arm_mse
    fn.restype = ctypes.c_int
    fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int, _D, ctypes.c_double, _D, _D, _D, _D, _D, _D, _D, _D, _I,
                   _D]

    def ptr(a, off=0):
        return ctypes.cast(a.ctypes.data + int(off) * a.itemsize, _D)

    def chunk(lo: int, hi: int) -> None:
        fn(hi - lo, n, T, ptr(par), run.dt, ptr(q, n * lo), ptr(r, 2 * lo), ptr(x0), ptr(P0), ptr(tau), ptr(z),
           ptr(truth), ptr(mse, lo), ctypes.cast(status.ctypes.data + lo * status.itemsize, _I),
           None if xhat is None else ptr(xhat, lo * (T + 1) * n))

    parts = min(threads or _threads(), B)
    bounds = [int(b) for b in np.linspace(0, B, parts + 1)]
    if parts == 1:
        chunk(0, B)
    else:
        with ThreadPoolExecutor(parts) as pool:
            list(pool.map(lambda i: chunk(bounds[i], bounds[i + 1]), range(parts)))
    return (mse, status, xhat) if estimates else (mse, status)
