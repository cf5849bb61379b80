"""Times by the flight: a fault or an expectation's window timed from what the flight does, not from the
clock's start (an autopilot's boot and EKF alignment take a time that varies with the build and the seed).

A moment is a number (seconds of the vehicle's clock, as before) or ``"EVENT"`` / ``"EVENT + OFFSET"`` /
``"EVENT - OFFSET"`` with the offset in seconds. The flight events:

    armed                 first armed
    takeoff               first off the ground (altitude above 0.5 m)
    altitude 3            first at 3 m or higher
    waypoint 2            the mission's second waypoint reached (within its acceptance radius, in altitude too where it
                          gives one: base.waypoints; in order)
    mode LAND             the mode first entered, by the autopilot's own name (as expectations name modes)
    landed                first on the ground again after takeoff (altitude below 0.2 m)
    disarmed              first disarmed after arming
    NAME                  a ``[stack] events`` entry of that ``name``, when it fired

One :class:`FlightWatch` finds them, fed the vehicle's telemetry in the order it arrives: the stack
feeds it online (so a fault fires at the frame its moment is reached: in lockstep, an exact step) and
expectations feed it the same messages offline from the recording, so both find the same times.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Iterable, Sequence

from base.errors import ScenarioError
from base.waypoints import reached

TAKEOFF_M = 0.5  # above this altitude a vehicle has left the ground
GROUND_M = 0.2  # below it, it is on the ground (landed, a crash)
EVENTS = ("armed", "takeoff", "landed", "disarmed")  # and "altitude H", "waypoint N", "mode NAME", a named event
_MOMENT = re.compile(r"^\s*(armed|takeoff|landed|disarmed|altitude\s+[0-9.]+|waypoint\s+[0-9]+|mode\s+[A-Za-z_.]+|"
                     r"[A-Za-z_][A-Za-z0-9_]*)\s*(?:([+-])\s*([0-9]+(?:\.[0-9]*)?|\.[0-9]+))?\s*$")
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_RESERVED = ("mode", "altitude", "waypoint")  # words of the flight's events: no event's name


@dataclass(frozen=True)
class Moment:
    """A time of the flight: ``anchor`` (a flight event; None: the clock's own time) plus ``offset`` s."""

    anchor: str | None
    offset: float = 0.0

    @property
    def relative(self) -> bool:
        return self.anchor is not None

    def text(self) -> str:
        if self.anchor is None:
            return f"{self.offset:g} s"
        return self.anchor + (f" {'+' if self.offset >= 0 else '-'} {abs(self.offset):g} s" if self.offset else "")


def parse_moment(value, where: str) -> Moment:
    """A moment as written (a number of seconds, or ``"EVENT [+|- OFFSET]"``); an error names ``where``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise ScenarioError(f"{where}: expected seconds or a flight event (\"takeoff + 10\"), got {value!r}")
    if not isinstance(value, str):
        if not math.isfinite(value):
            raise ScenarioError(f"{where}: must be finite, got {value!r}")
        return Moment(None, float(value))
    m = _MOMENT.match(value)
    if m is None:
        raise ScenarioError(f"{where}: {value!r} is not a moment: a flight event ({', '.join(EVENTS)}, altitude H, "
                            "waypoint N, mode NAME, or an event's name) with an offset: \"takeoff + 10\"")
    anchor = " ".join(m.group(1).split())
    if anchor in _RESERVED:
        raise ScenarioError(f"{where}: {value!r}: {anchor} needs its value (\"mode LAND\", \"altitude 3\", "
                            "\"waypoint 2\")")
    if anchor.startswith("mode "):
        anchor = "mode " + anchor[5:].upper()
    offset = float(m.group(3)) * (-1 if m.group(2) == "-" else 1) if m.group(2) else 0.0
    if anchor.startswith("waypoint ") and int(anchor.split()[1]) < 1:
        raise ScenarioError(f"{where}: {value!r}: waypoints count from 1")
    return Moment(anchor, offset)


def named(anchor: str) -> bool:
    """Whether ``anchor`` is an event's name (not one of the flight's own events)."""
    return anchor not in EVENTS + _RESERVED and " " not in anchor and _NAME.match(anchor) is not None


def check_names(moments: Iterable[tuple[Moment, str]], names: Sequence[str], waypoints: int | None) -> None:
    """Every moment's anchor is a flight event, or an event ``names`` holds; ``waypoint N`` within the
    mission's ``waypoints`` (None: not known here). An error names the key."""
    for m, where in moments:
        if m.anchor is None:
            continue
        if named(m.anchor) and m.anchor not in names:
            known = ", ".join(names) if names else "none"
            raise ScenarioError(f"{where}: {m.anchor!r} is no flight event ({', '.join(EVENTS)}, altitude H, "
                                f"waypoint N, mode NAME) and no event's name (named events: {known})")
        if m.anchor.startswith("waypoint ") and waypoints is not None and int(m.anchor.split()[1]) > waypoints:
            raise ScenarioError(f"{where}: {m.anchor!r}: the mission has {waypoints} waypoint"
                                f"{'s' if waypoints != 1 else ''}")


class FlightWatch:
    """The flight events of one vehicle (see the module docstring), from its telemetry in arrival order:
    :meth:`armed`, :meth:`mode`, :meth:`position`, and :meth:`fired` for a named event. ``times`` holds
    each event's first time; :meth:`when` a moment's time once its event has happened."""

    def __init__(self, waypoints: Sequence[Sequence[float]] = (), radius: float = 1.0, altitudes: Iterable[float] = ()):
        self.waypoints = [tuple(map(float, w)) for w in waypoints]
        self.radius = radius
        self.altitudes = sorted(set(float(a) for a in altitudes))  # the "altitude H" some moment asks for
        self.times: dict[str, float] = {}
        self._armed = False
        self._next_waypoint = 0
        self._up = False

    def _at(self, event: str, t: float) -> None:
        self.times.setdefault(event, t)

    def armed(self, t: float, armed: bool) -> None:
        if armed:
            self._at("armed", t)
        elif self._armed:
            self._at("disarmed", t)
        self._armed = self._armed or armed

    def mode(self, t: float, name: str) -> None:
        self._at(f"mode {name.upper()}", t)

    def position(self, t: float, north: float, east: float, altitude: float) -> None:
        if altitude > TAKEOFF_M:
            self._at("takeoff", t)
            self._up = True
        elif self._up and altitude < GROUND_M:
            self._at("landed", t)
        for h in self.altitudes:
            if altitude >= h:
                self._at(f"altitude {h:g}", t)
        k = self._next_waypoint
        if k < len(self.waypoints) and reached(self.waypoints[k], north, east, altitude, self.radius):
            self._at(f"waypoint {k + 1}", t)
            self._next_waypoint = k + 1

    def fired(self, name: str, t: float) -> None:
        self._at(name, t)

    def when(self, m: Moment) -> float | None:
        """The time of ``m``: its event's time plus the offset (an absolute moment: its own), or None while
        the event has not happened."""
        if m.anchor is None:
            return m.offset
        t = self.times.get(_key(m.anchor))
        return None if t is None else t + m.offset


def _key(anchor: str) -> str:
    if anchor.startswith("altitude "):
        return f"altitude {float(anchor.split()[1]):g}"
    return anchor


def altitudes_of(moments: Iterable[Moment]) -> list[float]:
    """The altitudes ``altitude H`` moments ask for (what a :class:`FlightWatch` must look for)."""
    return [float(m.anchor.split()[1]) for m in moments if m.anchor and m.anchor.startswith("altitude ")]
