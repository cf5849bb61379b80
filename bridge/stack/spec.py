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
    land = false                      # uav: land after the last waypoint, end once disarmed; it holds the last
    settle_speed = 0.3                # waypoint until the vehicle has settled there: within settle_distance m
    settle_distance = 0.5             # of it for settle_time s, having moved less than settle_speed m/s on
    settle_time = 1.0                 # average over them; then it lands (where asked, not where it coasts to)
    clock = "autopilot"               # real time: the timeouts, retries and heartbeats run on the autopilot's
                                      # time (time_boot_ms of what it sends), so a flight at 10x real time
                                      # decides as at 1x; "wall": on the wall clock
    on_failsafe = "error"             # the vehicle leaves offboard/GUIDED or disarms by itself: an error
                                      # (default), or "follow": stop commanding, end once it has disarmed
    events = [                        # acts on the autopilot over MAVLink at a moment: a vehicle time (s)
                                      # or one timed by the flight (cosim.verdicts.moments: "takeoff + 10")
      { time = "takeoff + 10", inject_failure = "gps", failure = "off", name = "gps_off" },  # MAV_CMD_INJECT_FAILURE
      { time = 5.0, param = "SIM_GPS_DISABLE", value = 1 },       # PARAM_SET (an integer value: INT32)
      { time = "waypoint 2", until = "waypoint 2 + 5", link = "down" },   # the link to the autopilot is cut
      { time = "waypoint 4", mode = "rtl" },                      # DO_SET_MODE: rtl, land or hold, each
    ]                                 # autopilot's own (with on_failsafe = "follow" the stack follows it)
    read_params = ["ATC_RAT_RLL_P"]   # parameters read from the autopilot once it is heard (PARAM_REQUEST_READ):
                                      # the summary's "params" (value by name) and "params_missing"
    set_params = { PSC_POSXY_P = 1.5 }   # set once the autopilot is heard (PARAM_SET, resent until its PARAM_VALUE
                                      # says the value): the stack arms only after (the summary's "params_set")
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
from cosim.verdicts.moments import Moment, check_names, named, parse_moment
from controllers.registry import CONTROLLERS, param_names, parse_params
from estimators.registry import MODELS, EstimatorSpec, entry

from bridge.vehicle.spec import VehicleSpec


FAILURE_UNITS = {e.name.removeprefix("FAILURE_UNIT_").removeprefix("SENSOR_").removeprefix("SYSTEM_").lower(): k
                 for k, e in mavlink.enums["FAILURE_UNIT"].items() if not e.name.endswith("ENUM_END")}
FAILURE_TYPES = {e.name.removeprefix("FAILURE_TYPE_").lower(): k for k, e in mavlink.enums["FAILURE_TYPE"].items()
                 if not e.name.endswith("ENUM_END")}
ON_FAILSAFE = ("error", "follow")
EVENT_KINDS = ("inject_failure", "param", "link", "mode")
COMMANDED_MODES = ("rtl", "land", "hold")  # a mode event: DO_SET_MODE to the autopilot's RTL, LAND, LOITER / HOLD


@dataclass(frozen=True)
class StackEvent:
    """At ``time`` (a moment: seconds of the vehicle's clock, or timed by the flight, cosim.verdicts.moments):
    ``kind`` inject_failure (unit, type, instance), param (name, value) or link (down until ``until``);
    ``name`` names it for other moments and the summary."""

    time: Moment
    kind: str
    name: str = ""  # the failure unit or the parameter
    value: float | int = 0  # the failure type or the parameter's value
    instance: int = 0
    until: Moment | None = None
    label: str = ""  # the event's own name ("gps_off"), if it has one

    def describe(self) -> str:
        if self.kind == "inject_failure":
            ftype = next(k for k, v in FAILURE_TYPES.items() if v == self.value)
            return f"inject_failure {self.name} {ftype}" + (f" #{self.instance}" if self.instance else "")
        if self.kind == "param":
            return f"param {self.name} = {self.value}"
        if self.kind == "mode":
            return f"mode {self.name}"
        return f"link down until {self.until.text()}"


