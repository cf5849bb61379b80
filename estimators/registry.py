"""Filter models by name, and the ``[estimator]`` table that picks one for the MAVLink stack.

An entry says how a plant's telemetry and commands meet a filter model: which telemetry values the
filter updates with (``measured``), how many command values it predicts with (``inputs``) and how
they become the model's input (``model_input``), its prior, and where the positions and velocities
sit in its state (a joint PD takes [positions..., velocities...]). Every filter of
``estimators.FILTERS`` runs on every model.

- ``two_link``: paper B's arm, 4 states [q1, q1', q2, q2'] (:func:`estimators.arm.two_link_model`),
  measured q1_meas, q2_meas, inputs tau1, tau2; prior x = 0, P0 = ones(4, 4) as in paper B (not
  positive definite: the first prediction's Q makes it so; the point filters repair it, see
  ``estimators.gaussian.cholesky``).
- ``two_link_disturbance``: the same with the lumped torque disturbance [d1, d2] as two more states
  (6 entries of q), prior variance 1 on d.
- ``uav_wind``: paper A's planar UAV with the wind as two states, 7 states [px, py, psi, v, wz, wx,
  wy] (:func:`estimators.uav.uav_model` with ``wind=True``), measured the position and heading the
  vehicle reports (x, y, psi), inputs the speed and turn-rate commands; prior at the first
  measurement (:func:`estimators.uav.wind_prior`, as ``reproduce uav``).
- ``stochastic``: paper A's scalar system of eq. 1-2 (:func:`estimators.stochastic.stochastic_model`,
  SPEC's a, b, c, omega), measured y, input r; the model's input is [r, k] with the sample index
  k = t / 1 s (the FMU's default sample time Ts = 1 s); prior x = 1, P = 1 (as experiment A1).

The ``[estimator]`` table (:data:`SECTION`)::

    [estimator]
    filter = "ekf"                    # ekf | ukf | ckf | srckf | ackf
    model = "two_link"                # a model above (default: the vehicle plant's built-in name)
    q = [1e-8, 1e-3, 1e-8, 1e-3]      # diagonal of Q, one entry per filter state
    r = [1e-5, 1e-5]                  # diagonal of R, one entry per measurement

``fmulink tune`` writes one. The stack checks it against the model it names when it takes it
(:mod:`bridge.stack.spec`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

from base.errors import EstimatorError
from base.tables import TableReader

from .arm import paper_prior, two_link_model
from .filters import FILTERS
from .gaussian import Gaussian
from .models import Model
from .stochastic import stochastic_model
from .uav import uav_model, wind_prior


def _same_input(u: np.ndarray, t: float, i: int = 0) -> np.ndarray:
    return u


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
    # the model's input for commands u (shape (..., inputs)) applied from time t, i steps later
    model_input: Callable[[np.ndarray, float, int], np.ndarray] = _same_input


def _arm(disturbance: bool):
    return lambda dt, Q, R: two_link_model(dt, Q, R, disturbance=disturbance)


def _stochastic_input(u: np.ndarray, t: float, i: int = 0) -> np.ndarray:
    """[r, k]: the command and the sample index of the step it applies to (Ts = 1 s)."""
    u = np.asarray(u, dtype=float)
    return np.concatenate([u, np.full(u.shape[:-1] + (1,), t + i)], axis=-1)


MODELS = {
    "two_link": ModelEntry(_arm(False), 4, ("q1_meas", "q2_meas"), 2, (0, 2), (1, 3), lambda z: paper_prior(False)),
    "two_link_disturbance": ModelEntry(_arm(True), 6, ("q1_meas", "q2_meas"), 2, (0, 2), (1, 3),
                                       lambda z: paper_prior(True)),
    "uav_wind": ModelEntry(lambda dt, Q, R: uav_model(dt, Q, R, wind=True), 7, ("x", "y", "psi"), 2, (0, 1), (),
                           lambda z: wind_prior(z[0], z[1], z[2]), angle=2),
    "stochastic": ModelEntry(lambda dt, Q, R: stochastic_model(float(Q[0, 0]), float(R[0, 0])), 1, ("y",), 1,
                             (0,), (), lambda z: Gaussian(np.array([1.0]), np.array([[1.0]])),
                             model_input=_stochastic_input),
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
    e = entry(model_name, q, r)
    return FILTERS[filter_name](e.build(dt, np.diag(q), np.diag(r))), e


@dataclass(frozen=True)
class EstimatorSpec:
    """The ``[estimator]`` table: which filter the stack runs and the diagonals of its Q and R."""

    filter: str = "ekf"
    q: tuple[float, ...] = ()
    r: tuple[float, ...] = ()
    model: str = ""  # a model of MODELS; default: the vehicle plant's built-in name


class EstimatorSection:
    """The ``[estimator]`` table as a scenario section (:class:`cosim.scenario.Section`)."""

    name = "estimator"

    def parse(self, table: Mapping[str, Any], source: str, core, parsed) -> EstimatorSpec:
        er = TableReader(source, table, "estimator", {"filter", "q", "r", "model"})
        filt = er.get("filter", (str,), "a filter name", "ekf")
        if filt not in FILTERS:
            raise er.error("filter", f"expected one of {', '.join(FILTERS)}, got {filt!r}")
        diag = {}
        for k in ("q", "r"):
            v = er.get(k, (list,), "an array of positive numbers", [])
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0
                       for x in v):
                raise er.error(k, f"expected an array of finite positive numbers, got {v!r}")
            diag[k] = tuple(float(x) for x in v)
        return EstimatorSpec(filt, diag["q"], diag["r"], er.get("model", (str,), "a model name", ""))


SECTION = EstimatorSection()
