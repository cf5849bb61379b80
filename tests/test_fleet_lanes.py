"""bridge.fleet.lanes: a shared link's usual datagram read as columns gives each row the values the one-message
lanes read from their views (frames.lean), truncated payloads included; anything a lane's checks refuse leaves
the whole datagram to the general path."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge.link import frames
from bridge.fleet.lanes import _frame_rows, _setpoint_rows, _table
from bridge.vehicle.position_loop import LIMIT

SYSTEMS = [3, 7, 12, 250]  # a link's vehicles, member i is system SYSTEMS[i]


def _frame(msg, system: int, component: int = 1) -> bytes:
    return msg.pack(mavlink.MAVLink(None, system, component))


def _setpoint(system: int, stamp: int, x: float, y: float, z: float, mask: int = 0x0DF8, frame: int = 1, tc: int = 1):
    return _frame(mavlink.MAVLink_set_position_target_local_ned_message(stamp, system, tc, frame, mask, x, y, z,
                                                                       0, 0, 0, 0, 0, 0, 0, 0), 255, 190)


def _rows(kernel, data: bytes, width: int, *args):
    found = frames.scan(data)[0]
    rows = np.empty((len(SYSTEMS), width))
    n = kernel(np.frombuffer(data, np.uint8), found, _table(SYSTEMS), 1, *args, rows)
    return n, rows[:max(n, 0)].tolist()


def _setpoints(data: bytes, stamp: int):
    return _rows(_setpoint_rows, data, 4, stamp, LIMIT)


def test_setpoint_rows_are_what_the_views_read():
    rng = np.random.default_rng(4)
    values = [(s, *rng.normal(0, 50, 3).astype(np.float32).tolist()) for s in SYSTEMS[::-1]]
    values[1] = (values[1][0], 0.0, 0.0, 0.0)  # a payload MAVLink 2 truncates to little
    data = b"".join(_setpoint(s, 4200, x, y, z) for s, x, y, z in values)
    n, rows = _setpoints(data, 4200)
    assert n == len(values)
    for (member, x, y, z), (system, *_), frame in zip(rows, values, [data[a:b] for a, b, _ in frames.scanned(data)]):
        view = frames.lean(frame)
        assert SYSTEMS[int(member)] == view.target_system == system
        assert (x, y, z) == (view.x, view.y, view.z)


@pytest.mark.parametrize("bad", ["stamp", "mask", "frame", "component", "nan", "limit", "twice", "stranger", "other"])
def test_a_setpoint_datagram_with_one_row_the_lane_would_not_take_is_left_whole(bad):
    good = [_setpoint(s, 100, 1.0, 2.0, -2.0) for s in SYSTEMS[:3]]
    odd = {"stamp": _setpoint(250, 99, 1, 2, -2), "mask": _setpoint(250, 100, 1, 2, -2, mask=0x0DC7),
           "frame": _setpoint(250, 100, 1, 2, -2, frame=8), "component": _setpoint(250, 100, 1, 2, -2, tc=2),
           "nan": _setpoint(250, 100, math.nan, 2, -2), "limit": _setpoint(250, 100, 1, 2 * LIMIT, -2),
           "twice": _setpoint(3, 100, 1, 2, -2), "stranger": _setpoint(9, 100, 1, 2, -2),
           "other": _frame(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), 255, 190)}[bad]
    assert _setpoints(b"".join(good), 100)[0] == 3
    assert _setpoints(b"".join(good + [odd]), 100)[0] == -1
    if bad == "component":  # a target component of 0 is anyone's
        assert _setpoints(b"".join(good + [_setpoint(250, 100, 1, 2, -2, tc=0)]), 100)[0] == 4


def _pair(system: int, stamp: int, yaw: float, x: float, y: float, z: float, component: int = 1, lpn_stamp=None):
    att = _frame(mavlink.MAVLink_attitude_message(stamp, 0, 0, yaw, 0, 0, 0), system, component)
    lpn = _frame(mavlink.MAVLink_local_position_ned_message(stamp if lpn_stamp is None else lpn_stamp, x, y, z,
                                                            0.5, 0, 0), system, component)
    return att + lpn


def test_frame_rows_are_what_the_views_read():
    rng = np.random.default_rng(5)
    values = [(s, 1000 + s, *rng.normal(0, 20, 4).astype(np.float32).tolist()) for s in SYSTEMS]
    values[2] = (values[2][0], values[2][1], 0.0, 0.0, 0.0, 0.0)  # yaw 0 and a position of zeros: truncated
    data = b"".join(_pair(*v) for v in values)
    n, rows = _rows(_frame_rows, data, 6)
    assert n == len(values)
    views = [frames.lean(data[a:b]) for a, b, _ in frames.scanned(data)]
    for (member, stamp, yaw, x, y, z), att, lpn in zip(rows, views[0::2], views[1::2]):
        assert SYSTEMS[int(member)] == att.src_system == lpn.src_system
        assert (int(stamp), yaw, x, y, z) == (att.time_boot_ms, att.yaw, lpn.x, lpn.y, lpn.z)


@pytest.mark.parametrize("bad", ["stamps", "component", "nan", "twice", "stranger", "order", "mixed", "odd"])
def test_a_frame_datagram_with_one_pair_the_lane_would_not_take_is_left_whole(bad):
    good = [_pair(s, 50, 0.1, 1.0, 2.0, -2.0) for s in SYSTEMS[:3]]
    both = _pair(250, 50, 0.1, 1, 2, -2)
    cut = frames.scanned(both)[0][1]
    att, lpn = both[:cut], both[cut:]
    odd = {"stamps": _pair(250, 50, 0.1, 1, 2, -2, lpn_stamp=51), "component": _pair(250, 50, 0.1, 1, 2, -2, component=2),
           "nan": _pair(250, 50, math.nan, 1, 2, -2), "twice": _pair(3, 51, 0.1, 1, 2, -2),
           "stranger": _pair(9, 50, 0.1, 1, 2, -2), "order": lpn + att,
           "mixed": _frame(mavlink.MAVLink_attitude_message(50, 0, 0, 0.1, 0, 0, 0), 250)
           + _frame(mavlink.MAVLink_local_position_ned_message(50, 1, 2, -2, 0, 0, 0), 12), "odd": att}[bad]
    assert _rows(_frame_rows, b"".join(good), 6)[0] == 3
    assert _rows(_frame_rows, b"".join(good + [odd]), 6)[0] == -1
