"""UAV trajectory tracking: Kanayama et al.'s law for a unicycle, within the speed and turn-rate limits.

For the reference pose (x_r, y_r, psi_r) with speed v_r and turn rate w_r, and the estimated pose
(x, y, psi), the error in the vehicle frame is

    e_x =  cos psi (x_r - x) + sin psi (y_r - y)
    e_y = -sin psi (x_r - x) + cos psi (y_r - y),    e_psi = wrap(psi_r - psi)

and the command is  v = v_r cos e_psi + k_x e_x,  w = w_r + v_r (k_y e_y + k_psi sin e_psi),
saturated to [0, v_max] and [-w_max, w_max] (the paper's 1.5 m/s and 0.5 rad/s). Kanayama, Kimura,
Miyazaki, Noguchi, "A stable tracking control method for an autonomous mobile robot", ICRA 1990.
"""

from __future__ import annotations

import math
from typing import Sequence

from base.angles import wrap

from .maps import DT, DURATION, MAPS, load_map, reference


class TrackingLaw:
    """``law(t, (x, y, psi, ...), (x_r, y_r, psi_r, v_r, w_r)) -> (v_cmd, w_cmd)``."""

    def __init__(self, kx: float = 0.8, ky: float = 2.0, kpsi: float = 1.5, v_max: float = 1.5, w_max: float = 0.5):
        for name, value in (("kx", kx), ("ky", ky), ("kpsi", kpsi), ("v_max", v_max), ("w_max", w_max)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        self.kx, self.ky, self.kpsi, self.v_max, self.w_max = kx, ky, kpsi, v_max, w_max

    def reset(self) -> None:
        pass

    def __call__(self, t: float, estimate: Sequence[float], reference: Sequence[float]) -> tuple[float, float]:
        x, y, psi = estimate[0], estimate[1], estimate[2]
        xr, yr, psir, vr, wr = reference
        c, s = math.cos(psi), math.sin(psi)
        ex = c * (xr - x) + s * (yr - y)
        ey = -s * (xr - x) + c * (yr - y)
        epsi = wrap(psir - psi)
        v = vr * math.cos(epsi) + self.kx * ex
        w = wr + vr * (self.ky * ey + self.kpsi * math.sin(epsi))
        return min(max(v, 0.0), self.v_max), min(max(w, -self.w_max), self.w_max)


class AirVelocityGuidance:
    """Track a reference by steering the air-relative velocity (for a vehicle slower than, or as slow
    as, the wind): the desired ground velocity g = v_r (cos psi_r, sin psi_r) + k_p (p_r - p) minus
    the estimated wind gives the air velocity a the vehicle must fly; it turns toward a at
    k_psi * heading error (plus the reference turn rate) and flies |a| times max(0, cos(heading
    error)). Estimate = [px, py, psi, v, wz, wx, wy]; commands saturated to the limits.
    """

    def __init__(self, kp: float = 0.6, kpsi: float = 2.0, v_max: float = 1.5, w_max: float = 0.5):
        for name, value in (("kp", kp), ("kpsi", kpsi), ("v_max", v_max), ("w_max", w_max)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        self.kp, self.kpsi, self.v_max, self.w_max = kp, kpsi, v_max, w_max

    def reset(self) -> None:
        pass

    def __call__(self, t: float, estimate: Sequence[float], reference: Sequence[float]) -> tuple[float, float]:
        x, y, psi, wx, wy = estimate[0], estimate[1], estimate[2], estimate[5], estimate[6]
        xr, yr, psir, vr, wr = reference
        gx = vr * math.cos(psir) + self.kp * (xr - x)
        gy = vr * math.sin(psir) + self.kp * (yr - y)
        ax, ay = gx - wx, gy - wy
        speed = math.hypot(ax, ay)
        if speed < 1e-6:
            return 0.0, 0.0
        err = wrap(math.atan2(ay, ax) - psi)
        v = speed * max(0.0, math.cos(err))
        w = wr + self.kpsi * err
        return min(max(v, 0.0), self.v_max), min(max(w, -self.w_max), self.w_max)


class MapGuidance:
    """``guidance(t, estimate, reference=None) -> (v_cmd, wz_cmd)``: the air-velocity guidance along a
    map's reference (the stack's ``controller = "guidance"``); the reference sample is the one at t."""

    def __init__(self, map_name: str, duration: float = DURATION, dt: float = DT):
        if not map_name:
            raise ValueError("guidance needs a map (stack.map, e.g. \"indoor1\")")
        try:
            self.ref = reference(load_map(map_name), duration, dt)
        except FileNotFoundError:
            raise ValueError(f"no map {map_name!r} (maps: {', '.join(MAPS)})") from None
        self.dt, self.law = dt, AirVelocityGuidance()

    def reset(self) -> None:
        pass

    def __call__(self, t: float, estimate, reference=None) -> tuple[float, float]:
        t_, xr, yr, psir, vr, wr = self.ref
        k = min(max(int(round(t / self.dt)), 0), len(t_) - 1)
        return self.law(t, estimate, (xr[k], yr[k], psir[k], vr[k], wr[k]))
