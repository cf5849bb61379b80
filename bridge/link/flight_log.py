"""A MAVLink log (``mavlink.tlog``) as the recording that expectations read (:class:`cosim.verdicts.expect.Source`).

What the vehicle sent, on the vehicle's own clock: a tlog stamps frames with the wall clock, which in
lockstep or at a speed-up is not the simulation's, so each message is timed by its own
``time_boot_ms`` / ``time_usec`` field, and a message without one (HEARTBEAT, STATUSTEXT,
COMMAND_ACK) by the latest such field the vehicle sent before it. Frames of the ground side (the
stack's system id 255 and any GCS heartbeat) are left out.

Columns are ``MESSAGE.field`` (``LOCAL_POSITION_NED.z``, ``ATTITUDE.roll``), any message and numeric
field of pymavlink's ``ardupilotmega`` dialect. Events: ``mode`` (the name pymavlink gives the
HEARTBEAT's custom_mode for that autopilot: GUIDED, LOITER, OFFBOARD, LAND, RTL, ...), ``armed``
(MAV_MODE_FLAG_SAFETY_ARMED, at each change), ``statustext`` (the text) and ``command_ack``
((command name, result name, command number), names without their MAV_CMD_ / MAV_RESULT_ prefix).
A fleet's log holds every vehicle: each system id keeps its own clock, mode and armed state, and
``events(kind, system)`` gives one vehicle's (``system`` None: every vehicle's, in log order).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from base.errors import RecordingError

MAV = mavlink
BOOT_USEC_BELOW = 10 ** 12  # a time_usec past ~11 days since boot is a UNIX or GPS time, not the vehicle's clock
GROUND_SYSTEM = 255  # the stack's and ground stations' system id
_CLASSES = {cls.msgname: cls for cls in mavlink.mavlink_map.values()}
_NUMERIC = set("fdbBhHiIqQ")
_COMMANDS = {e.name.removeprefix("MAV_CMD_"): k for k, e in mavlink.enums["MAV_CMD"].items()}
_RESULTS = {e.name.removeprefix("MAV_RESULT_") for e in mavlink.enums["MAV_RESULT"].values()}
POSITION = ("LOCAL_POSITION_NED.x", "LOCAL_POSITION_NED.y", "LOCAL_POSITION_NED.z")
VELOCITY = ("LOCAL_POSITION_NED.vx", "LOCAL_POSITION_NED.vy")
MODES = sorted({n for m in (mavutil.mode_mapping_acm, mavutil.mode_mapping_apm, mavutil.mode_mapping_rover)
                for n in m.values()} | {"OFFBOARD", "POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "ACRO", "MISSION",
                                        "LOITER", "RTL", "LAND", "TAKEOFF", "READY", "HOLD", "RATTITUDE"})


def field_problem(name: str) -> str | None:
    """Why ``MESSAGE.field`` is not a numeric column of the dialect, or None."""
    msg, dot, fld = name.partition(".")
    cls = _CLASSES.get(msg)
    if not dot or cls is None:
        return None if not dot else f"no MAVLink message {msg!r}"
    if fld not in cls.fieldnames:
        return f"{msg} has no field {fld!r} (fields: {', '.join(cls.fieldnames)})"
    i = cls.fieldnames.index(fld)
    if cls.fieldtypes[i] == "char":
        return f"{msg}.{fld} is text, not a number"
    length = cls.array_lengths[cls.ordered_fieldnames.index(fld)]  # (in wire order)
    if length:
        return f"{msg}.{fld} is an array of {length}, not one number"
    return None


class FlightLog:
    """``path``'s messages (read once, on first need) as columns and events; ``path`` the planned path
    (north, east points) that ``path_error`` measures against."""

    event_kinds = ("mode", "armed", "statustext", "command_ack")
    position, velocity = POSITION, VELOCITY

    def __init__(self, path: str | Path, planned=None, fleet: bool = False, mission: tuple = ((), 1.0),
                 named: dict[str, float] | None = None, refused: dict[str, str] | None = None, name: str = "stack",
                 stamp: str = "previous", since: float = 0.0):
        self.name = name  # what an expectation's ``source`` calls it: stack (mavlink.tlog), observer
        self.stamp = stamp  # a message without a time of its own: the vehicle time heard before it (previous) or
        # after it (next: a sparse clock, the observer's SYSTEM_TIME, would time it early by up to its interval)
        self.since = since  # the vehicle's clock at the run's start (a kept autopilot's): times count from it
        self.path_file = Path(path)
        self.path = planned
        self.fleet = fleet  # a fleet's log: events per vehicle (system = N), no MESSAGE.field columns (mixed)
        self.mission = mission  # the mission's waypoints and acceptance radius (moments' waypoint N)
        self.named = named or {}  # the run's named events, when they fired (vehicle s): moments name them
        self.refused = refused or {}  # those the autopilot did not take, and why
        if fleet:
            self.position = self.velocity = None
        self._series: dict[str, tuple[list[float], list]] | None = None
        self._events: dict[str, list[tuple[float, Any]]] | None = None

    # -- cosim.verdicts.expect.Source ------------------------------------------------------------------------
    def group(self, name: str) -> str | None:
        msg, dot, fld = name.partition(".")
        if self.fleet or not dot or msg not in _CLASSES or field_problem(name):
            return None
        return msg

    def unit(self, name: str) -> str | None:
        """A ``MESSAGE.field``'s unit, as the MAVLink dialect declares it (m, m/s, rad, ...)."""
        msg, _, fld = name.partition(".")
        cls = _CLASSES.get(msg)
        return (getattr(cls, "fieldunits_by_name", None) or {}).get(fld) if cls is not None else None

    def missing(self, name: str) -> str | None:
        """Why ``name`` is no column of this log (a MESSAGE.field the dialect lacks), or None."""
        if "." not in name or name.partition(".")[0] not in _CLASSES:
            return None
        if self.fleet:
            return (f"{name}: a fleet's MAVLink log holds every vehicle's messages, so its columns are no one "
                    "vehicle's; use results.csv's per-vehicle columns (v1.px, ...) or an event with system = N")
        return field_problem(name)

    def read(self, group: str, names: Sequence[str]):
        self._load()
        times, msgs = self._series.get(group, ([], []))
        t = np.asarray(times, dtype=float)
        return t, {n: np.array([getattr(m, n.partition(".")[2]) for m in msgs], dtype=float).reshape(t.shape)
                   for n in names}

    def events(self, kind: str, system: int | None = None):
        self._load()
        ev = self._events.get(kind)
        if ev is None:
            return None
        return [(t, v) for t, v, sysid in ev if system is None or sysid == system]

    def systems(self) -> list[int]:
        """The vehicles' system ids in the log."""
        self._load()
        return sorted(self._systems)

    def problem(self, kind: str, value) -> str | None:
        if kind == "command_ack":
            cmd, result = value
            if isinstance(cmd, str) and cmd not in _COMMANDS:
                return f"no MAV_CMD {cmd!r}"
            if result not in _RESULTS:
                return f"no MAV_RESULT {result!r} (results: {', '.join(sorted(_RESULTS))})"
        if kind == "mode" and value.upper() not in MODES:
            return f"{value!r} is no mode name of ArduPilot or PX4 (e.g. {', '.join(MODES[:12])}, ...)"
        return None

    # -- reading ---------------------------------------------------------------------------------------
    def _load(self) -> None:
        if self._series is not None:
            return
        series: dict[str, tuple[list[float], list]] = {}
        events: dict[str, list] = {k: [] for k in self.event_kinds}
        if not self.path_file.is_file():
            raise RecordingError(f"{self.path_file}: no MAVLink log to check the expectations on")
        try:
            log = mavutil.mavlink_connection(str(self.path_file), dialect="ardupilotmega")
        except OSError as e:
            raise RecordingError(f"{self.path_file}: cannot read: {e.strerror}") from None
        now: dict[int, float] = {}  # per system id: its clock, mode, armed state
        mode: dict[int, str] = {}
        armed: dict[int, bool] = {}
        waiting: dict[int, list] = {}  # stamp "next": a system's messages not timed yet
        try:
            for t, m, kind, sysid in self._timed(log, now, waiting):
                s = series.setdefault(kind, ([], []))
                s[0].append(t)
                s[1].append(m)
                if kind == "HEARTBEAT":
                    if m.type == MAV.MAV_TYPE_GCS or m.autopilot == MAV.MAV_AUTOPILOT_INVALID:
                        continue
                    name = mavutil.mode_string_v10(m)
                    if name != mode.get(sysid):
                        events["mode"].append((t, name, sysid))
                        mode[sysid] = name
                    a = bool(m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
                    if a != armed.get(sysid):
                        events["armed"].append((t, a, sysid))
                        armed[sysid] = a
                elif kind == "STATUSTEXT":
                    events["statustext"].append((t, m.text, sysid))
                elif kind == "COMMAND_ACK":
                    e = mavlink.enums["MAV_CMD"].get(m.command)
                    r = mavlink.enums["MAV_RESULT"].get(m.result)
                    events["command_ack"].append((t, (e.name.removeprefix("MAV_CMD_") if e else str(m.command),
                                                      r.name.removeprefix("MAV_RESULT_") if r else str(m.result),
                                                      m.command), sysid))
        finally:
            log.close()
        self._series, self._events, self._systems = series, events, set(mode) | set(armed) | set(now)

    def _timed(self, log, now: dict, waiting: dict):
        """(vehicle time, message, kind, system) in log order, each timed by its own field, or by the system's
        time heard before it (stamp previous) or after it (stamp next); the ground's frames left out."""
        while (m := log.recv_match()) is not None:
            kind = m.get_type()
            sysid = m.get_srcSystem()
            if kind == "BAD_DATA" or sysid == GROUND_SYSTEM:
                continue
            timed = True
            if hasattr(m, "time_boot_ms"):
                now[sysid] = m.time_boot_ms / 1e3 - self.since
            elif 0 < getattr(m, "time_usec", 0) < BOOT_USEC_BELOW:
                now[sysid] = m.time_usec / 1e6 - self.since
            else:
                timed = False
            if self.stamp == "next" and not timed:
                waiting.setdefault(sysid, []).append((m, kind))
                continue
            t = now.get(sysid, 0.0)
            for w, wkind in waiting.pop(sysid, ()):
                yield t, w, wkind, sysid
            yield t, m, kind, sysid
        for sysid, left in waiting.items():  # after the last clock: its time
            for w, wkind in left:
                yield now.get(sysid, 0.0), w, wkind, sysid


class FirmwareLines:
    """The firmware's own output (``firmware.lines``: each line after the vehicle time the flight's observer read
    it at, bridge.firmware.observer) as a source of ``statustext`` events: ``source = "firmware"``."""

    name = "firmware"
    event_kinds = ("statustext",)
    position = velocity = None

    def __init__(self, path: str | Path, since: float = 0.0):
        self.path_file = Path(path)
        self.since = since  # as FlightLog's
        self._lines: list[tuple[float, str]] | None = None

    def group(self, name: str) -> str | None:
        return None

    def unit(self, name: str) -> str | None:
        return None

    def read(self, group: str, names: Sequence[str]):
        raise RecordingError(f"{self.path_file}: the firmware's lines have no columns")

    def events(self, kind: str, system: int | None = None):
        if kind != "statustext":
            return None
        if self._lines is None:
            try:
                text = self.path_file.read_text(errors="replace")
            except OSError as e:
                raise RecordingError(f"{self.path_file}: cannot read the firmware's lines: {e.strerror}") from None
            self._lines = []
            for line in text.splitlines():
                t, tab, rest = line.partition("\t")
                try:
                    self._lines.append((float(t) - self.since, rest))
                except ValueError:
                    continue
        return list(self._lines)

    def problem(self, kind: str, value) -> str | None:
        return None


def log_of(scenario, folder: Path, events: list[dict] | None = None, file: str = "mavlink.tlog",
           name: str = "stack", since: float = 0.0) -> FlightLog:
    """The run folder's MAVLink log ``file`` (the stack's ``mavlink.tlog``; the observer's, ``name`` observer) as a
    recording, with the ``[stack]``'s planned path and mission, and the times its named events fired
    (``events``: the stack's event log; default: the folder's summary.json ``"events"``); a fleet's log (every
    vehicle in it) offers events per vehicle and no columns."""
    if scenario.section("fleet") is not None:
        return FlightLog(Path(folder) / file, None, fleet=True, name=name)
    stack = scenario.section("stack")
    if events is None:
        try:
            events = json.loads((Path(folder) / "summary.json").read_text()).get("events") or []
        except (OSError, ValueError, AttributeError):
            events = []
    events = [e for e in events if isinstance(e, dict) and e.get("name") and "time_s" in e]
    named = {e["name"]: e["time_s"] for e in events}
    refused = {e["name"]: refusal(e) for e in events if refusal(e)}
    return FlightLog(Path(folder) / file, stack.planned_path() if stack is not None else None,
                     mission=stack.mission() if stack is not None else ((), 1.0), named=named, refused=refused,
                     name=name, since=since)


OBSERVER_TLOG, FIRMWARE_LINES = "observer.tlog", "firmware.lines"  # bridge.firmware.observer writes them


def firmware_sources(scenario, folder: Path, events: list[dict] | None = None, since: float | None = None) -> list:
    """A firmware flight's sources beside results.csv: the stack's log, then (one vehicle) the observer's log
    and the firmware's stamped lines; their times count from ``since``, the autopilot's clock at the flight's
    start (default: the folder's summary.json ``firmware.since_s``, 0 for a firmware booted for the flight)."""
    if since is None:
        try:
            since = float((json.loads((Path(folder) / "summary.json").read_text()).get("firmware") or {})
                          .get("since_s", 0.0))
        except (OSError, ValueError, AttributeError, TypeError):
            since = 0.0
    out: list = [log_of(scenario, folder, events, since=since)]
    if scenario.section("fleet") is None:
        observer = log_of(scenario, folder, events, OBSERVER_TLOG, "observer", since=since)
        observer.stamp = "next"  # its clock is a SYSTEM_TIME stream (bridge.firmware.observer)
        out += [observer, FirmwareLines(Path(folder) / FIRMWARE_LINES, since)]
    return out


def refusal(event: dict) -> str | None:
    """Why the autopilot did not take a fired ``[stack]`` event (its log entry), or None if it did: a command
    not ACCEPTED, a parameter it never confirmed (no PARAM_VALUE: it has no parameter of that name)."""
    result = event.get("result")
    kind = event.get("event", "").split(" ", 1)[0]
    if kind == "link" or result == "cut":
        return None
    if result is None:
        return ("no PARAM_VALUE came back: the autopilot has no such parameter" if kind == "param"
                else "no COMMAND_ACK came back")
    if result == "ACCEPTED" or result.startswith("PARAM_VALUE"):
        return None
    return f"the autopilot answered {result}"


def run_sources(scenario, folder: Path) -> list[FlightLog]:
    """What a finished run folder recorded beside results.csv for expectations: its MAVLink log, if it
    has one."""
    if scenario.section("firmware") is not None:
        return [s for s in firmware_sources(scenario, folder) if s.path_file.is_file()]
    log = log_of(scenario, folder)
    return [log] if log.path_file.is_file() else []
