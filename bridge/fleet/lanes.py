"""A lockstep uav fleet's usual datagrams on a shared link, taken whole: read as columns, checked at once.

On a link shared by many vehicles (``[fleet] link = "shared"``), a step's traffic is coalesced datagrams
of one kind each: the stacks' answers (a SET_POSITION_TARGET_LOCAL_NED position setpoint per vehicle) one
way, the vehicles' frames (ATTITUDE and LOCAL_POSITION_NED per vehicle, the rest skipped by the stack)
the other. A lane takes such a datagram whole (:attr:`bridge.link.channel.Channel.whole`): its frames found
and CRC-checked by the channel's compiled pass, then read and checked in one more compiled pass over
its bytes (:func:`_setpoint_rows`, :func:`_frame_rows`): every field check of the one-message lanes
(:meth:`bridge.vehicle.endpoint.Vehicle._position_setpoint`, :meth:`bridge.stack.client.Stack._frame_read`) made over all
rows at once, and each row handed to its vehicle or stack as the values that lane takes
(:meth:`~bridge.vehicle.endpoint.Vehicle.took_position`, :meth:`~bridge.stack.client.Stack.took_frame`): no message
object, no view, no routing per message. A datagram with anything else in it (a heartbeat step, a
command, a stale or duplicate answer, a frame a check refuses) is left whole to the general path, which
reads it as always: what a run does is the same either way (tests/test_fleet.py flies a fleet both ways
and compares the runs bit for bit).
"""

from __future__ import annotations

from typing import Sequence

import numba
import numpy as np

from bridge.link.channel import MAV, POSITION_MASK
from bridge.vehicle.position_loop import LIMIT

_SETPOINT_ID = MAV.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
_ATTITUDE_ID, _LPN_ID = MAV.MAVLINK_MSG_ID_ATTITUDE, MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED
# payload offsets (wire order; frames.wire_dtype): SET_POSITION_TARGET_LOCAL_NED's time_boot_ms 0, x y z 4 8 12,
# type_mask 48, target_system 50, target_component 51, coordinate_frame 52; ATTITUDE's yaw 12; LOCAL_POSITION_NED's
# x y z 4 8 12; both stamps 0


def warm() -> None:
    """Compile the lanes' passes now (or load them from numba's cache), once per process: as a fleet starts,
    not in its first step (where the wait would be a stack's silence, and a frame sent again)."""
    global _warm
    if not _warm:
        from fmus.build import compiling_once

        none = np.zeros((0, 4), np.int64)
        buf = np.frombuffer(bytes(12), np.uint8)  # read-only, as a datagram is
        with compiling_once("fleet-lanes"):
            _setpoint_rows(buf, none, np.full(256, -1, np.int64), 1, 0, LIMIT, np.empty((0, 4)))
            _frame_rows(buf, none, np.full(256, -1, np.int64), 1, np.empty((0, 6)))
        _warm = True


_warm = False


def _table(systems: Sequence[int]) -> np.ndarray:
    """Member index by system id (-1: none)."""
    table = np.full(256, -1, np.int64)
    table[list(systems)] = np.arange(len(systems))
    return table


class SetpointLane:
    """Vehicle side: a datagram of position setpoints, one each for vehicles of the link that have not answered
    this step yet, every one of the lane's kind (:meth:`bridge.vehicle.endpoint.Vehicle._position_setpoint`)."""

    def __init__(self, fleet, members: Sequence[int], groups):
        self.fleet, self.members, self.groups = fleet, list(members), groups
        self.vehicles = [fleet.vehicles[i] for i in self.members]
        self.by_system = _table([v._system for v in self.vehicles])
        self.component = self.vehicles[0]._component
        self.rows = np.empty((len(self.members), 4), np.float64)  # member, x, y, z
        warm()

    @staticmethod
    def fits(vehicles: Sequence) -> bool:
        """uav vehicles in lockstep on one component id."""
        return bool(vehicles) and all(v._lockstep_uav and v._component == vehicles[0]._component for v in vehicles)

    def __call__(self, data: bytes, found: np.ndarray) -> bool:
        fleet, vs = self.fleet, self.vehicles
        if fleet.done or len(found) > len(vs):
            return False
        n = _setpoint_rows(np.frombuffer(data, np.uint8), found, self.by_system, self.component,
                           vs[0]._expected_stamp(), LIMIT, self.rows)
        if n <= 0:
            return False
        rows = self.rows[:n].tolist()
        who = [int(r[0]) for r in rows]
        arrived = fleet._arrived
        taking = [vs[i] for i in who]
        if not all(not v.done and v.steady and id(v) not in arrived for v in taking):
            return False
        now = taking[0].clock()
        for v, (_, px, py, pz) in zip(taking, rows):
            v.took_position(now, px, py, pz)
        self.groups.took(self.members[i] for i in who)
        return True


