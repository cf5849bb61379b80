"""A waypoint mission: the position setpoint to send, switching waypoints within an acceptance radius
(horizontally, and in altitude where a waypoint gives one; a waypoint may also give a yaw: base.waypoints).

The vehicle's own position loop (PX4 offboard, ArduPilot GUIDED, or fmulink's uav vehicle) turns each
position setpoint into motion within its limits; this only sequences them, as a companion computer
flying an offboard mission does.
"""

from __future__ import annotations

from typing import Sequence

from base import waypoints as wp


class WaypointMission:
    """``mission(t, (north, east, yaw[, altitude]), None) -> waypoint``: the current waypoint (base.waypoints:
    north, east[, altitude[, yaw in degrees]]) as the position setpoint; holds the last one when done."""

    def __init__(self, waypoints: Sequence[Sequence[float]], acceptance_radius: float = 0.3):
        if not waypoints:
            raise ValueError("a mission needs at least one waypoint")
        pts = wp.parse([list(w) for w in waypoints])
        if pts is None:
            raise ValueError(f"waypoints are finite {wp.SHAPE}, got {waypoints!r}")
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

    def __call__(self, t: float, estimate: Sequence[float], reference=None) -> tuple[float, ...]:
        x, y = estimate[0], estimate[1]
        alt = estimate[3] if len(estimate) > 3 else 0.0  # a uav's telemetry: north, east, yaw, altitude
        self._reached_last = False
        while True:
            if not wp.reached(self.waypoints[self.index], x, y, alt, self.acceptance_radius):
                break
            if self.index == len(self.waypoints) - 1:
                self._reached_last = True
                break
            self.index += 1
        return self.waypoints[self.index]
