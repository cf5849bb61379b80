"""The uav vehicle's own position loop: a SET_POSITION_TARGET_LOCAL_NED into speed and turn-rate commands.

This is what PX4 offboard and ArduPilot GUIDED do for a setpoint, for fmulink's planar vehicle
(which flies along its heading, within its speed and turn-rate limits). The law is one compiled function
(:func:`_law`, numba: a third of the Python one's cost per call, which a fleet pays per vehicle-step), and
:func:`position_laws` is it for many vehicles flying position targets at once (a fleet's commands of a poll).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numba
import numpy as np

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

    def row(self) -> tuple[float, float, float, float, float, float]:
        """The fields the law uses (:func:`_law`'s first six arguments): NaN for one not given."""
        nan = math.nan
        px, py = self.position if self.position is not None else (nan, nan)
        vx, vy = self.velocity if self.velocity is not None else (nan, nan)
        return (px, py, vx, vy, nan if self.yaw is None else self.yaw,
                nan if self.yaw_rate is None else self.yaw_rate)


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
        self.command(Setpoint(), 0.0, 0.0, 0.0)  # the law compiled (or loaded from numba's cache) now, not mid-run

    @staticmethod
    def parse(values, pose: Callable[[], tuple[float, float, float]]) -> Setpoint | None:
        """A Setpoint from a SET_POSITION_TARGET_LOCAL_NED's values in wire order (:func:`bridge.link.frames.fields`),
        or None if its frame is not supported or a field it uses is not a finite number within ``LIMIT``
        (such a setpoint is refused, never flown). ``pose()``: the vehicle's x, y and heading, asked for
        only by an offset or body frame."""
        _, px, py, pz, vx, vy, _, _, _, _, yaw, yaw_rate, m, _, _, frame_id = values
        frame = FRAMES.get(frame_id)
        if frame is None:
            return None
        for bit, v in ((0x1, px), (0x2, py), (0x4, pz), (0x8, vx), (0x10, vy), (YAW_IGNORE, yaw),
                       (YAW_RATE_IGNORE, yaw_rate)):
            if not m & bit and not (math.isfinite(v) and abs(v) <= LIMIT):
                return None
        sp = Setpoint()
        if frame_id != 1:  # an offset or body frame: from where the vehicle is, or the way it heads
            x, y, psi = pose()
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
        """(speed, turn rate) for setpoint ``sp`` from pose (``x``, ``y``, ``psi``); none: stand still."""
        if sp is None:
            return 0.0, 0.0
        return _law(*sp.row(), x, y, psi, self.v_max, self.wz_max, self.kp_pos, self.kp_yaw)


_wrap = numba.njit(cache=True, nogil=True)(wrap)  # base.angles.wrap, callable from the compiled law


@numba.njit(cache=True, nogil=True)
def _law(px, py, vx_ff, vy_ff, yaw, yaw_rate, x, y, psi, v_max, wz_max, kp_pos, kp_yaw):  # pragma: no cover
    """The law of :class:`PlanarAutopilot` for one vehicle (a field NaN: not given): (speed, turn rate)."""
    vx = vy = 0.0  # the desired velocity
    if not math.isnan(px):
        vx, vy = kp_pos * (px - x), kp_pos * (py - y)
    if not math.isnan(vx_ff):
        vx, vy = vx + vx_ff, vy + vy_ff
    speed = math.sqrt(vx * vx + vy * vy)
    if speed > v_max:
        scale = v_max / speed
        vx, vy = vx * scale, vy * scale
        speed = v_max
    if speed > 1e-3:
        err = _wrap(math.atan2(vy, vx) - psi)
        v, wz = speed * max(0.0, math.cos(err)), kp_yaw * err
    else:
        v, wz = 0.0, (kp_yaw * _wrap(yaw - psi) if math.isfinite(yaw) else 0.0)
    if math.isfinite(yaw_rate):
        wz = yaw_rate
    return min(max(v, 0.0), v_max), min(max(wz, -wz_max), wz_max)


def position_laws(targets, poses, limits) -> np.ndarray:
    """:meth:`PlanarAutopilot.command` of a position-only setpoint (x, y; no velocity, yaw or yaw rate) for
    many vehicles at once: row i of ``targets`` (x, y), ``poses`` (x, y, psi) and ``limits`` (v_max, wz_max,
    kp_pos, kp_yaw) into row i of the result (speed, turn rate), each as :func:`_law` computes it alone."""
    out = np.empty((len(targets), 2))
    _laws(np.asarray(targets, dtype=np.float64), np.ascontiguousarray(poses, dtype=np.float64),
          np.ascontiguousarray(limits, dtype=np.float64), out)
    return out


@numba.njit(cache=True, nogil=True)
def _laws(targets, poses, limits, out):  # pragma: no cover - compiled
    nan = math.nan
    for i in range(targets.shape[0]):
        out[i, 0], out[i, 1] = _law(targets[i, 0], targets[i, 1], nan, nan, nan, nan, poses[i, 0], poses[i, 1],
                                    poses[i, 2], limits[i, 0], limits[i, 1], limits[i, 2], limits[i, 3])
