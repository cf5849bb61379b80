"""ArduPilot's JSON physics frames served in C (``bridge/physics/native/json_loop.c``).

:class:`bridge.physics.ardupilot.ArduPilotJson` serves on this path when the run allows it (the
plants can take the master's compiled path, :func:`cosim.stepper.refusal`, and no timed event is
due): per servo packet the C loop maps the PWM, steps the master through ``cosim/native/stepper.c``
(the very step the Python loop takes, bit for bit), formats the JSON state with
``cosim/native/floats.c`` (the same bytes as the Python loop's ``%r``) and sends it, with no Python
call per frame. Python runs between blocks of recorded rows (the observers get them after the
frame's reply has gone) and for whatever is not a frame: a packet that is not a servo packet, a
restart, no packet for a while (the peer timeout, Ctrl-C), a failed FMU call, a state that is not
finite, a socket error.
"""

from __future__ import annotations

import ctypes
import os
import socket
import struct
import sys
from ctypes import POINTER, c_int64, c_uint8, c_void_p
from pathlib import Path

import numpy as np

from base.errors import BuildError, LinkError
from cosim import floats, stepper

from bridge.physics.driver import Quiet

SOURCE = Path(__file__).parent / "native" / "json_loop.c"
DONE, BLOCK, FAILED, PACKET, TIMEOUT, NOT_FINITE, IO_ERROR = range(7)
_LIB: list = []
_p = c_void_p


class _Loop(ctypes.Structure):  # json_loop.c's Loop
    _fields_ = [
        ("st", stepper.OneStep), ("fd", c_int64), ("timeout_ms", c_int64), ("save_thread", _p),
        ("restore_thread", _p), ("motors", _p), ("n_motors", c_int64), ("pwm_min", c_int64), ("pwm_max", c_int64),
        ("fill", _p), ("pieces", _p), ("lens", _p), ("d2s", _p), ("pfree", _p), ("state", _p), ("n_state", c_int64),
        ("values", _p), ("reply", _p), ("reply_cap", c_int64), ("reply_len", c_int64), ("last_count", c_int64),
        ("frames", c_int64), ("replies", c_int64), ("resent", c_int64), ("lost", c_int64),
        ("pwm_out_of_range", c_int64), ("packet", c_uint8 * 80), ("packet_len", c_int64), ("addr", c_uint8 * 128),
        ("addr_len", c_int64), ("err", c_int64)]


def library():
    """json_loop.c, built on first use; loaded with the GIL kept (see the C file)."""
    if not _LIB:
        from fmus.build import shared_library

        lib = ctypes.PyDLL(str(shared_library(SOURCE, headers=(stepper.ONE_STEP_H,))))
        for name in ("fmulink_json_serve", "fmulink_json_reply", "fmulink_json_send"):
            getattr(lib, name).restype = ctypes.c_int
            getattr(lib, name).argtypes = [POINTER(_Loop)]
        _LIB.append(lib)
    return _LIB[0]


def refusal(session) -> str | None:
    """Why the frames of ``session`` cannot be served in C (None if they can)."""
    if session.later:
        return "the scenario has timed events (their steps run in Python)"
    if floats.library() is None:
        return "the float formatter could not be built"
    if why := stepper.refusal(session):
        return why
    try:
        library()
    except BuildError as e:
        return f"the compiled frame loop could not be built: {e}"
    return None



