"""A mission's waypoints: what one is, and when a vehicle has reached it.

A waypoint is ``[north, east]`` (m from home; flown at the stack's ``altitude``), ``[north, east,
altitude]`` (m above home) or ``[north, east, altitude, yaw]`` (yaw in degrees, clockwise from north,
held from that waypoint on). It is reached when the vehicle is within the acceptance radius of it
horizontally and, where it gives an altitude, within the radius of that altitude too. A yaw is a
setpoint, not a condition: the mission goes on once the position is reached, so a yaw step is seen
settling on the last waypoint (``[stack] settle_time``) or on one the vehicle takes time to reach.

The one definition that the stack's mission (controllers.waypoints) and the flight's ``waypoint N``
moments (cosim.verdicts.moments) both use.
"""

from __future__ import annotations

import math
from typing import Sequence

SHAPE = "[north, east], [north, east, altitude] or [north, east, altitude, yaw_deg]"


def parse(points) -> tuple[tuple[float, ...], ...] | None:
    """``points`` as waypoints (tuples of 2 to 4 finite floats), or None if they are not."""
    if not isinstance(points, (list, tuple)) or not points:
        return None
    out = []
    for p in points:
        if not isinstance(p, (list, tuple)) or not 2 <= len(p) <= 4 \
                or not all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in p):
            return None
        out.append(tuple(float(c) for c in p))
    return tuple(out)


def reached(wp: Sequence[float], north: float, east: float, altitude: float, radius: float) -> bool:
    """The vehicle at (north, east, altitude) has reached waypoint ``wp`` (acceptance ``radius`` m)."""
    if math.hypot(north - wp[0], east - wp[1]) > radius:
        return False
    return len(wp) < 3 or abs(altitude - wp[2]) <= radius
