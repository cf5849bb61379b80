"""Estimators: a Gaussian value type, models, and filters behind one predict/update protocol.

- ``gaussian``: :class:`Gaussian` (mean, covariance, batched along leading axes), covariance numerics.
- ``models``: :class:`Model` (fx, hx, Q, R, optional Jacobians), numerical Jacobians, linear models.
- ``filters``: EKF, UKF, CKF, square-root CKF ("CKF1", paper A eq. 11-15), adaptive CKF ("CKF2",
  paper A eq. 16-19), all batched; ``FILTERS`` names them.
- ``fusion``: multi-node information fusion (paper A eq. 20-23), a cubature information filter per node.
- ``smo``: a sliding-mode observer for the two-link arm (paper B's comparison).
- ``arm``: the two-link arm (paper B eq. 26-33) as a filter model (optionally with a lumped torque
  disturbance as two more states); ``uav``: paper A's planar UAV (eq. 29), optionally with the wind;
  ``stochastic``: paper A's scalar system (eq. 1-2).
- ``registry``: filter models by name, and the ``[estimator]`` table the MAVLink stack runs.
- ``ekf_algebra``: the EKF's step algebra compiled by numba (prediction and Joseph-form update, one call each).
- ``compiled``: C kernels built like the FMUs (a batched EKF for the arm over a recorded run).
- ``tuning``: PSO and a GA (paper B §2.4, eq. 24-25) and the arm's noise-tuning fitness.

May import: base, fmus, cosim; never pymavlink or the bridge.
"""

from .filters import CKF, EKF, FILTERS, SRCKF, UKF, AdaptiveCKF, Estimator, Innovation
from .gaussian import Gaussian
from .models import Model, linear

__all__ = ["CKF", "EKF", "FILTERS", "SRCKF", "UKF", "AdaptiveCKF", "Estimator", "Innovation", "Gaussian", "Model",
           "linear"]
