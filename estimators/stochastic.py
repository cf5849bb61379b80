"""Paper A's scalar stochastic system (eq. 1-2; SPEC.md, plant 1) as a filter model.

    x[k+1] = a x[k] + b x[k] / (1 + x[k]^2) + c cos(omega k) + r[k] + w[k]
    y[k]   = x[k]^2 / 20 + v[k]

Input u = [r, k]: the known input and the sample index (the model is time-varying through
cos(omega k)). The disturbance G s[k] of the plant is unknown to the filter. Defaults are SPEC's.
"""

from __future__ import annotations

import numpy as np

from .models import Model


def stochastic_model(Q: float, R: float, a=0.3, b=1.0, c=0.8, omega=1.2) -> Model:
    """The filter's model of eq. 1-2; u = [r, k] (the known input and the sample index)."""

    def fx(x, u, dt):  # one sample per call: dt is not used
        r, k = u[..., :1], u[..., 1:2]
        return a * x + b * x / (1.0 + x * x) + c * np.cos(omega * k) + r

    def F(x, u, dt):
        return (a + b * (1.0 - x * x) / (1.0 + x * x) ** 2)[..., None]

    return Model(fx=fx, hx=lambda x: x * x / 20.0, Q=np.array([[Q]]), R=np.array([[R]]), F=F,
                 H=lambda x: (x / 10.0)[..., None])
