"""Noise-covariance tuning by particle swarm optimisation and a genetic algorithm (paper B §2.4, §3.2).

The search is over theta = log10 of the diagonal of Q and R (the arm: q1..q4, r1, r2; 6 dimensions)
inside a box; the fitness of theta is the EKF's position MSE over recorded runs (paper B eq. 23),
averaged over K noise seeds so that the result is not fitted to one noise realisation. Every
iteration's candidates are evaluated together (one batched, compiled evaluation: ``fitness`` takes
(P, D) and returns (P,)).

PSO (paper B eq. 24-25): v = w v + c1 r1 (p_best - x) + c2 r2 (g_best - x), x = x + v, with
c1 = 1.5, c2 = 2 and the inertia w falling linearly from 1 to 0.3 over the iterations (the paper's
"w in [0.3, 1]"). Bounds: velocities are clamped to half the box width per dimension, a position
leaving the box is put back on its face and that velocity component is zeroed.

GA (the paper's comparison): real-coded, population 20, binary tournament selection, blend
crossover BLX-0.5 with probability 0.8 per pair (each child gene uniform on the parents' interval
widened by half its length on each side, clipped to the box), per-gene mutation with probability
0.01 (the gene redrawn uniformly in its bounds), one elite kept.

Both are written here rather than taken from a library: pyswarms (the one PSO package in wide use)
has had no release since 2021, and pygad and DEAP draw from the global ``random``/``numpy.random``
state, while every draw here must come from the scenario's seed (a ``numpy.random.Generator``) so
a tuning run is reproducible bit for bit, including inside Dask workers. A candidate whose filter
fails (a non-finite value) has fitness +inf.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from base.errors import EstimatorError

Fitness = Callable[[np.ndarray], np.ndarray]  # (P, D) -> (P,)


@dataclass
class Result:
    method: str
    x: np.ndarray  # the best position found
    f: float  # its fitness
    history: list[float] = field(default_factory=list)  # best fitness after each iteration
    evaluations: int = 0

    def iteration(self, it: int, x: np.ndarray, f: float, evaluated: int, progress) -> None:
        """Record iteration ``it``'s best (x, f) after ``evaluated`` more fitness evaluations."""
        self.x, self.f = x.copy(), float(f)
        self.history.append(self.f)
        self.evaluations += evaluated
        if progress is not None:
            progress(it + 1, self.f)


