"""A waypoint mission: the position setpoint to send, switching waypoints within an acceptance radius.

The vehicle's own position loop (PX4 offboard, ArduPilot GUIDED, or fmulink's uav vehicle) turns each
position setpoint into motion within its limits; this only sequences them, as a companion computer
flying an offboard mission does.
"""

from __future__ import annotations

import math
from typing import Sequence


class WaypointMission:
    """``mission(t, (x, y, yaw), None) -> (x_target, y_target)``; holds the last waypoint when done."""

    def __init__(self, waypoints: Sequence[Sequence[float]], acceptance_radius: float = 0.3):
        if not waypoints:
            raise ValueError("a mission needs at least one waypoint")
        pts = [tuple(float(c) for c in w) for w in waypoints]
        if any(len(p) != 2 or not all(math.isfinite(c) for c in p) for p in pts):
            raise ValueError(f"waypoints are finite [north, east] pairs, got {waypoints!r}")
        if not acceptance_radius > 0:
            raise ValueError(f"acceptance_radius must be positive, got {acceptance_radius!r}")
        self.waypoints = pts
        self.acceptance_radius = float(acceptance_radius)
        self.reset()

    def reset(self) -> None:
        self.index = 0
        self._reached_last = False

    @property
    def finished(self) -> bool:
        return self.index >= len(self.waypoints) - 1 and self._reached_last

    def __call__(self, t: float, estimate: Sequence[float], reference=None) -> tuple[float, float]:
        x, y = estimate[0], estimate[1]
        self._reached_last = False
        while True:
            wx, wy = self.waypoints[self.index]
            if math.hypot(wx - x, wy - y) > self.acceptance_radius:
                break
            if self.index == len(self.waypoints) - 1:
                self._reached_last = True
                break
            self.index += 1
        return self.waypoints[self.index]
