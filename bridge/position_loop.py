"""The uav vehicle's own position loop: a SET_POSITION_TARGET_LOCAL_NED into speed and turn-rate commands.

This is what PX4 offboard and ArduPilot GUIDED do for a setpoint, for fmulink's planar vehicle
(which flies along its heading, within its speed and turn-rate limits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from base.angles import wrap

YAW_IGNORE, YAW_RATE_IGNORE = 0x400, 0x800  # SET_POSITION_TARGET_LOCAL_NED type_mask bits (set = ignored)
FRAMES = {1: "local_ned", 7: "local_offset_ned", 8: "body_ned", 9: "body_offset_ned"}
LIMIT = 1e7  # m, m/s, rad, rad/s: a setpoint field beyond it is not a place on Earth or a speed a vehicle has


@dataclass
class Setpoint:
    position: tuple[float, float] | None = None
    velocity: tuple[float, float] | None = None
    yaw: float | None = None
    yaw_rate: float | None = None
    z: float | None = None


class PlanarAutopilot:
    """The vehicle's position loop: a setpoint into (speed, turn-rate) commands within the limits.

    Position target: desired velocity ``kp_pos * (target - position)``, capped at ``v_max``, plus a
    velocity feed-forward if one is given. The planar vehicle flies along its heading: it turns
    toward the desired velocity at ``kp_yaw * heading error`` and moves at the desired speed times
    ``max(0, cos(heading error))`` (it slows while turning, never reverses). With no desired motion
    a yaw target is held; a yaw-rate field overrides the turn rate.
    """

    def __init__(self, v_max: float, wz_max: float, kp_pos: float, kp_yaw: float):
        self.v_max, self.wz_max, self.kp_pos, self.kp_yaw = v_max, wz_max, kp_pos, kp_yaw

    @staticmethod
    def parse(values, x: float, y: float, psi: float) -> Setpoint | None:
        """A Setpoint from a SET_POSITION_TARGET_LOCAL_NED's values in wire order (:func:`bridge.frames.fields`),
        or None if its frame is not supported or a field it uses is not a finite number within ``LIMIT``
        (such a setpoint is refused, never flown)."""
        _, px, py, pz, vx, vy, _, _, _, _, yaw, yaw_rate, m, _, _, frame_id = values
        frame = FRAMES.get(frame_id)
        if frame is None:
            return None
        for bit, v in ((0x1, px), (0x2, py), (0x4, pz), (0x8, vx), (0x10, vy), (YAW_IGNORE, yaw),
                       (YAW_RATE_IGNORE, yaw_rate)):
            if not m & bit and not (math.isfinite(v) and abs(v) <= LIMIT):
                return None
        sp = Setpoint()
        c, s = math.cos(psi), math.sin(psi)
        if not m & 0x3:  # x and y used
            if frame in ("local_offset_ned", "body_offset_ned"):
                if frame == "body_offset_ned":
                    px, py = c * px - s * py, s * px + c * py
                px, py = x + px, y + py
            sp.position = (px, py)
        if not m & 0x4:
            sp.z = pz
        if not m & 0x18:  # vx and vy used
            if frame.startswith("body"):
                vx, vy = c * vx - s * vy, s * vx + c * vy
            sp.velocity = (vx, vy)
        if not m & YAW_IGNORE:
            sp.yaw = yaw
        if not m & YAW_RATE_IGNORE:
            sp.yaw_rate = yaw_rate
        return sp

    def command(self, sp: Setpoint | None, x: float, y: float, psi: float) -> tuple[float, float]:
        if sp is None:
            return 0.0, 0.0
        vx = vy = 0.0  # the desired velocity (plain floats: a 2-vector in numpy costs more than the law)
        if sp.position is not None:
            vx, vy = self.kp_pos * (sp.position[0] - x), self.kp_pos * (sp.position[1] - y)
        if sp.velocity is not None:
            vx, vy = vx + sp.velocity[0], vy + sp.velocity[1]
        speed = math.hypot(vx, vy)
        if speed > self.v_max:
            scale = self.v_max / speed
            vx, vy = vx * scale, vy * scale
            speed = self.v_max
        if speed > 1e-3:
            err = wrap(math.atan2(vy, vx) - psi)
            v, wz = speed * max(0.0, math.cos(err)), self.kp_yaw * err
        else:
            v, wz = 0.0, (self.kp_yaw * wrap(sp.yaw - psi) if sp.yaw is not None and math.isfinite(sp.yaw) else 0.0)
        if sp.yaw_rate is not None and math.isfinite(sp.yaw_rate):
            wz = sp.yaw_rate
        return min(max(v, 0.0), self.v_max), min(max(wz, -self.wz_max), self.wz_max)
