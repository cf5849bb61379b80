"""The ``[vehicle]`` table: how a plant is served as a MAVLink vehicle (see :mod:`bridge.vehicle.endpoint`).

    [vehicle]
    plant = "uav"                          # default: the scenario's main plant
    profile = "auto"                       # auto | uav | generic (bridge.vehicle.mapping)
    flavour = "px4"                        # px4 | ardupilot: HEARTBEAT autopilot, mode encoding
    system = 1                             # MAVLink system and component id
    component = 1
    home = [47.397742, 8.545594, 488.0]    # lat, lon deg, alt m: GLOBAL_POSITION_INT's origin
    variables = { x = "px" }               # uav: role -> variable renames
    telemetry = ["q1_meas", "q2_meas"]     # generic: outputs sent (default: every Real output)
    telemetry_message = "debug_float_array"   # or named_value_float
    commands = ["tau1", "tau2"]            # generic: inputs set (default: every Real input, at most 16)
    command_message = "hil_actuator_controls" # or set_actuator_control_target
    rate_hz = 50.0                         # real time: telemetry rate
    speed = 1.0                            # real time: simulated seconds per wall-clock second (PX4 SITL's
                                           # PX4_SIM_SPEED_FACTOR): its clock, streams and timeouts all run X times fast
    failsafe_timeout = 0.5                 # real time: s without a command before holding
    resend_timeout = 0.2                   # lockstep: s before a step's telemetry is sent again
    peer_timeout = 10.0                    # s of silence before the run stops with an error (lockstep: the vehicle's
                                           # for its stack; both modes: the stack's for its vehicle, once heard)
    takeoff_altitude = 2.0                 # uav: m, when NAV_TAKEOFF gives none
    kp_pos = 0.8                           # uav position loop: m/s per m
    kp_yaw = 2.0                           # uav heading loop: rad/s per rad
    ready_after = 0.0                      # s from boot while arming is refused, as firmware does initialising
    takeoff_cancel = false                 # ardupilot: a setpoint on the ground cancels a NAV_TAKEOFF ...
    disarm_delay = 10.0                    # ... and the vehicle disarms this long after
    failure_injection = false              # MAV_CMD_INJECT_FAILURE accepted (or PARAM_SET SYS_FAILURE_EN 1)
    battery_s = 600.0                      # a battery of 600 s of armed flight (default: none modelled)
    low_battery = 20.0                     # % below which the low-battery failsafe fires ...
    low_battery_action = "rtl"             # ... none | hold | land | rtl
    gps_loss_action = "land"               # a GPS failure's failsafe
    link_loss_action = "land"              # lockstep too: no moving setpoint for failsafe_timeout s (default:
                                           # real time only, holding until commands return)
(bridge.vehicle.failsafe has the failures and the failsafes.)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

from base.tables import TableReader

from bridge.vehicle.mapping import UAV_VARIABLES, resolve_profile

TELEMETRY_MESSAGES = ("debug_float_array", "named_value_float")
FAILSAFE_ACTIONS = ("none", "hold", "land", "rtl")  # what a failsafe does (bridge.vehicle.failsafe)
COMMAND_MESSAGES = ("hil_actuator_controls", "set_actuator_control_target")


@dataclass(frozen=True)
class VehicleSpec:
    """The ``[vehicle]`` table of a scenario."""

    plant: str | None = None  # default: the scenario's main plant
    profile: str = "auto"  # auto | uav | generic
    flavour: str = "px4"  # px4 | ardupilot
    system: int = 1
    component: int = 1
    home: tuple[float, float, float] = (47.397742, 8.545594, 488.0)  # lat, lon deg; alt m (PX4 SITL's)
    variables: dict[str, str] = field(default_factory=dict)  # uav: role -> variable renames
    telemetry: tuple[str, ...] | None = None  # generic: outputs sent (default: every Real output)
    telemetry_message: str = "debug_float_array"
    commands: tuple[str, ...] | None = None  # generic: inputs set from commands (default: every Real input)
    command_message: str = "hil_actuator_controls"
    rate_hz: float = 50.0  # real time: telemetry rate
    speed: float = 1.0  # real time: simulated seconds per wall-clock second
    failsafe_timeout: float = 0.5  # real time: s without a command before holding
    resend_timeout: float = 0.2  # lockstep: s before a step's telemetry is sent again
    peer_timeout: float = 10.0  # s of silence before an error: the lockstep vehicle's, the stack's (once heard)
    takeoff_altitude: float = 2.0
    kp_pos: float = 0.8  # uav position loop: m/s per m
    kp_yaw: float = 2.0  # uav heading loop: rad/s per rad
    # what real firmware does, as options (tests of a stack's waits and checks without firmware):
    ready_after: float = 0.0  # s from boot during which arming is refused (initialising), as the firmware says it
    takeoff_cancel: bool = False  # ardupilot: a setpoint while still on the ground cancels NAV_TAKEOFF
    disarm_delay: float = 10.0  # s on the ground, armed and idle after a cancelled takeoff, before auto-disarm
    # failures and failsafes (bridge.vehicle.failsafe)
    failure_injection: bool = False  # MAV_CMD_INJECT_FAILURE accepted without PARAM_SET SYS_FAILURE_EN = 1
    battery_s: float | None = None  # s of armed flight on a full battery (None: no battery model)
    low_battery: float = 20.0  # %
    low_battery_action: str = "rtl"
    gps_loss_action: str = "land"
    link_loss_action: str | None = None  # None: real time holds while commands are missing (and lockstep has none)

    def requirements(self, scenario, plants):
        """The plant variables the mapping names, for :func:`cosim.run.check`."""
        vplant = self.plant or scenario.main_plant.name
        if resolve_profile(self, plants[vplant]) == "uav":
            for role, var in UAV_VARIABLES.items():
                yield (vplant, self.variables.get(role, var), "input" if role in ("v_cmd", "wz_cmd") else "output",
                       f"vehicle (uav profile: {role})")
        else:
            for var in self.commands or ():
                yield vplant, var, "input", "vehicle.commands"
            for var in self.telemetry or ():
                yield vplant, var, "output", "vehicle.telemetry"


def parse_vehicle(raw: dict, source: str) -> VehicleSpec:
    keys = set(VehicleSpec.__dataclass_fields__)
    r = TableReader(source, raw, "vehicle", keys)
    kw = {}
    for k, types, what in (("plant", (str,), "a plant name"), ("profile", (str,), "auto, uav or generic"),
                           ("flavour", (str,), "px4 or ardupilot"), ("system", (int,), "an integer 1..255"),
                           ("component", (int,), "an integer 1..255"),
                           ("telemetry_message", (str,), "debug_float_array or named_value_float"),
                           ("command_message", (str,), "hil_actuator_controls or set_actuator_control_target"),
                           ("rate_hz", (int, float), "a rate in Hz"), ("failsafe_timeout", (int, float), "seconds"),
                           ("speed", (int, float), "a speed-up factor"),
                           ("resend_timeout", (int, float), "seconds"), ("peer_timeout", (int, float), "seconds"),
                           ("takeoff_altitude", (int, float), "metres"), ("kp_pos", (int, float), "a gain"),
                           ("kp_yaw", (int, float), "a gain"), ("ready_after", (int, float), "seconds"),
                           ("takeoff_cancel", (bool,), "true or false"), ("disarm_delay", (int, float), "seconds"),
                           ("failure_injection", (bool,), "true or false"), ("battery_s", (int, float), "seconds"),
                           ("low_battery", (int, float), "a percentage"),
                           ("low_battery_action", (str,), "none, hold, land or rtl"),
                           ("gps_loss_action", (str,), "none, hold, land or rtl"),
                           ("link_loss_action", (str,), "none, hold, land or rtl")):
        if k in raw:
            kw[k] = r.get(k, types, what)
    for k, allowed in (("profile", ("auto", "uav", "generic")), ("flavour", ("px4", "ardupilot")),
                       ("low_battery_action", FAILSAFE_ACTIONS), ("gps_loss_action", FAILSAFE_ACTIONS),
                       ("link_loss_action", FAILSAFE_ACTIONS),
                       ("telemetry_message", TELEMETRY_MESSAGES), ("command_message", COMMAND_MESSAGES)):
        if k in kw and kw[k] not in allowed:
            raise r.error(k, f"expected one of {', '.join(allowed)}, got {kw[k]!r}")
    for k in ("system", "component"):
        if k in kw and not 1 <= kw[k] <= 255:
            raise r.error(k, f"expected 1..255, got {kw[k]}")
    if "low_battery" in kw and not 0 <= kw["low_battery"] <= 100:
        raise r.error("low_battery", f"expected a percentage 0..100, got {kw['low_battery']}")
    for k in ("rate_hz", "speed", "failsafe_timeout", "resend_timeout", "peer_timeout", "disarm_delay", "battery_s"):
        if k in kw and not kw[k] > 0:
            raise r.error(k, f"must be positive, got {kw[k]}")
    if "ready_after" in kw and not kw["ready_after"] >= 0:
        raise r.error("ready_after", f"must be >= 0, got {kw['ready_after']}")
    if "home" in raw:
        home = r.get("home", (list,), "[lat, lon, alt]")
        if len(home) != 3 or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in home):
            raise r.error("home", f"expected [lat_deg, lon_deg, alt_m], got {home!r}")
        kw["home"] = tuple(float(x) for x in home)
    if "variables" in raw:
        v = r.get("variables", (dict,), "a table role = variable")
        unknown = sorted(set(v) - set(UAV_VARIABLES))
        if unknown:
            raise r.error(f"variables.{unknown[0]}", f"unknown role (roles: {', '.join(UAV_VARIABLES)})")
        kw["variables"] = dict(v)
    for k in ("telemetry", "commands"):
        if k in raw:
            v = r.get(k, (list,), "an array of variable names")
            if not all(isinstance(x, str) for x in v):
                raise r.error(k, "expected an array of variable names")
            kw[k] = tuple(v)
    if "commands" in kw and len(kw["commands"]) > 16:
        raise r.error("commands", f"at most 16 inputs fit one command message, got {len(kw['commands'])}")
    return VehicleSpec(**kw)


class VehicleSection:
    """The ``[vehicle]`` table as a scenario section (:class:`cosim.scenario.Section`)."""

    name = "vehicle"

    def parse(self, table: Mapping[str, Any], source: str, core, parsed) -> VehicleSpec:
        vehicle = parse_vehicle(table, source)
        if vehicle.plant is not None:
            core.plant_named(vehicle.plant, "vehicle.plant")
        return vehicle


SECTION = VehicleSection()
