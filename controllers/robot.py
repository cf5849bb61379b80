"""Feedback linearization, sliding mode and a fuzzy switching gain for the two-link arm (paper B).

With e = q - q_d, the tracking error, and the nominal model's M, C, G (``estimators.arm``):

- :class:`FeedbackLinearization` (paper B eq. 2-3): tau = M(q) v + C(q, q') q' + G(q) with
  v = q_d'' - k1 e' - k0 e, so the nominal closed loop is e'' + k1 e' + k0 e = 0 (paper: k0 = 200,
  k1 = 50).
- ``switching="sign" | "boundary"`` adds the sliding-mode term (eq. 4-7): s = e' + lambda e and
  v -= K sgn(s) (``sign``) or K sat(s / phi) (``boundary``, a boundary layer of width phi)
  (paper: K = 10, lambda = 5).
- :class:`FuzzyGain` (eq. 8-9) replaces the constant K by K_fuzzy(s): one input s, one output,
  singleton fuzzifier, product inference, centre-average defuzzifier, three rules
  "s is N -> K big", "s is Z -> K small", "s is P -> K big" with Gaussian memberships; the gain is
  high far from the surface and low near it, which cuts chattering.

Every controller is a callable ``(t, estimate, reference) -> tau`` (estimate = [q1, q1', q2, q2'],
optionally followed by a lumped torque-disturbance estimate [d1, d2] that the torque cancels,
reference = [q1_d, q2_d]) with ``reset()``; gains and limits are validated when it is built, and the
torque is saturated at ``limit``.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from estimators.arm import NOMINAL, dynamics_terms

SWITCHING = ("none", "sign", "boundary", "fuzzy")


def _positive(name: str, value: float, allow_zero: bool = False) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else 'positive'} and finite, got {value!r}")
    return value


RULE_BASES = ("symmetric", "paper")


class FuzzyGain:
    """K_fuzzy(s) = sum_i mu_i(s) K_i / sum_i mu_i(s) over three rules on s (N, Z, P).

    Memberships: mu_Z(s) = exp(-(s / width)^2); mu_N, mu_P the same Gaussians centred at -/+ ``centre``.
    Rule bases (``rule_base``):
    - ``"symmetric"`` (the default, SPEC's reading): N -> big, Z -> small, P -> big: the gain is high
      far from the surface on either side and low near it, which is what paper B's text asks of it;
    - ``"paper"``: the rules as paper B prints them (section 3, Fig. 5): N -> big, Z -> "Z", P ->
      small, with "Z" read as small (the output sets are only Small and Big). It gives the small gain
      for every s > 0, so the surface is approached slowly from that side; it is shipped for
      comparison (``reproduce robot`` reports it beside) and is not the default for that reason.
    ``rules`` gives the three consequents (N, Z, P) directly instead.
    """

    def __init__(self, small: float = 2.0, big: float = 10.0, centre: float = 1.0, width: float = 0.5,
                 rules: Sequence[float] | None = None, rule_base: str = "symmetric"):
        self.small, self.big = _positive("small", small, True), _positive("big", big)
        self.centre, self.width = _positive("centre", centre), _positive("width", width)
        if rule_base not in RULE_BASES:
            raise ValueError(f"rule_base must be one of {RULE_BASES}, got {rule_base!r}")
        self.rule_base = rule_base
        default = (self.big, self.small, self.big) if rule_base == "symmetric" else (self.big, self.small, self.small)
        self.rules = tuple(rules) if rules is not None else default
        if len(self.rules) != 3 or min(self.rules) < 0:
            raise ValueError(f"rules: three non-negative consequents (N, Z, P), got {rules!r}")

    def memberships(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float)[..., None]
        centres = np.array([-self.centre, 0.0, self.centre])
        return np.exp(-(((s - centres) / self.width) ** 2))

    def __call__(self, s) -> np.ndarray:
        mu = self.memberships(s)
        return (mu @ np.asarray(self.rules)) / np.maximum(mu.sum(axis=-1), 1e-300)


class FeedbackLinearization:
    """Computed torque on the nominal arm, optionally with a sliding-mode term (see module doc)."""

    def __init__(self, k0: float = 200.0, k1: float = 50.0, switching: str = "none", K: float = 10.0,
                 lam: float = 5.0, phi: float = 0.05, fuzzy: FuzzyGain | None = None,
                 limit: float | Sequence[float] = math.inf, params: dict | None = None):
        if switching not in SWITCHING:
            raise ValueError(f"switching must be one of {SWITCHING}, got {switching!r}")
        self.k0, self.k1 = _positive("k0", k0), _positive("k1", k1, True)
        self.K, self.lam, self.phi = _positive("K", K, True), _positive("lambda", lam), _positive("phi", phi)
        self.switching = switching
        self.fuzzy = fuzzy if fuzzy is not None else (FuzzyGain(big=K) if switching == "fuzzy" else None)
        self.limit = np.broadcast_to(np.asarray(limit, dtype=float), (2,)).copy()
        if np.any(self.limit <= 0):
            raise ValueError(f"torque limits must be positive, got {self.limit}")
        self.p = dict(NOMINAL, **(params or {}))

    def reset(self) -> None:
        pass

    def terms(self, x: np.ndarray):
        """M, (C q' + G) of the nominal model at x = [q1, q1', q2, q2']."""
        M11, M12, M22, Cq1, Cq2, G1a, G1b = dynamics_terms(*x, self.p, math.cos, math.sin)
        return np.array([[M11, M12], [M12, M22]]), np.array([Cq1 + G1a + G1b, Cq2 + G1b])

    def sliding_surface(self, x: np.ndarray, reference: Sequence[float]) -> np.ndarray:
        e = np.array([x[0] - reference[0], x[2] - reference[1]])
        return np.array([x[1], x[3]]) + self.lam * e

    def __call__(self, t: float, estimate: Sequence[float], reference: Sequence[float]) -> np.ndarray:
        """``estimate`` is [q1, q1', q2, q2'], or with a lumped torque disturbance estimate [.., d1, d2]
        (``estimators.arm.two_link_model(disturbance=True)``), which the torque then cancels."""
        x = np.asarray(estimate, dtype=float)
        d = x[4:6] if x.shape[0] == 6 else 0.0
        x = x[:4]
        e = np.array([x[0] - reference[0], x[2] - reference[1]])
        de = np.array([x[1], x[3]])
        v = -self.k1 * de - self.k0 * e  # q_d'' = 0: set-point regulation
        if self.switching != "none":
            s = de + self.lam * e
            if self.switching == "sign":
                v = v - self.K * np.sign(s)
            elif self.switching == "boundary":
                v = v - self.K * np.clip(s / self.phi, -1.0, 1.0)
            else:
                v = v - self.fuzzy(s) * np.sign(s)
        M, n = self.terms(x)
        return np.clip(M @ v + n - d, -self.limit, self.limit)


# paper B's three controllers (experiment B and the stack's fl, fl_smc, fl_smc_fuzzy)
VARIANTS = {
    "fl": lambda: FeedbackLinearization(k0=200, k1=50),
    "fl_smc": lambda: FeedbackLinearization(k0=200, k1=50, switching="sign", K=10, lam=5),
    # fuzzy gain: 10 far from the surface (the paper's K), 5 near it, memberships centred at +-0.5 with
    # width 0.25 (chosen with the plain EKF from a small grid; kept when the disturbance states came)
    "fl_smc_fuzzy": lambda: FeedbackLinearization(k0=200, k1=50, switching="fuzzy", K=10, lam=5,
                                                  fuzzy=FuzzyGain(small=5.0, big=10.0, centre=0.5, width=0.25)),
}
# the same with paper B's printed rule base (N -> big, Z -> small, P -> small), reported beside
EXTRA = {"fl_smc_fuzzy_paper_rules": lambda: FeedbackLinearization(
    k0=200, k1=50, switching="fuzzy", K=10, lam=5,
    fuzzy=FuzzyGain(small=5.0, big=10.0, centre=0.5, width=0.25, rule_base="paper"))}
