"""The ``[stack]`` table: the controller stack's configuration (see :mod:`bridge.stack.client`).

    [stack]
    controller = "waypoints"          # a controller of controllers.registry (its own keys below it)
    altitude = 2.0                    # uav: commanded height above home, m
    reference = [1.22, 1.57]          # the reference handed to the controller every frame
    state = ["q1_meas", "dq1"]        # generic, no [estimator]: the telemetry values of a "state" estimate
    prestream = 1.0                   # real time, PX4: s of setpoint stream before OFFBOARD
    command_retry = 0.5               # s before an unacknowledged command is sent again
    stream_interval_us = 50000        # real time: the telemetry interval the stack asks for (20 Hz)
    ready_timeout = 120.0             # s to retry arming while the vehicle refuses it (initialising)
    arm_retry = 2.0                   # s between those attempts
    takeoff_timeout = 60.0            # ardupilot: s to reach the takeoff altitude before the first setpoint
    progress_timeout = 60.0           # s (vehicle time) without getting 0.5 m closer to the setpoint: an error
    land = false                      # uav: land after the last waypoint, end once disarmed
    clock = "autopilot"               # real time: the timeouts, retries and heartbeats run on the autopilot's
                                      # time (time_boot_ms of what it sends), so a flight at 10x real time
                                      # decides as at 1x; "wall": on the wall clock
    on_failsafe = "error"             # the vehicle leaves offboard/GUIDED or disarms by itself: an error
                                      # (default), or "follow": stop commanding, end once it has disarmed
    events = [                        # acts on the autopilot over MAVLink at a vehicle time (s):
      { time = 20.0, inject_failure = "gps", failure = "off" },   # MAV_CMD_INJECT_FAILURE (unit, type)
      { time = 5.0, param = "SIM_GPS_DISABLE", value = 1 },       # PARAM_SET (an integer value: INT32)
      { time = 30.0, until = 35.0, link = "down" },               # the link to the autopilot is cut
    ]
    waypoints = [[6.0, 0.0], ...]     # the controller's keys: waypoints, acceptance_radius, kp, kd,
                                      # limit, command, map, duration, horizon, u_min, ... (each
                                      # controller's entry in controllers.registry lists its own)

With an ``[estimator]`` table the stack runs that filter; this section checks it against its model
and the controller (the model defaults to the vehicle plant's built-in name).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Mapping

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from base.errors import EstimatorError, ScenarioError
from base.tables import TableReader
from controllers.registry import CONTROLLERS, param_names, parse_params
from estimators.registry import MODELS, EstimatorSpec, entry

from bridge.vehicle.spec import VehicleSpec


FAILURE_UNITS = {e.name.removeprefix("FAILURE_UNIT_").removeprefix("SENSOR_").removeprefix("SYSTEM_").lower(): k
                 for k, e in mavlink.enums["FAILURE_UNIT"].items() if not e.name.endswith("ENUM_END")}
FAILURE_TYPES = {e.name.removeprefix("FAILURE_TYPE_").lower(): k for k, e in mavlink.enums["FAILURE_TYPE"].items()
                 if not e.name.endswith("ENUM_END")}
ON_FAILSAFE = ("error", "follow")


@dataclass(frozen=True)
class StackEvent:
    """At ``time`` (s, the vehicle's clock): ``kind`` inject_failure (unit, type, instance), param
    (name, value) or link (down until ``until``)."""

    time: float
    kind: str
    name: str = ""  # the failure unit or the parameter
    value: float | int = 0  # the failure type or the parameter's value
    instance: int = 0
    until: float = 0.0

    def describe(self) -> str:
        if self.kind == "inject_failure":
            ftype = next(k for k, v in FAILURE_TYPES.items() if v == self.value)
            return f"inject_failure {self.name} {ftype}" + (f" #{self.instance}" if self.instance else "")
        if self.kind == "param":
            return f"param {self.name} = {self.value}"
        return f"link down until {self.until:g} s"


def parse_events(r: TableReader) -> tuple[StackEvent, ...]:
    raw = r.get("events", (list,), "an array of tables", [])
    out = []
    for i, e in enumerate(raw):
        er = TableReader(r.source, e, f"stack.events[{i}]", {"time", "inject_failure", "failure", "instance",
                                                             "param", "value", "link", "until"})
        t = er.get("time", (int, float), "a time in seconds", None, required=True)
        if not (math.isfinite(t) and t >= 0):
            raise er.error("time", f"must be a finite time >= 0 s, got {t!r}")
        kinds = [k for k in ("inject_failure", "param", "link") if k in e]
        if len(kinds) != 1:
            raise er.error("", f"expected exactly one of inject_failure, param, link (got {', '.join(kinds) or 'none'})")
        kind = kinds[0]
        allowed = {"time", kind} | {"inject_failure": {"failure", "instance"}, "param": {"value"},
                                    "link": {"until"}}[kind]
        extra = sorted(set(e) - allowed)
        if extra:
            raise er.error(extra[0], f"not a key of a {kind} event (its keys: {', '.join(sorted(allowed))})")
        if kind == "inject_failure":
            unit = er.get("inject_failure", (str,), "a failure unit name")
            if unit not in FAILURE_UNITS:
                raise er.error("inject_failure", f"expected one of {', '.join(FAILURE_UNITS)}, got {unit!r}")
            ftype = er.get("failure", (str,), "a failure type name", "off")
            if ftype not in FAILURE_TYPES:
                raise er.error("failure", f"expected one of {', '.join(FAILURE_TYPES)}, got {ftype!r}")
            instance = er.get("instance", (int,), "an instance number (0: all)", 0)
            out.append(StackEvent(float(t), kind, unit, FAILURE_TYPES[ftype], instance))
        elif kind == "param":
            name = er.get("param", (str,), "a parameter name")
            if not 0 < len(name) <= 16:
                raise er.error("param", f"a MAVLink parameter name has 1 to 16 characters, got {name!r}")
            value = er.get("value", (int, float), "a number", None, required=True)
            if not math.isfinite(value):
                raise er.error("value", f"must be finite, got {value!r}")
            out.append(StackEvent(float(t), kind, name, value))
        else:
            if er.get("link", (str,), '"down"') != "down":
                raise er.error("link", f'expected "down", got {e["link"]!r}')
            until = er.get("until", (int, float), "a time in seconds", None, required=True)
            if not (math.isfinite(until) and until > t):
                raise er.error("until", f"must be after time {t:g} s, got {until!r}")
            out.append(StackEvent(float(t), kind, until=float(until)))
    return tuple(sorted(out, key=lambda ev: ev.time))


@dataclass(frozen=True)
class StackSpec:
    """The ``[stack]`` table of a scenario."""

    controller: str = "waypoints"
    altitude: float = 2.0  # uav: commanded height above home (reported by the planar vehicle)
    state: tuple[str, ...] = ()  # generic: the telemetry values that form the controller's estimate
    reference: tuple[float, ...] = ()
    prestream: float = 1.0
    command_retry: float = 0.5
    stream_interval_us: int = 50_000  # real time: the telemetry rate the stack asks for (20 Hz)
    ready_timeout: float = 120.0  # s to keep asking a vehicle that refuses to arm while it initialises
    arm_retry: float = 2.0  # s between those arming attempts
    takeoff_timeout: float = 60.0  # ardupilot: s to reach the takeoff altitude before the mission starts
    progress_timeout: float = 60.0  # s of vehicle time without getting 0.5 m closer to the setpoint: an error
    land: bool = False  # uav: land after the last waypoint and end when the vehicle has disarmed
    on_failsafe: str = "error"  # the vehicle leaves offboard or disarms by itself: error | follow
    clock: str = "autopilot"  # real time: what the waits run on: the autopilot's time_boot_ms | the wall clock
    events: tuple[StackEvent, ...] = ()  # acts on the autopilot at a vehicle time
    params: Mapping[str, Any] = field(default_factory=dict)  # the controller's keys as given
    estimator: EstimatorSpec | None = None  # the scenario's [estimator], its model resolved

    def planned_path(self) -> tuple[tuple[float, float], ...] | None:
        """The horizontal path a waypoint mission plans (north, east): from home (0, 0) through its
        waypoints; None for a controller without waypoints."""
        wps = self.params.get("waypoints")
        if not wps:
            return None
        return ((0.0, 0.0),) + tuple((float(p[0]), float(p[1])) for p in wps)


CLOCKS = ("autopilot", "wall")
STACK_KEYS = ("controller", "altitude", "state", "reference", "prestream", "command_retry", "stream_interval_us",
              "ready_timeout", "arm_retry", "takeoff_timeout", "progress_timeout", "land", "on_failsafe", "events",
              "clock")


def parse_stack(raw: dict, source: str) -> StackSpec:
    r = TableReader(source, raw, "stack", set(STACK_KEYS) | param_names())
    kw: dict[str, Any] = {}
    if "controller" in raw:
        kw["controller"] = r.get("controller", (str,), "a controller name")
        if kw["controller"] not in CONTROLLERS:
            raise r.error("controller", f"expected one of {', '.join(CONTROLLERS)}, got {kw['controller']!r}")
    for k in ("altitude", "prestream", "command_retry", "ready_timeout", "arm_retry", "takeoff_timeout",
              "progress_timeout"):
        if k in raw:
            kw[k] = float(r.get(k, (int, float), "a number"))
    for k in ("command_retry", "ready_timeout", "arm_retry", "takeoff_timeout", "progress_timeout"):
        if k in kw and not kw[k] > 0:
            raise r.error(k, f"must be positive, got {kw[k]}")
    if "land" in raw:
        kw["land"] = r.get("land", (bool,), "true or false")
    if "on_failsafe" in raw:
        kw["on_failsafe"] = r.get("on_failsafe", (str,), "error or follow")
        if kw["on_failsafe"] not in ON_FAILSAFE:
            raise r.error("on_failsafe", f"expected one of {', '.join(ON_FAILSAFE)}, got {kw['on_failsafe']!r}")
    if "clock" in raw:
        kw["clock"] = r.get("clock", (str,), "autopilot or wall")
        if kw["clock"] not in CLOCKS:
            raise r.error("clock", f"expected one of {', '.join(CLOCKS)}, got {kw['clock']!r}")
    kw["events"] = parse_events(r)
    if "stream_interval_us" in raw:
        kw["stream_interval_us"] = r.get("stream_interval_us", (int,), "an integer number of microseconds")
    if "reference" in raw:
        kw["reference"] = r.numbers("reference")
    if "state" in raw:
        v = r.get("state", (list,), "an array of telemetry variable names")
        kw["state"] = tuple(str(c) for c in v)
    kw["params"] = parse_params(r, sorted(param_names()))
    return StackSpec(**kw)


class StackSection:
    """The ``[stack]`` table as a scenario section (:class:`cosim.scenario.Section`); it needs a
    ``[vehicle]`` (or the ``[firmware]`` it flies) and takes the ``[estimator]``, resolving its model."""

    name = "stack"

    def parse(self, table: Mapping[str, Any], source: str, core, parsed: dict) -> StackSpec:
        vehicle = parsed.get("vehicle")
        if vehicle is None and parsed.get("firmware") is not None:
            vehicle = VehicleSpec(profile="uav", flavour=parsed["firmware"].autopilot)  # the autopilot it flies
        if vehicle is None:
            raise ScenarioError(f"{source}: stack: a stack needs a [vehicle] (or a [firmware]) to talk to")
        stack = parse_stack(table, source)
        estimator = parsed.get("estimator")
        if estimator is None:
            return stack
        names = [p.name for p in core.plants]
        main_fmu = core.plants[names.index(vehicle.plant or core.simulation.plant or names[0])].fmu
        model = estimator.model or (main_fmu if main_fmu in MODELS else "")
        if not model:
            raise ScenarioError(f"{source}: estimator.model: the stack's filter needs a model: one of "
                                f"{', '.join(MODELS)}")
        try:
            entry(model, estimator.q, estimator.r)
        except EstimatorError as e:
            raise ScenarioError(f"{source}: {e}") from None
        estimator = replace(estimator, model=model)
        parsed["estimator"] = estimator  # the scenario's [estimator] carries the model it runs
        return replace(stack, estimator=estimator)


SECTION = StackSection()