def _check(bounds, iterations: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    b = np.asarray(bounds, dtype=float)
    if b.ndim != 2 or b.shape[1] != 2 or not np.all(b[:, 0] < b[:, 1]) or not np.all(np.isfinite(b)):
        raise EstimatorError(f"bounds must be finite (low, high) pairs with low < high, got {bounds!r}")
    if int(iterations) != iterations or iterations < 1:
        raise EstimatorError(f"iterations must be a positive integer, got {iterations}")
    if int(size) != size or size < 2:
        raise EstimatorError(f"the swarm / population needs at least 2 members, got {size}")
    return b[:, 0], b[:, 1]


def _seeded(X: np.ndarray, start, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The initial candidates X with their first rows replaced by ``start`` (k x D, clipped to the
    box); the random draws are the same with or without it."""
    if start is None:
        return X
    S = np.atleast_2d(np.asarray(start, dtype=float))
    if S.shape[1] != X.shape[1] or S.shape[0] > X.shape[0]:
        raise EstimatorError(f"start must be at most {X.shape[0]} candidates of {X.shape[1]} entries, got {S.shape}")
    X = X.copy()
    X[:S.shape[0]] = np.clip(S, lo, hi)
    return X


def _evaluate(fitness: Fitness, X: np.ndarray) -> np.ndarray:
    f = np.asarray(fitness(X), dtype=float).reshape(-1)
    if f.shape[0] != X.shape[0]:
        raise EstimatorError(f"the fitness returned {f.shape[0]} values for {X.shape[0]} candidates")
    return np.where(np.isfinite(f), f, np.inf)


def pso(fitness: Fitness, bounds: Sequence[Sequence[float]], iterations: int = 100, swarm: int = 20,
        rng: np.random.Generator | int = 0, c1: float = 1.5, c2: float = 2.0, w: tuple[float, float] = (1.0, 0.3),
        progress: Callable[[int, float], None] | None = None, start=None) -> Result:
    """Minimise ``fitness`` over the box ``bounds`` (D x 2) by PSO (see the module docstring);
    ``start`` (k x D) puts k known candidates in the initial swarm."""
    lo, hi = _check(bounds, iterations, swarm)
    rng = np.random.default_rng(rng)
    D = lo.size
    vmax = 0.5 * (hi - lo)
    X = _seeded(lo + rng.random((swarm, D)) * (hi - lo), start, lo, hi)
    V = (rng.random((swarm, D)) * 2 - 1) * vmax
    f = _evaluate(fitness, X)
    P, fP = X.copy(), f.copy()
    g = int(np.argmin(fP))
    res = Result("pso", P[g].copy(), float(fP[g]), evaluations=swarm)
    for it in range(iterations):
        wi = w[0] + (w[1] - w[0]) * (it / max(iterations - 1, 1))
        r1, r2 = rng.random((swarm, D)), rng.random((swarm, D))
        V = np.clip(wi * V + c1 * r1 * (P - X) + c2 * r2 * (P[g] - X), -vmax, vmax)
        X = X + V
        out = (X < lo) | (X > hi)
        X = np.clip(X, lo, hi)
        V[out] = 0.0
        f = _evaluate(fitness, X)
        better = f < fP
        P[better], fP[better] = X[better], f[better]
        g = int(np.argmin(fP))
        res.iteration(it, P[g], fP[g], swarm, progress)
    return res


def ga(fitness: Fitness, bounds: Sequence[Sequence[float]], iterations: int = 100, population: int = 20,
       rng: np.random.Generator | int = 0, crossover: float = 0.8, mutation: float = 0.01,
       progress: Callable[[int, float], None] | None = None, start=None) -> Result:
    """Minimise ``fitness`` over the box ``bounds`` by the real-coded GA of the module docstring;
    ``start`` (k x D) puts k known candidates in the initial population."""
    lo, hi = _check(bounds, iterations, population)
    if not (0 <= crossover <= 1 and 0 <= mutation <= 1):
        raise EstimatorError(f"crossover and mutation are probabilities, got {crossover} and {mutation}")
    rng = np.random.default_rng(rng)
    D, N = lo.size, population
    X = _seeded(lo + rng.random((N, D)) * (hi - lo), start, lo, hi)
    f = _evaluate(fitness, X)
    b = int(np.argmin(f))
    res = Result("ga", X[b].copy(), float(f[b]), evaluations=N)
    for it in range(iterations):
        i, j = rng.integers(0, N, (2, N))  # binary tournaments
        parents = np.where((f[i] <= f[j])[:, None], X[i], X[j])
        children = parents.copy()
        pairs = N // 2
        cross = rng.random(pairs) < crossover
        p1, p2 = parents[0:2 * pairs:2], parents[1:2 * pairs:2]
        low, span = np.minimum(p1, p2), np.abs(p1 - p2)
        blend = lambda: np.clip(low - 0.5 * span + rng.random(p1.shape) * 2.0 * span, lo, hi)  # noqa: E731
        c1_, c2_ = blend(), blend()
        children[0:2 * pairs:2] = np.where(cross[:, None], c1_, p1)
        children[1:2 * pairs:2] = np.where(cross[:, None], c2_, p2)
        mutate = rng.random((N, D)) < mutation
        children = np.where(mutate, lo + rng.random((N, D)) * (hi - lo), children)
        children[0] = X[b]  # the elite
        fc = _evaluate(fitness, children[1:])
        X, f = children, np.concatenate([[f[b]], fc])
        b = int(np.argmin(f))
        res.iteration(it, X[b], f[b], N - 1, progress)
    return res


METHODS = {"pso": pso, "ga": ga}


class ArmNoise:
    """Fitness of theta = log10 [q1 .. qn, r1, r2] (the diagonals of Q and R): the position MSE of the
    two-link arm's EKF over ``runs`` (recorded :class:`estimators.compiled.ArmRun`), averaged over the
    runs; all candidates of a call are evaluated together by the compiled kernel. ``n = 4`` is the
    paper's EKF (P0 = ones(4, 4)); ``n = 6`` adds the lumped torque disturbance states (P0 = ones(4, 4)
    on the arm, identity on d), the filter of ``fmulink reproduce robot``."""

    def __init__(self, runs, P0=None, x0=None, params: dict | None = None, n: int = 4):
        self.runs = list(runs)
        if not self.runs:
            raise EstimatorError("ArmNoise: at least one recorded run is needed")
        if n not in (4, 6):
            raise EstimatorError(f"ArmNoise: n is 4 or 6 states, got {n}")
        self.n = n
        if P0 is None:
            from .arm import paper_prior

            P0 = paper_prior(n == 6).cov
        self.P0 = np.asarray(P0, dtype=float)
        self.x0, self.params = x0, params
        self.evaluations = 0

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f"q{i + 1}" for i in range(self.n)) + ("r1", "r2")

    def qr(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.atleast_2d(np.asarray(theta, dtype=float))
        return 10.0 ** t[:, :self.n], 10.0 ** t[:, self.n:self.n + 2]

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        from .compiled import ekf_arm_mse

        q, r = self.qr(theta)
        total = np.zeros(q.shape[0])
        for run in self.runs:
            mse, _ = ekf_arm_mse(run, q, r, self.P0, self.x0, self.params)
            total += np.where(np.isfinite(mse), mse, np.inf)
        self.evaluations += q.shape[0]
        return total / len(self.runs)
