"""fmulink's vehicle's failures and failsafes: MAV_CMD_INJECT_FAILURE, a battery, and the actions
firmware takes when GPS, battery or the ground link fail (options of the ``[vehicle]`` table).

Failure injection answers MAV_CMD_INJECT_FAILURE as PX4 does (MAVSDK's Failure plugin sends it):
refused (DENIED, with a STATUSTEXT) unless enabled, by ``failure_injection = true`` or by the
vehicle parameter ``SYS_FAILURE_EN`` = 1 (PX4's name); ``param1`` the FAILURE_UNIT, ``param2`` the
FAILURE_TYPE (OK clears, OFF fails), ``param3`` the instance (ignored: one of each). The units this
vehicle models:

- SENSOR_GPS: no fix (GPS_RAW_INT fix_type 0, no satellites); failsafe ``gps_loss_action``.
- SYSTEM_BATTERY: the battery reads empty (OFF) or low (WRONG); failsafe ``low_battery_action``.
- SYSTEM_MOTOR: a motor stops: the vehicle cannot hold its altitude and falls (it reports the fall
  as it goes, in LOCAL_POSITION_NED, and disarms on the ground).
- SYSTEM_MAVLINK_SIGNAL: the vehicle stops hearing the ground (every frame from it but the lockstep
  clock is dropped); failsafe ``link_loss_action``.

Anything else is UNSUPPORTED. Battery (``battery_s``, seconds of armed flight a full charge lasts;
absent: no battery model, as before): the charge falls linearly while armed; SYS_STATUS and
BATTERY_STATUS report it (4S, 16.8 V full to 13.2 V empty); below ``low_battery`` % the failsafe.
Link loss in lockstep (``link_loss_action`` given): ``failsafe_timeout`` s of vehicle time in
offboard/GUIDED without a setpoint that moves anything (the stack's lockstep keep-alives only).
Actions: ``hold`` (stop where it is), ``land``, ``rtl`` (fly home at the current altitude, then land),
``none`` (a warning only). Each failsafe says so once, in a STATUSTEXT (severity CRITICAL, as firmware).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from bridge.link.channel import MAV
UNITS = {MAV.FAILURE_UNIT_SENSOR_GPS: "gps", MAV.FAILURE_UNIT_SYSTEM_BATTERY: "battery",
         MAV.FAILURE_UNIT_SYSTEM_MOTOR: "motor", MAV.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL: "mavlink_signal"}
FULL_V, EMPTY_V, CELLS = 16.8, 13.2, 4


@dataclass
class Failsafes:
    """The vehicle's failures (injected) and failsafe triggers, on vehicle time."""

    enabled: bool = False  # failure injection allowed (SYS_FAILURE_EN)
    battery_s: float | None = None
    low_battery: float = 20.0  # %
    actions: dict = field(default_factory=dict)  # trigger -> action: gps, battery, link
    failed: dict = field(default_factory=dict)  # unit name -> failure type (FAILURE_TYPE_*)
    used_s: float = 0.0
    fired: set = field(default_factory=set)  # triggers whose failsafe has fired
    quiet_s: float = 0.0  # lockstep: vehicle time in offboard without a moving setpoint
    link_timeout: float = 0.5  # s (the vehicle's failsafe_timeout)

    @classmethod
    def of(cls, spec) -> "Failsafes":
        return cls(enabled=spec.failure_injection, battery_s=spec.battery_s, low_battery=spec.low_battery,
                   link_timeout=spec.failsafe_timeout,
                   actions={"gps": spec.gps_loss_action, "battery": spec.low_battery_action,
                            "link": spec.link_loss_action})

    # -- injection ------------------------------------------------------------------------------
    def inject(self, unit: int, kind: int) -> tuple[int, str | None]:
        """(MAV_RESULT, STATUSTEXT or None) for MAV_CMD_INJECT_FAILURE(unit, kind)."""
        if not self.enabled:
            return MAV.MAV_RESULT_DENIED, "Failure injection disabled: set SYS_FAILURE_EN to 1"
        name = UNITS.get(unit)
        if name is None or kind not in (MAV.FAILURE_TYPE_OK, MAV.FAILURE_TYPE_OFF) and not (
                name == "battery" and kind == MAV.FAILURE_TYPE_WRONG):
            return MAV.MAV_RESULT_UNSUPPORTED, None
        if kind == MAV.FAILURE_TYPE_OK:
            self.failed.pop(name, None)
            self.fired.discard({"gps": "gps", "battery": "battery", "mavlink_signal": "link"}.get(name, name))
            return MAV.MAV_RESULT_ACCEPTED, f"Failure injection: {name} ok"
        self.failed[name] = kind
        return MAV.MAV_RESULT_ACCEPTED, f"Failure injection: {name} {'off' if kind == MAV.FAILURE_TYPE_OFF else 'wrong'}"

    @property
    def gps_ok(self) -> bool:
        return "gps" not in self.failed

    @property
    def motor_failed(self) -> bool:
        return "motor" in self.failed

    @property
    def deaf(self) -> bool:
        """The vehicle hears nothing from the ground (SYSTEM_MAVLINK_SIGNAL off)."""
        return "mavlink_signal" in self.failed

    # -- battery ---------------------------------------------------------------------------------
    def remaining(self) -> float | None:
        """Charge left, % (None: no battery model)."""
        kind = self.failed.get("battery")
        if kind == MAV.FAILURE_TYPE_OFF:
            return 0.0
        if kind == MAV.FAILURE_TYPE_WRONG:
            return min(self.low_battery / 2, self._charge())
        return self._charge() if self.battery_s is not None else None

    def _charge(self) -> float:
        if self.battery_s is None:
            return 100.0
        return max(0.0, 100.0 * (1.0 - self.used_s / self.battery_s))

    def voltage(self) -> float | None:
        r = self.remaining()
        return None if r is None else EMPTY_V + (FULL_V - EMPTY_V) * r / 100.0

    # -- what fires --------------------------------------------------------------------------------
    def tick(self, dt: float, armed: bool, offboard: bool, moving_setpoint: bool, lockstep: bool,
             stale: bool = False) -> list[tuple[str, str]]:
        """Advance ``dt`` s of vehicle time; the failsafes that fire now: (action, STATUSTEXT). ``stale``:
        real time, no command for failsafe_timeout s."""
        if armed:
            self.used_s += dt
        if not self.failed and self.battery_s is None and self.actions.get("link") is None:
            return []  # nothing injected, no battery model, no link failsafe: nothing can fire
        out = []
        if armed and not self.gps_ok and "gps" not in self.fired:
            out.append(self._fire("gps", "Failsafe: GPS lost"))
        r = self.remaining()
        if armed and r is not None and r < self.low_battery and "battery" not in self.fired:
            out.append(self._fire("battery", f"Failsafe: battery low ({r:.0f} %)"))
        if lockstep and self.actions.get("link") is not None:
            self.quiet_s = self.quiet_s + dt if (offboard and not moving_setpoint) else 0.0
        lost = self.deaf or (self.quiet_s > self.link_timeout if lockstep else stale)
        if armed and offboard and lost and \
                "link" not in self.fired and self.actions.get("link") is not None:
            out.append(self._fire("link", "Failsafe: GCS link lost"))
        return [o for o in out if o is not None]


    def _fire(self, trigger: str, text: str):
        self.fired.add(trigger)
        action = self.actions.get(trigger) or "none"
        verb = {"none": "warning only", "hold": "holding", "land": "landing", "rtl": "returning home"}[action]
        return action, f"{text}, {verb}"

    def link_back(self) -> None:
        """A setpoint arrived again: a later silence is a new link failsafe."""
        self.fired.discard("link")
        self.quiet_s = 0.0
