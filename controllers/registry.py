"""The controllers the MAVLink stack can fly, by the name a scenario's ``[stack] controller`` gives.

Adding one is a module with the control law (a callable ``law(t, estimate, reference)`` with
``reset()``) and one :func:`register` call below. An entry declares:

- ``needs``: what the stack hands the law as its estimate: ``"telemetry"`` (the received values as
  they are), ``"state"`` ([positions..., velocities...]: from the filter's mean, or without one the
  telemetry values the ``[stack] state`` key names), ``"mean"`` (the filter's mean) or
  ``"gaussian"`` (the filter's :class:`estimators.Gaussian`, mean and covariance);
- ``output``: what the law returns and the stack sends: ``"position"`` (north, east: a position
  setpoint), ``"velocity"`` (speed along the heading, turn rate: a body-frame velocity setpoint) or
  ``"controls"`` (one value per vehicle input: actuator controls);
- ``params``: the ``[stack]`` keys it takes (:class:`Param`), handed to ``build`` with their defaults
  filled in, and ``models``: the estimator models it runs on (for the error when they do not fit).

``build(params, context)`` makes the law; a ``ValueError`` it raises becomes a scenario error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from base import waypoints
from base.tables import TableReader

from .formation import Formation, FormationSlot
from .guidance import MapGuidance
from .pd import JointPD
from .predictive import PredictiveController
from .robot import VARIANTS
from .waypoints import WaypointMission

NEEDS = ("telemetry", "state", "mean", "gaussian")
OUTPUTS = ("position", "velocity", "controls")


@dataclass(frozen=True)
class Param:
    """One ``[stack]`` key: ``kind`` is number | integer | numbers | pairs | points | string (points: waypoints,
    base.waypoints)."""

    kind: str
    default: Any = None


@dataclass(frozen=True)
class Context:
    """What the stack knows when it builds a law."""

    n_inputs: int  # the command values the vehicle takes
    estimator: Any = None  # the stack's filter (a predictive law plans with it), or None
    model_input: Callable | None = None  # the filter model's input for commands v at time t, i steps on
    slot: int = 0  # in a fleet: this vehicle's index
    shared: dict | None = None  # in a fleet: one dict for every vehicle's law (a formation's board); else None


@dataclass(frozen=True)
class ControllerEntry:
    build: Callable[[Mapping[str, Any], Context], Callable]
    needs: str
    output: str
    params: Mapping[str, Param] = field(default_factory=dict)
    models: tuple[str, ...] = ()  # estimator models (prefixes) it runs on; () for any


CONTROLLERS: dict[str, ControllerEntry] = {}


def register(name: str, entry: ControllerEntry) -> None:
    """Make ``name`` a ``[stack] controller``."""
    if entry.needs not in NEEDS or entry.output not in OUTPUTS:
        raise ValueError(f"controller {name!r}: needs must be one of {NEEDS} and output one of {OUTPUTS}")
    CONTROLLERS[name] = entry


def parse_params(r: TableReader, names) -> dict[str, Any]:
    """The controller keys among ``names`` present in the table of ``r``, checked by kind."""
    kinds = {k: p.kind for e in CONTROLLERS.values() for k, p in e.params.items()}
    out: dict[str, Any] = {}
    for k in names:
        if k not in r.table:
            continue
        kind = kinds[k]
        if kind == "number":
            out[k] = float(r.get(k, (int, float), "a number"))
        elif kind == "integer":
            out[k] = r.get(k, (int,), "an integer")
        elif kind == "string":
            out[k] = r.get(k, (str,), "a string")
        elif kind == "numbers":
            out[k] = r.numbers(k)
        elif kind == "points":
            w = r.get(k, (list,), f"an array of waypoints: {waypoints.SHAPE}")
            points = waypoints.parse(w)
            if points is None:
                raise r.error(k, f"expected an array of waypoints, each {waypoints.SHAPE} (finite numbers), "
                                 f"got {w!r}")
            out[k] = points
        else:  # pairs
            w = r.get(k, (list,), "an array of [north, east] pairs")
            if not w or not all(isinstance(p, list) and len(p) == 2 and all(isinstance(c, (int, float)) for c in p)
                                for p in w):
                raise r.error(k, f"expected an array of [north, east] pairs, got {w!r}")
            out[k] = tuple((float(a), float(b)) for a, b in w)
    return out


def param_names() -> set[str]:
    """Every key a registered controller takes (all are valid ``[stack]`` keys)."""
    return {k for e in CONTROLLERS.values() for k in e.params}


def build(name: str, params: Mapping[str, Any], context: Context) -> Callable:
    """The law ``name`` with ``params`` (the given keys; the entry's defaults fill the rest)."""
    e = CONTROLLERS[name]
    full = {k: params.get(k, p.default) for k, p in e.params.items()}
    return e.build(full, context)


# ---- the registered controllers ----------------------------------------------------------------

register("waypoints", ControllerEntry(
    lambda p, c: WaypointMission(p["waypoints"], p["acceptance_radius"]), needs="telemetry", output="position",
    params={"waypoints": Param("points", ((0.0, 0.0),)), "acceptance_radius": Param("number", 0.3)}))

register("pd", ControllerEntry(
    lambda p, c: JointPD(p["kp"], p["kd"], p["limit"] or math.inf), needs="state", output="controls",
    params={"kp": Param("numbers", ()), "kd": Param("numbers", ()), "limit": Param("numbers", ())}))


def _constant(p, c: Context):
    command = np.array(p["command"] or [0.0] * c.n_inputs)
    return lambda t, estimate, reference: command


register("constant", ControllerEntry(_constant, needs="telemetry", output="controls",
                                     params={"command": Param("numbers", ())}))


def _arm(variant: str):
    def make(p, c: Context):
        law = VARIANTS[variant]()
        if p["limit"]:
            law.limit = np.broadcast_to(np.asarray(p["limit"], dtype=float), (2,)).copy()
        return law
    return make


for _variant in VARIANTS:  # paper B: fl, fl_smc, fl_smc_fuzzy
    register(_variant, ControllerEntry(_arm(_variant), needs="mean", output="controls",
                                       params={"limit": Param("numbers", ())},
                                       models=("two_link", "two_link_disturbance")))

register("guidance", ControllerEntry(
    lambda p, c: MapGuidance(p["map"], p["duration"]), needs="mean", output="velocity",
    params={"map": Param("string", ""), "duration": Param("number", 400.0)}, models=("uav_wind",)))


def _predictive(p, c: Context):
    kw = {k: p[k] for k in ("horizon", "u_min", "u_max", "y_min", "y_max", "p", "iterations") if p[k] is not None}
    if p["u_nominal"]:
        kw["u_nominal"] = p["u_nominal"]
    return PredictiveController(c.estimator, inputs=c.model_input, **kw)


register("predictive", ControllerEntry(  # paper A eq. 24-28 on the stack's filter
    _predictive, needs="gaussian", output="controls",
    params={"horizon": Param("integer", 5), "u_min": Param("numbers", None), "u_max": Param("numbers", None),
            "y_min": Param("numbers", None), "y_max": Param("numbers", None), "p": Param("number", 0.05),
            "iterations": Param("integer", 2), "u_nominal": Param("numbers", ())}))


def _formation(p, c: Context):
    if c.shared is None:
        raise ValueError("controller 'formation' flies a fleet: add a [fleet] table")
    board = c.shared.get("formation")
    if board is None:
        board = c.shared["formation"] = Formation(p["formation"], p["formation_offsets"], p["waypoints"],
                                                  p["acceptance_radius"], p["formation_speed"], p["avoid_radius"],
                                                  p["formation_frame"])
    return FormationSlot(board, c.slot)


register("formation", ControllerEntry(  # a fleet: leader-follower or a virtual structure (controllers.formation)
    _formation, needs="telemetry", output="position",
    params={"formation": Param("string", "leader_follower"), "formation_offsets": Param("pairs", ()),
            "formation_speed": Param("number", 1.0), "avoid_radius": Param("number", 0.0),
            "formation_frame": Param("string", "north_east"),
            "waypoints": Param("points", ((0.0, 0.0),)), "acceptance_radius": Param("number", 0.3)}))
