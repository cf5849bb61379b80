"""Filter models by name, for the MAVLink stack's ``[estimator]`` (see :mod:`bridge.stack`).

An entry says how a plant's telemetry and commands meet a filter model: which telemetry values the
filter updates with (``measured``), how many command values it predicts with (``inputs``), its
prior, and where the positions and velocities sit in its state (a joint PD takes
[positions..., velocities...]). Every filter of ``estimators.FILTERS`` runs on every model.

- ``two_link``: paper B's arm, 4 states [q1, q1', q2, q2'] (:func:`estimators.arm.two_link_model`),
  measured q1_meas, q2_meas, inputs tau1, tau2; prior x = 0, P0 = ones(4, 4) as in paper B (not
  positive definite: the first prediction's Q makes it so; the point filters repair it, see
  ``estimators.gaussian.cholesky``).
- ``two_link_disturbance``: the same with the lumped torque disturbance [d1, d2] as two more states
  (6 entries of q), prior variance 1 on d.
- ``uav_wind``: paper A's planar UAV with the wind as two states, 7 states [px, py, psi, v, wz, wx,
  wy] (:func:`estimators.uav.uav_model` with ``wind=True``), measured the position and heading the
  vehicle reports (x, y, psi), inputs the speed and turn-rate commands; prior at the first
  measurement, variances 0.1 m^2 on position, 0.01 on the rest (as ``reproduce uav``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from bridge.errors import EstimatorError

from .gaussian import Gaussian
from .models import Model


@dataclass(frozen=True)
class ModelEntry:
    build: Callable[[float, np.ndarray, np.ndarray], Model]  # (dt, Q, R) -> Model
    n: int
    measured: tuple[str, ...]
    inputs: int
    positions: tuple[int, ...]
    velocities: tuple[int, ...]
    prior: Callable[[np.ndarray], Gaussian]  # the first measurement -> the prior
    angle: int | None = None  # the measured heading (unwrapped against the prediction), if any


def _arm(disturbance: bool):
    def build(dt, Q, R):
        from .arm import two_link_model

        return two_link_model(dt, Q, R, disturbance=disturbance)
    return build


def _arm_prior(disturbance: bool):
    def prior(z):
        from .arm import paper_prior

        return paper_prior(disturbance)
    return prior


def _uav(dt, Q, R):
    from .uav import uav_model

    return uav_model(dt, Q, R, wind=True)


def _uav_prior(z):
    return Gaussian(np.array([z[0], z[1], z[2], 0.0, 0.0, 0.0, 0.0]), np.diag([0.1, 0.1] + [0.01] * 5))


MODELS = {
    "two_link": ModelEntry(_arm(False), 4, ("q1_meas", "q2_meas"), 2, (0, 2), (1, 3), _arm_prior(False)),
    "two_link_disturbance": ModelEntry(_arm(True), 6, ("q1_meas", "q2_meas"), 2, (0, 2), (1, 3), _arm_prior(True)),
    "uav_wind": ModelEntry(_uav, 7, ("x", "y", "psi"), 2, (0, 1), (), _uav_prior, angle=2),
}


def entry(model_name: str, q, r) -> ModelEntry:
    """The model's entry, with the diagonals ``q`` and ``r`` checked against it (an error names the key)."""
    if model_name not in MODELS:
        raise EstimatorError(f"estimator.model: no model {model_name!r} (known: {', '.join(MODELS)})")
    e = MODELS[model_name]
    if len(q) != e.n or len(r) != len(e.measured):
        raise EstimatorError(f"estimator.q: model {model_name!r} needs {e.n} entries in q and {len(e.measured)} "
                             f"in r, got {len(q)} and {len(r)}")
    return e


def make_filter(filter_name: str, model_name: str, q, r, dt: float):
    """(filter, entry) for ``[estimator]``: diagonal Q and R from ``q`` and ``r``."""
    from .filters import FILTERS

    e = entry(model_name, q, r)
    return FILTERS[filter_name](e.build(dt, np.diag(q), np.diag(r))), e
