"""Formation flight for a fleet: leader-follower offsets, or a virtual structure moving along a path,
with an optional separation rule. One :class:`FormationSlot` law per vehicle (its slot), all of one
fleet sharing a :class:`Formation` board where each slot posts its vehicle's latest position (from its
own telemetry, as the stack received it over MAVLink) and reads the others'.

- ``leader_follower``: slot 0, the leader, flies the waypoints (:class:`controllers.waypoints.WaypointMission`);
  slot i's setpoint is the leader's latest position plus its offset (north, east).
- ``virtual_structure``: the structure's reference point moves along the path (start at the first
  waypoint's offset 0, ``speed`` m/s, from the first time any slot flies) and every slot's setpoint is
  that point plus its offset: the vehicles keep the shape whatever their neighbours do.
- the offsets' frame (``frame``): ``north_east`` (fixed axes: the shape keeps its compass orientation) or
  ``path`` ([ahead, right] of the path's current leg: the virtual structure's segment, the leader's leg
  from its previous waypoint to its next; the shape turns with the path, at once at a corner).
- separation (``avoid_radius`` > 0): a setpoint is pushed away from every other vehicle closer than the
  radius, by the radius minus the distance, along the line between them (a vehicle about to meet
  another turns aside instead of holding its course).

A slot's mission is finished when the formation's is (the leader at its last waypoint, or the
reference point at the path's end) and its vehicle is within the acceptance radius of its setpoint.
"""

from __future__ import annotations

import math
from typing import Sequence

from .waypoints import WaypointMission

KINDS = ("leader_follower", "virtual_structure")
FRAMES = ("north_east", "path")


class Formation:
    """What the slots of one fleet share: the offsets, the path and every vehicle's latest position."""

    def __init__(self, kind: str, offsets: Sequence[Sequence[float]], waypoints: Sequence[Sequence[float]],
                 acceptance_radius: float = 0.3, speed: float = 1.0, avoid_radius: float = 0.0,
                 frame: str = "north_east"):
        if kind not in KINDS:
            raise ValueError(f"formation must be one of {', '.join(KINDS)}, got {kind!r}")
        if frame not in FRAMES:
            raise ValueError(f"formation_frame must be one of {', '.join(FRAMES)}, got {frame!r}")
        self.frame = frame
        self.leg = 0  # the path's current leg (path[leg] -> path[leg + 1]): the heading of a "path" frame
        if len(offsets) < 2:
            raise ValueError(f"a formation has at least two slots (formation_offsets), got {len(offsets)}")
        if not speed > 0 or avoid_radius < 0:
            raise ValueError(f"formation_speed must be positive and avoid_radius >= 0, got {speed}, {avoid_radius}")
        self.kind, self.speed, self.avoid = kind, float(speed), float(avoid_radius)
        if any(len(w) != 2 for w in waypoints):
            raise ValueError(f"a formation's waypoints are [north, east] pairs (it flies at the stack's altitude), "
                             f"got {[list(w) for w in waypoints]!r}")
        self.offsets = [(float(a), float(b)) for a, b in offsets]
        self.leader = WaypointMission(waypoints, acceptance_radius)
        self.path = [(0.0, 0.0)] + [tuple(map(float, w)) for w in waypoints]
        self.acceptance_radius = float(acceptance_radius)
        self.positions: dict[int, tuple[float, float]] = {}
        self.t0: float | None = None

    def reference(self, t: float) -> tuple[tuple[float, float], bool]:
        """The virtual structure's point at ``t`` along the path, and whether it has reached the end."""
        if self.t0 is None:
            self.t0 = t
        left = (t - self.t0) * self.speed
        for leg, ((a0, a1), (b0, b1)) in enumerate(zip(self.path[:-1], self.path[1:])):
            seg = math.hypot(b0 - a0, b1 - a1)
            if left <= seg:
                f = left / seg if seg > 0 else 1.0
                self.leg = leg
                return (a0 + f * (b0 - a0), a1 + f * (b1 - a1)), False
            left -= seg
        self.leg = len(self.path) - 2
        return self.path[-1], True

    def offset(self, slot: int) -> tuple[float, float]:
        """Slot ``slot``'s offset (north, east) now: as given, or turned to the heading of the current leg."""
        a, b = self.offsets[slot]
        if self.frame == "north_east":
            return a, b
        (p0, p1), (q0, q1) = self.path[self.leg], self.path[min(self.leg + 1, len(self.path) - 1)]
        h = math.atan2(q1 - p1, q0 - p0) if (q0, q1) != (p0, p1) else 0.0
        return a * math.cos(h) - b * math.sin(h), a * math.sin(h) + b * math.cos(h)

    def deflected(self, slot: int, target: tuple[float, float]) -> tuple[float, float]:
        """The separation rule: ``target`` pushed away from every other vehicle within ``avoid_radius``."""
        if self.avoid <= 0 or slot not in self.positions:
            return target
        x, y = self.positions[slot]
        tx, ty = target
        for other, (ox, oy) in self.positions.items():
            if other == slot:
                continue
            d = math.hypot(x - ox, y - oy)
            if 1e-9 < d < self.avoid:
                push = self.avoid - d
                tx += (x - ox) / d * push
                ty += (y - oy) / d * push
        return tx, ty


class FormationSlot:
    """``slot(t, (x, y, yaw), None) -> (x_target, y_target)`` for slot ``index`` of ``formation``."""

    def __init__(self, formation: Formation, index: int):
        if not 0 <= index < len(formation.offsets):
            raise ValueError(f"slot {index} of a formation of {len(formation.offsets)}")
        self.formation, self.index = formation, index
        self._done = False
        self._near = False

    def reset(self) -> None:
        self._done = self._near = False

    @property
    def finished(self) -> bool:
        return self._done and self._near

    def __call__(self, t: float, estimate: Sequence[float], reference=None) -> tuple[float, float]:
        f, i = self.formation, self.index
        x, y = float(estimate[0]), float(estimate[1])
        f.positions[i] = (x, y)
        if f.kind == "virtual_structure":
            (rn, re), self._done = f.reference(t)
            dn, de = f.offset(i)
            target = (rn + dn, re + de)
        elif i == 0:  # the leader flies the path (its offset is where it flies it from)
            dn, de = f.offsets[0]
            wn, we = f.leader(t, (x - dn, y - de))
            f.leg = f.leader.index  # its leg: from the previous waypoint (its start first) to this one
            target, self._done = (wn + dn, we + de), f.leader.finished
        else:
            dn, de = f.offset(i)
            ln, le = f.positions.get(0, (x - dn, y - de))
            l0n, l0e = f.offset(0)
            target = (ln - l0n + dn, le - l0e + de)
            self._done = f.leader.finished
        self._near = math.hypot(target[0] - x, target[1] - y) <= f.acceptance_radius
        return f.deflected(i, target)