def parse_events(r: TableReader) -> tuple[StackEvent, ...]:
    raw = r.get("events", (list,), "an array of tables", [])
    out = []
    for i, e in enumerate(raw):
        er = TableReader(r.source, e, f"stack.events[{i}]", {"time", "name", "inject_failure", "failure", "instance",
                                                             "param", "value", "link", "until", "mode"})
        if "time" not in e:
            raise er.error("time", "required: seconds of the vehicle's clock, or a moment (\"takeoff + 10\")")
        t = parse_moment(e["time"], f"{r.source}: {er.key('time')}")
        if t.anchor is None and t.offset < 0:
            raise er.error("time", f"must be a time >= 0 s, got {e['time']!r}")
        kinds = [k for k in EVENT_KINDS if k in e]
        if len(kinds) != 1:
            raise er.error("", f"expected exactly one of {', '.join(EVENT_KINDS)} (got {', '.join(kinds) or 'none'})")
        kind = kinds[0]
        allowed = {"time", "name", kind} | {"inject_failure": {"failure", "instance"}, "param": {"value"},
                                            "link": {"until"}, "mode": set()}[kind]
        extra = sorted(set(e) - allowed)
        if extra:
            raise er.error(extra[0], f"not a key of a {kind} event (its keys: {', '.join(sorted(allowed))})")
        label = er.get("name", (str,), "a name (letters, digits, _)", "")
        if label and not named(label):
            raise er.error("name", f"expected a name of letters, digits and _ that is no flight event, got {label!r}")
        if label and label in {ev.label for ev in out}:
            raise er.error("name", f"{label!r} names another event too")
        if kind == "inject_failure":
            unit = er.get("inject_failure", (str,), "a failure unit name")
            if unit not in FAILURE_UNITS:
                raise er.error("inject_failure", f"expected one of {', '.join(FAILURE_UNITS)}, got {unit!r}")
            ftype = er.get("failure", (str,), "a failure type name", "off")
            if ftype not in FAILURE_TYPES:
                raise er.error("failure", f"expected one of {', '.join(FAILURE_TYPES)}, got {ftype!r}")
            instance = er.get("instance", (int,), "an instance number (0: all)", 0)
            out.append(StackEvent(t, kind, unit, FAILURE_TYPES[ftype], instance, label=label))
        elif kind == "param":
            name = er.get("param", (str,), "a parameter name")
            if not 0 < len(name) <= 16:
                raise er.error("param", f"a MAVLink parameter name has 1 to 16 characters, got {name!r}")
            value = er.get("value", (int, float), "a number", None, required=True)
            if not math.isfinite(value):
                raise er.error("value", f"must be finite, got {value!r}")
            out.append(StackEvent(t, kind, name, value, label=label))
        elif kind == "mode":
            mode = er.get("mode", (str,), f"a mode: {', '.join(COMMANDED_MODES)}")
            if mode not in COMMANDED_MODES:
                raise er.error("mode", f"expected one of {', '.join(COMMANDED_MODES)} (each autopilot's own for it), "
                                       f"got {mode!r}")
            out.append(StackEvent(t, kind, mode, label=label))
        else:
            if er.get("link", (str,), '"down"') != "down":
                raise er.error("link", f'expected "down", got {e["link"]!r}')
            if "until" not in e:
                raise er.error("until", "required: when the link comes back (seconds, or a moment)")
            until = parse_moment(e["until"], f"{r.source}: {er.key('until')}")
            if until.anchor is None and t.anchor is None and not until.offset > t.offset:
                raise er.error("until", f"must be after time {t.offset:g} s, got {e['until']!r}")
            out.append(StackEvent(t, kind, until=until, label=label))
    names = [ev.label for ev in out if ev.label]
    check_names([(m, f"{r.source}: stack.events[{i}].{k}") for i, ev in enumerate(out)
                 for k, m in (("time", ev.time), ("until", ev.until)) if m is not None], names, None)
    for i, ev in enumerate(out):  # an event timed by itself would never fire
        if ev.time.anchor == ev.label and ev.label:
            raise ScenarioError(f"{r.source}: stack.events[{i}].time: an event cannot be timed by itself")
    return tuple(out)  # as written (the stack runs those on the clock in time order)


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
    settle_speed: float = 0.3  # m/s: landing waits until the vehicle has moved slower than this on average ...
    settle_distance: float = 0.5  # m: ... within this of the last waypoint all along ...
    settle_time: float = 1.0  # s: ... for this long (the vehicle's clock)
    on_failsafe: str = "error"  # the vehicle leaves offboard or disarms by itself: error | follow
    clock: str = "autopilot"  # real time: what the waits run on: the autopilot's time_boot_ms | the wall clock
    events: tuple[StackEvent, ...] = ()  # acts on the autopilot at a vehicle time
    read_params: tuple[str, ...] = ()  # autopilot parameters read once it is heard (the summary's "params")
    set_params: Mapping[str, float] = field(default_factory=dict)  # set (PARAM_SET, each confirmed) before arming
    params: Mapping[str, Any] = field(default_factory=dict)  # the controller's keys as given
    estimator: EstimatorSpec | None = None  # the scenario's [estimator], its model resolved

    def mission(self) -> tuple[tuple[tuple[float, ...], ...], float]:
        """The mission's waypoints (base.waypoints: north, east[, altitude[, yaw]]) and their acceptance radius
        (the controller's default where the table gives none): what ``waypoint N`` moments count
        (cosim.verdicts.moments)."""
        wps = tuple(tuple(float(c) for c in p) for p in self.params.get("waypoints") or ())
        entry_params = CONTROLLERS[self.controller].params if self.controller in CONTROLLERS else {}
        default = entry_params["acceptance_radius"].default if "acceptance_radius" in entry_params else 1.0
        return wps, float(self.params.get("acceptance_radius", default))

    def planned_path(self) -> tuple[tuple[float, float], ...] | None:
        """The horizontal path a waypoint mission plans (north, east): from home (0, 0) through its
        waypoints; None for a controller without waypoints."""
        wps = self.params.get("waypoints")
        if not wps:
            return None
        return ((0.0, 0.0),) + tuple((float(p[0]), float(p[1])) for p in wps)


