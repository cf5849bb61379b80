"""A joint-space PD controller with torque limits: tau = clip(Kp (q_ref - q) - Kd q', -limit, limit)."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np


class JointPD:
    """``pd(t, (q..., dq...), q_ref) -> tau``; gains and limits validated at construction."""

    def __init__(self, kp: Sequence[float], kd: Sequence[float], limit: Sequence[float] | float = math.inf):
        self.kp = np.asarray(kp, dtype=float)
        self.kd = np.asarray(kd, dtype=float)
        self.limit = np.broadcast_to(np.asarray(limit, dtype=float), self.kp.shape).copy()
        if self.kp.ndim != 1 or self.kp.shape != self.kd.shape:
            raise ValueError(f"kp and kd must be vectors of one length, got {self.kp.shape} and {self.kd.shape}")
        if np.any(self.kp < 0) or np.any(self.kd < 0) or not np.all(np.isfinite(self.kp)) or not np.all(np.isfinite(self.kd)):
            raise ValueError("gains must be finite and >= 0")
        if np.any(self.limit <= 0):
            raise ValueError(f"torque limits must be positive, got {self.limit}")
        self._kp, self._kd, self._limit = self.kp.tolist(), self.kd.tolist(), self.limit.tolist()

    def reset(self) -> None:
        pass

    def __call__(self, t: float, estimate: Sequence[float], reference: Sequence[float]) -> list[float]:
        n = len(self._kp)
        out = []
        for i in range(n):  # plain floats: a 2-joint law is cheaper without numpy's per-call overhead
            tau = self._kp[i] * (reference[i] - estimate[i]) - self._kd[i] * estimate[n + i]
            lim = self._limit[i]
            out.append(-lim if tau < -lim else (lim if tau > lim else tau))
        return out
