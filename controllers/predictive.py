"""Multistep predictive control with output chance constraints (paper A §2.3, eq. 24-28).

Each call plans N steps ahead on the estimator's predicted mean and covariance and applies the first
input (receding horizon, so the loop is closed through the estimate: the paper's "feedback"):

    min   sum_i ||C m_i - ref||^2_W  +  w_du sum_i ||v_i - v_{i-1}||^2  +  w_u sum_i ||v_i - v_nom||^2
    s.t.  u_min <= v_i <= u_max                                   (input box, eq. 24)
          E[y_i] + z_p sd(y_i) <= y_max,  E[y_i] - z_p sd(y_i) >= y_min   (eq. 24's Pr(y_i not in
          [y_A, y_B]) < p by Gaussian tightening, z_p = Phi^-1(1 - p/2): each side gets p/2)

where m_i, P_i come from the estimator's own ``predict`` (any filter of ``estimators``) and the
output moments E[y_i], cov(y_i) = Cov[h(x_i)] + R from the spherical-radial cubature rule on
N(m_i, P_i) (exact for the quadratic output of the stochastic plant). Paper A's eq. 25-28 (polytopic
invariant sets, an LMI on the feedback gain) are too damaged to implement as printed; SPEC.md's
reading is this chance-constrained receding-horizon problem, and that is the project's decision.

Solution: sequential quadratic programming. The predicted means and output moments are linearised
in the inputs around the previous plan (shifted by one step) by one batched rollout (all finite-
difference perturbations at once through the estimator's batch axis), the output standard deviations
are held at the linearisation point, and the resulting QP is solved by scipy's SLSQP with analytic
gradients; ``iterations`` re-linearises around the new plan. The QP carries one slack variable s >= 0
on the output constraints with an exact (L1) penalty: when the tightened constraints cannot all be
met, the controller still returns the input that violates them least, and says so: ``status``
(``feasible`` False, the slack, the solver message) after every call, and ``infeasible_steps``
counts them. That is the documented fallback; it never happens silently.

Determinism: scipy's SLSQP result depends, in its last bits, on how many threads its BLAS uses
(measured with OpenBLAS 0.3.31; and a closed loop amplifies those bits), so every solve runs with
one BLAS thread (threadpoolctl): the same plans in this process, in a Dask worker or anywhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from estimators import CKF, Gaussian

SLACK_WEIGHT = 1e4  # exact penalty on the constraint slack: far above any tracking cost in use
_BLAS = None


def _one_blas_thread():
    global _BLAS
    if _BLAS is None:
        from threadpoolctl import ThreadpoolController

        _BLAS = ThreadpoolController()
    return _BLAS.limit(limits=1, user_api="blas")


@dataclass(frozen=True)
class QP:
    """min 1/2 v^T H v + g^T v  s.t.  A v <= b,  lb <= v <= ub (dense, small)."""

    H: np.ndarray
    g: np.ndarray
    A: np.ndarray
    b: np.ndarray
    lb: np.ndarray
    ub: np.ndarray


def solve_qp(qp: QP, v0: np.ndarray) -> tuple[np.ndarray, bool, str]:
    """SLSQP on the QP; returns (v, converged, message)."""
    H, g, A, b = qp.H, qp.g, qp.A, qp.b
    cons = [] if A.shape[0] == 0 else [{"type": "ineq", "fun": lambda v: b - A @ v, "jac": lambda v: -A}]
    from scipy.optimize import minimize  # here: scipy.optimize costs half a second to import, a plan needs it

    res = minimize(lambda v: 0.5 * v @ H @ v + g @ v, np.clip(v0, qp.lb, qp.ub), jac=lambda v: H @ v + g,
                   bounds=list(zip(qp.lb, qp.ub)), constraints=cons, method="SLSQP",
                   options={"maxiter": 200, "ftol": 1e-12})
    return np.clip(res.x, qp.lb, qp.ub), bool(res.success), str(res.message)


@dataclass(frozen=True)
class Status:
    feasible: bool  # the tightened output constraints hold over the whole horizon
    slack: float  # the largest violation the plan accepts (0 when feasible)
    converged: bool  # the solver reported success
    message: str


class PredictiveController:
    """``mpc(t, estimate, reference) -> v``: the first input of the N-step chance-constrained plan.

    ``estimate`` is a :class:`estimators.Gaussian` (mean and covariance), ``reference`` the target
    for ``C @ x`` (a scalar or a vector, held over the horizon). ``inputs(v, t, i)`` builds the
    estimator's model input from the planned control v (shape ``(..., nv)``) at step i of the
    horizon from time t (default: the control itself).
    """

    def __init__(self, estimator, horizon: int, u_min: Sequence[float] | float, u_max: Sequence[float] | float,
                 y_min: Sequence[float] | float = -math.inf, y_max: Sequence[float] | float = math.inf,
                 p: float = 0.05, C=None, weight=1.0, w_du: float = 0.0, w_u: float = 0.0, u_nominal=None,
                 inputs: Callable | None = None, iterations: int = 2, dt: float | None = None):
        self.estimator, self.model = estimator, estimator.model
        self._cubature = CKF(self.model)  # the output moments' rule
        if int(horizon) != horizon or horizon < 1:
            raise ValueError(f"horizon must be a positive integer, got {horizon}")
        self.N = int(horizon)
        self.u_min = np.atleast_1d(np.asarray(u_min, dtype=float))
        self.u_max = np.atleast_1d(np.asarray(u_max, dtype=float))
        self.u_min, self.u_max = np.broadcast_arrays(self.u_min, self.u_max)
        if not np.all(np.isfinite(self.u_min)) or not np.all(np.isfinite(self.u_max)) or np.any(self.u_min >= self.u_max):
            raise ValueError(f"input limits must be finite with u_min < u_max, got {self.u_min} and {self.u_max}")
        self.nv = self.u_min.size
        m = self.model.m
        self.y_min = np.broadcast_to(np.asarray(y_min, dtype=float), (m,)).copy()
        self.y_max = np.broadcast_to(np.asarray(y_max, dtype=float), (m,)).copy()
        if np.any(self.y_min >= self.y_max):
            raise ValueError(f"output limits need y_min < y_max, got {self.y_min} and {self.y_max}")
        if not 0 < p < 1:
            raise ValueError(f"the chance-constraint probability p must be in (0, 1), got {p}")
        self.p = float(p)
        from scipy.stats import norm  # here, as minimize: only a chance-constrained plan needs it

        self.z = float(norm.ppf(1.0 - p / 2.0))  # each side of [y_min, y_max] gets p / 2
        n = self.model.n
        self.C = np.eye(n) if C is None else np.atleast_2d(np.asarray(C, dtype=float))
        if self.C.shape[1] != n:
            raise ValueError(f"C must have {n} columns (the state size), got shape {self.C.shape}")
        self.W = np.broadcast_to(np.asarray(weight, dtype=float), (self.C.shape[0],)).copy()
        if np.any(self.W < 0) or w_du < 0 or w_u < 0:
            raise ValueError("weights must be >= 0")
        self.w_du, self.w_u = float(w_du), float(w_u)
        self.u_nominal = (0.5 * (self.u_min + self.u_max) if u_nominal is None
                          else np.broadcast_to(np.asarray(u_nominal, dtype=float), (self.nv,)).copy())
        if int(iterations) < 1:
            raise ValueError(f"iterations must be >= 1, got {iterations}")
        self.iterations = int(iterations)
        self.inputs = inputs if inputs is not None else (lambda v, t, i: v)
        self.dt = dt
        self.reset()

    def reset(self) -> None:
        self.plan = np.tile(self.u_nominal, (self.N, 1))
        self.previous = self.u_nominal.copy()
        self.status: Status | None = None
        self.infeasible_steps = 0
        self.calls = 0

    # -- prediction -------------------------------------------------------------------------------
    def rollout(self, estimate: Gaussian, plans: np.ndarray, t: float):
        """Predicted tracked means (B, N, nc) and output moments (B, N, m), (B, N, m) for B plans (B, N, nv)."""
        B = plans.shape[0]
        n = self.model.n
        mean = np.broadcast_to(estimate.mean, (B, n)).copy()
        cov = np.broadcast_to(estimate.cov, (B, n, n)).copy()
        s = Gaussian.trusted(mean, cov, step=estimate.step, memory=estimate.memory)
        tracked, ymean, ysd = [], [], []
        for i in range(self.N):
            s = self.estimator.predict(s, self.inputs(plans[:, i, :], t, i), self.dt)
            tracked.append(s.mean @ self.C.T)
            ym, yv = self._output_moments(s)
            ymean.append(ym)
            ysd.append(np.sqrt(np.maximum(yv, 0.0)))
        return np.stack(tracked, 1), np.stack(ymean, 1), np.stack(ysd, 1)

    def _output_moments(self, s: Gaussian):
        """Mean and variance of each output y = h(x) + v under x ~ N(mean, cov), by the cubature rule
        (the CKF's measurement step, whichever filter plans)."""
        zm, Pyy = self._cubature.predicted_measurement(s)
        return zm, np.diagonal(Pyy, axis1=-2, axis2=-1)

    # -- the plan ---------------------------------------------------------------------------------
    def _qp(self, estimate: Gaussian, t: float, ref: np.ndarray, v0: np.ndarray, eps: float = 1e-5):
        """The QP in (v, s) linearised around the plan v0 (N, nv); v is the flattened plan."""
        N, nv = self.N, self.nv
        nx = N * nv
        # one batched rollout: the plan and one central-difference pair per decision variable
        d = np.eye(nx).reshape(nx, N, nv) * eps
        plans = np.concatenate([v0[None], v0[None] + d, v0[None] - d])
        tr, ym, ysd = self.rollout(estimate, plans, t)
        tr0, ym0, sd0 = tr[0].ravel(), ym[0].ravel(), ysd[0].ravel()
        St = ((tr[1:nx + 1] - tr[nx + 1:]) / (2 * eps)).reshape(nx, -1).T  # d tracked / d v
        Sy = ((ym[1:nx + 1] - ym[nx + 1:]) / (2 * eps)).reshape(nx, -1).T  # d E[y] / d v
        x0 = v0.ravel()
        W = np.tile(self.W, N)
        # tracking: sum W (tr0 + St (v - x0) - ref)^2
        e0 = tr0 - St @ x0 - np.tile(ref, N)
        H = 2 * St.T @ (W[:, None] * St)
        g = 2 * St.T @ (W * e0)
        if self.w_du > 0:  # input moves, the first against the input applied last
            D = np.eye(nx) - np.eye(nx, k=-nv)
            c = np.zeros(nx)
            c[:nv] = self.previous
            H += 2 * self.w_du * D.T @ D
            g += -2 * self.w_du * D.T @ c
        if self.w_u > 0:
            H += 2 * self.w_u * np.eye(nx)
            g += -2 * self.w_u * np.tile(self.u_nominal, N)
        # chance constraints, tightened: ym0 + Sy (v - x0) + z sd <= y_max + s, and the lower side
        ymax, ymin = np.tile(self.y_max, N), np.tile(self.y_min, N)
        upper, lower = np.isfinite(ymax), np.isfinite(ymin)
        A_rows, b_rows = [], []
        base = ym0 - Sy @ x0
        if upper.any():
            A_rows.append(np.hstack([Sy[upper], -np.ones((upper.sum(), 1))]))
            b_rows.append(ymax[upper] - self.z * sd0[upper] - base[upper])
        if lower.any():
            A_rows.append(np.hstack([-Sy[lower], -np.ones((lower.sum(), 1))]))
            b_rows.append(-(ymin[lower] + self.z * sd0[lower]) + base[lower])
        # the slack s (last variable): exact penalty, s >= 0
        Hs = np.zeros((nx + 1, nx + 1))
        Hs[:nx, :nx] = H + 1e-12 * np.eye(nx)
        gs = np.append(g, SLACK_WEIGHT)
        A = np.vstack(A_rows) if A_rows else np.zeros((0, nx + 1))
        b = np.concatenate(b_rows) if b_rows else np.zeros(0)
        lb = np.append(np.tile(self.u_min, N), 0.0)
        ub = np.append(np.tile(self.u_max, N), np.inf)
        return QP(Hs, gs, A, b, lb, ub)

    def __call__(self, t: float, estimate: Gaussian, reference) -> np.ndarray:
        ref = np.broadcast_to(np.asarray(reference, dtype=float), (self.C.shape[0],))
        plan = np.vstack([self.plan[1:], self.plan[-1:]])  # the last plan, shifted by one step
        converged, message, slack = True, "", 0.0
        for _ in range(self.iterations):
            qp = self._qp(estimate, t, ref, plan)
            with _one_blas_thread():
                sol, ok, message = solve_qp(qp, np.append(plan.ravel(), 0.0))
            converged &= ok
            plan = sol[:-1].reshape(self.N, self.nv)
            slack = float(sol[-1])
        feasible = slack <= 1e-7
        self.status = Status(feasible, slack, converged, message)
        self.calls += 1
        if not feasible:
            self.infeasible_steps += 1
        self.plan = plan
        self.previous = plan[0].copy()
        return plan[0].copy()