class JsonLoop:
    """One session's frames in C: ``server`` is the :class:`ArduPilotJson` (socket, spec, stats, log)."""

    def __init__(self, server, session, plant, motor_idx, state_idx, reply: floats.Template):
        self.server, self.s = server, session
        self.c = c = stepper.CompiledLoop(session)
        lib, fl = library(), floats.library()
        self.serve_c, self.reply_c, self.send_c = lib.fmulink_json_serve, lib.fmulink_json_reply, lib.fmulink_json_send
        spec = server.spec
        self.keep = [stepper.addresses([(plant.u, i) for i in motor_idx]),
                     stepper.addresses([(plant.y, i) for i in state_idx]),
                     np.zeros(1 + len(state_idx)), ctypes.create_string_buffer(reply.cap)]
        lp = self.lp = _Loop()
        lp.fd, lp.timeout_ms = server.sock.fileno(), 200
        lp.save_thread, lp.restore_thread = stepper.GIL_RELEASE
        c.one_step(lp.st)
        lp.motors, lp.n_motors = ctypes.addressof(self.keep[0]), len(motor_idx)
        lp.pwm_min, lp.pwm_max = spec.pwm_min, spec.pwm_max
        lp.fill = ctypes.cast(fl.fmulink_fill, c_void_p).value
        lp.pieces, lp.lens = ctypes.addressof(reply.ptrs), ctypes.addressof(reply.lens)
        lp.d2s, lp.pfree = floats.PY_FLOAT_REPR
        self.keep.append(reply)
        lp.state, lp.n_state = ctypes.addressof(self.keep[1]), len(state_idx)
        lp.values, lp.reply, lp.reply_cap = self.keep[2].ctypes.data, ctypes.addressof(self.keep[3]), reply.cap
        session.stepping, session.stepping_reason = "compiled", None

    def serve(self, count: int, addr) -> tuple[int, tuple] | None:
        """Answer from frame ``count`` (the packet just taken from ``addr``: its reply goes first) to the stop
        time; returns (count, sender) of a restart's first packet, None when the session is done."""
        lp, server = self.lp, self.server
        lp.last_count = count
        sock = server.sock
        sock.settimeout(None)  # blocking, with a receive timeout the C loop's recvfrom returns on
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", 0, lp.timeout_ms * 1000))
        host, port = addr[:2]
        sa = socket.inet_aton(host)
        sockaddr_in = socket.AF_INET.to_bytes(2, sys.byteorder) + port.to_bytes(2, "big") + sa + bytes(8)
        ctypes.memmove(ctypes.addressof(lp) + _Loop.addr.offset, sockaddr_in, len(sockaddr_in))
        lp.addr_len = len(sockaddr_in)
        self._check(self.reply_c(lp))
        self._check(self.send_c(lp))
        quiet = Quiet(server.clock, lp.timeout_ms / 1000)
        try:
            while True:
                rc = self.serve_c(lp)
                self.c.returned_from(lp.st, failed=rc == FAILED)
                if rc in (DONE, FAILED):  # FAILED and not raised: a termination request ended the run
                    if rc == FAILED:
                        server._send(server._reply(self.s), self._sender())
                    return None
                if rc == PACKET:  # not a servo packet, or a restart's first one
                    fields = server.take(bytes(lp.packet[:min(lp.packet_len, 80)]), lp.packet_len, self._sender())
                    if fields is not None:
                        return fields[2], self._sender()
                    continue
                if rc == TIMEOUT:
                    server.silent(self.s, quiet.seconds(lp.frames + lp.resent))
                    continue
                self._check(rc)
                server.ending()  # (a block's end: the run may end here)
        finally:
            if lp.st.n_rows:  # interrupted (Ctrl-C, SIGTERM) on the way out of the C loop: its rows are kept
                self.c.returned_from(lp.st, failed=False, quiet=True)
            st = server.stats
            st.frames += lp.frames
            st.replies += lp.replies
            st.resent += lp.resent
            st.lost += lp.lost
            st.pwm_out_of_range += lp.pwm_out_of_range
            lp.frames = lp.replies = lp.resent = lp.lost = lp.pwm_out_of_range = 0

    def _sender(self) -> tuple[str, int]:
        a = bytes(self.lp.addr[:8])
        return socket.inet_ntoa(a[4:8]), int.from_bytes(a[2:4], "big")

    def _check(self, rc: int) -> None:
        if rc == NOT_FINITE:
            self.server._reply(self.s)  # raises, naming the values
        if rc == IO_ERROR:
            raise LinkError(f"{self.server.url}: send or receive failed: {os.strerror(self.lp.err)}")