CLOCKS = ("autopilot", "wall")
STACK_KEYS = ("controller", "altitude", "state", "reference", "prestream", "command_retry", "stream_interval_us",
              "ready_timeout", "arm_retry", "takeoff_timeout", "progress_timeout", "land", "settle_speed",
              "settle_distance", "settle_time", "on_failsafe", "events",
              "clock", "read_params", "set_params")


def parse_stack(raw: dict, source: str) -> StackSpec:
    r = TableReader(source, raw, "stack", set(STACK_KEYS) | param_names())
    kw: dict[str, Any] = {}
    if "controller" in raw:
        kw["controller"] = r.get("controller", (str,), "a controller name")
        if kw["controller"] not in CONTROLLERS:
            raise r.error("controller", f"expected one of {', '.join(CONTROLLERS)}, got {kw['controller']!r}")
    for k in ("altitude", "prestream", "command_retry", "ready_timeout", "arm_retry", "takeoff_timeout",
              "progress_timeout", "settle_speed", "settle_distance", "settle_time"):
        if k in raw:
            kw[k] = float(r.get(k, (int, float), "a number"))
    if "settle_time" in kw and not kw["settle_time"] >= 0:
        raise r.error("settle_time", f"must be >= 0 s, got {kw['settle_time']}")
    for k in ("command_retry", "ready_timeout", "arm_retry", "takeoff_timeout", "progress_timeout", "settle_speed",
              "settle_distance"):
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
    if "read_params" in raw:
        names = r.get("read_params", (list,), "an array of parameter names")
        bad = [n for n in names if not (isinstance(n, str) and 0 < len(n) <= 16 and n.replace("_", "").isalnum())]
        if bad:
            raise r.error("read_params", f"expected parameter names (letters, digits, _; at most 16), got {bad[0]!r}")
        kw["read_params"] = tuple(names)
    if "set_params" in raw:
        sets = r.get("set_params", (dict,), "a table NAME = number")
        for name, v in sets.items():
            if not (0 < len(name) <= 16 and name.replace("_", "").isalnum()):
                raise r.error(f"set_params.{name}", "expected a parameter name (letters, digits, _; at most 16)")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise r.error(f"set_params.{name}", f"expected a finite number, got {v!r}")
        kw["set_params"] = {k: float(v) for k, v in sets.items()}
    if "stream_interval_us" in raw:
        kw["stream_interval_us"] = r.get("stream_interval_us", (int,), "an integer number of microseconds")
    if "reference" in raw:
        kw["reference"] = r.numbers("reference")
    if "state" in raw:
        v = r.get("state", (list,), "an array of telemetry variable names")
        kw["state"] = tuple(str(c) for c in v)
    kw["params"] = parse_params(r, sorted(param_names()))
    stack = StackSpec(**kw)
    wps, _ = stack.mission()
    check_names([(m, f"{source}: stack.events[{i}].{k}") for i, ev in enumerate(stack.events)
                 for k, m in (("time", ev.time), ("until", ev.until)) if m is not None],
                [ev.label for ev in stack.events if ev.label], len(wps) if wps else None)
    return stack


class StackSection:
    """The ``[stack]`` table as a scenario section (:class:`cosim.scenario.Section`); it needs a
    ``[vehicle]`` (or the ``[firmware]`` it flies) and takes the ``[estimator]``, resolving its model."""

    name = "stack"

    def moments(self, stack: StackSpec) -> tuple[list[str], int | None]:
        """What moments of this scenario may name (cosim.scenario checks them): the events' names, and how
        many waypoints the mission has (None: a controller without waypoints)."""
        wps, _ = stack.mission()
        return [ev.label for ev in stack.events if ev.label], len(wps) if wps else None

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