class FrameLane:
    """Stack side: a datagram of lockstep uav frames (each vehicle's ATTITUDE then LOCAL_POSITION_NED, of one
    stamp; the rest of its frame skipped), one each for stacks of the link with that frame open
    (:meth:`bridge.stack.client.Stack._frame_read`)."""

    def __init__(self, stacks: Sequence, members: Sequence[int], groups):
        self.members, self.groups = list(members), groups
        self.stacks = [stacks[i] for i in self.members]
        self.by_system = _table([s.target for s in self.stacks])
        self.component = self.stacks[0].vspec.component
        self.rows = np.empty((len(self.members), 6), np.float64)  # member, stamp, yaw, x, y, z
        warm()

    @staticmethod
    def fits(stacks: Sequence) -> bool:
        """uav stacks in lockstep, their vehicles on one component id."""
        return bool(stacks) and all(s._lockstep_uav and s.vspec.component == stacks[0].vspec.component
                                    for s in stacks)

    def __call__(self, data: bytes, found: np.ndarray) -> bool:
        if len(found) > 2 * len(self.stacks):
            return False
        n = _frame_rows(np.frombuffer(data, np.uint8), found, self.by_system, self.component, self.rows)
        if n <= 0:
            return False
        rows = self.rows[:n].tolist()
        who = [int(r[0]) for r in rows]
        taking = [self.stacks[i] for i in who]
        if not all(not s.done and s.open_for(int(r[1])) for s, r in zip(taking, rows)):
            return False
        for s, (_, stamp, yaw, x, y, z) in zip(taking, rows):
            s.took_frame(int(stamp), yaw, x, y, z)
        self.groups.took(self.members[i] for i in who)
        return True


@numba.njit(cache=True, nogil=True, inline="always")
def _u(buf, start, length, at, size):  # pragma: no cover - compiled
    """The little-endian unsigned value of ``size`` bytes at payload offset ``at`` of the frame at ``start``
    (payload ``length`` bytes: MAVLink 2's dropped trailing zeros read as zeros)."""
    v = 0
    for j in range(size):
        if at + j < length:
            v |= np.int64(buf[start + 10 + at + j]) << (8 * j)
    return v


@numba.njit(cache=True, nogil=True, inline="always")
def _f(buf, start, length, at, word):  # pragma: no cover - compiled
    """The float32 at payload offset ``at`` (as :func:`_u`), through ``word`` (a one-element uint32 array)."""
    word[0] = _u(buf, start, length, at, 4)
    return np.float64(word.view(np.float32)[0])


@numba.njit(cache=True, nogil=True)
def _setpoint_rows(buf, found, by_system, component, stamp, limit, rows):  # pragma: no cover - compiled
    """:class:`SetpointLane`'s rows (member, x, y, z) of the frames ``found`` (frames.scan's), each a position
    setpoint (type mask 0x0DF8, LOCAL_NED) of ``stamp`` to a member (target component ``component`` or 0),
    every value within ``limit``, no member twice: their number, or -1 at the first frame that is not."""
    seen = np.zeros(by_system.shape[0], np.bool_)
    word = np.empty(1, np.uint32)
    k = found.shape[0]
    if k == 0:
        return -1
    for r in range(k):
        a, length = found[r, 0], found[r, 1] - found[r, 0] - 12
        if found[r, 2] != _SETPOINT_ID:
            return -1
        ts, tc = _u(buf, a, length, 50, 1), _u(buf, a, length, 51, 1)
        who = by_system[ts]
        if (who < 0 or seen[ts] or (tc != component and tc != 0) or _u(buf, a, length, 48, 2) != POSITION_MASK
                or _u(buf, a, length, 52, 1) != 1 or _u(buf, a, length, 0, 4) != stamp):
            return -1
        x, y, z = _f(buf, a, length, 4, word), _f(buf, a, length, 8, word), _f(buf, a, length, 12, word)
        if not (abs(x) <= limit and abs(y) <= limit and abs(z) <= limit):  # NaN and inf too
            return -1
        seen[ts] = True
        rows[r, 0], rows[r, 1], rows[r, 2], rows[r, 3] = who, x, y, z
    return k


@numba.njit(cache=True, nogil=True)
def _frame_rows(buf, found, by_system, component, rows):  # pragma: no cover - compiled
    """:class:`FrameLane`'s rows (member, stamp, yaw, x, y, z) of the frames ``found`` (frames.scan's, the
    skipped left out), pairs of an ATTITUDE and a LOCAL_POSITION_NED of one stamp from a member's vehicle
    (component ``component``), yaw and position finite, no member twice: their number, or -1 at the first
    pair that is not."""
    seen = np.zeros(by_system.shape[0], np.bool_)
    word = np.empty(1, np.uint32)
    k = found.shape[0]
    if k == 0 or k % 2:
        return -1
    for r in range(k // 2):
        a, p = found[2 * r, 0], found[2 * r + 1, 0]
        la, lp = found[2 * r, 1] - a - 12, found[2 * r + 1, 1] - p - 12
        if found[2 * r, 2] != _ATTITUDE_ID or found[2 * r + 1, 2] != _LPN_ID:
            return -1
        system = buf[a + 5]
        who = by_system[system]
        if who < 0 or seen[system] or buf[p + 5] != system or buf[a + 6] != component or buf[p + 6] != component:
            return -1
        stamp = _u(buf, a, la, 0, 4)
        if _u(buf, p, lp, 0, 4) != stamp:
            return -1
        yaw, x, y, z = _f(buf, a, la, 12, word), _f(buf, p, lp, 4, word), _f(buf, p, lp, 8, word), _f(buf, p, lp, 12, word)
        if not (np.isfinite(yaw) and np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
            return -1
        seen[system] = True
        rows[r, 0], rows[r, 1], rows[r, 2], rows[r, 3], rows[r, 4], rows[r, 5] = who, stamp, yaw, x, y, z
    return k // 2
