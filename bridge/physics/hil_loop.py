"""PX4's simulator_mavlink lockstep served in C (``bridge/physics/native/hil_loop.c``).

:class:`bridge.physics.px4.Px4Hil` steps on this path once PX4's controls flow, when the run allows it
(the plants can take the master's compiled path, :func:`cosim.stepper.refusal`; no timed event; the
simulator link is plain TCP, unsigned and not logged): per step the C loop encodes HIL_SENSOR and
HIL_STATE_QUATERNION as pymavlink packs them, sends them in one write, reads the stream until
HIL_ACTUATOR_CONTROLS come, and steps the master through ``cosim/native/stepper.c``, with no Python
call. Python runs between blocks of recorded rows (after the step's sensors are out), for the steps
whose GPS sample is due (their messages, HIL_GPS among them, are the Python loop's own), for any bytes
that are not only controls frames (a HEARTBEAT, a COMMAND_LONG, a partial or bad frame: the channel's
pymavlink parser takes them), for the peer timeout and Ctrl-C, a closed connection, a failed FMU call.
"""

from __future__ import annotations

import ctypes
import os
import socket
import struct
from ctypes import POINTER, c_double, c_int64, c_uint8, c_void_p
from pathlib import Path

from base.errors import BuildError, LinkClosed, LinkError
from cosim import stepper

from bridge.physics.driver import Quiet

SOURCE = Path(__file__).parent / "native" / "hil_loop.c"
DONE, BLOCK, FAILED, GPS, BYTES, TIMEOUT, CLOSED, IO_ERROR = range(8)
AT_SENSORS, AT_WAIT, AT_STEP = range(3)
# hil_loop.c's outputs, in its order (the [physics] roles)
ROLES = ("accel_x", "accel_y", "accel_z", "gyro_x", "gyro_y", "gyro_z", "mag_x", "mag_y", "mag_z", "baro_pressure",
         "baro_temp", "qw", "qx", "qy", "qz", "p", "q", "r", "gps_lat", "gps_lon", "gps_alt", "vx", "vy", "vz", "ax",
         "ay", "az", "imu_count", "mag_count", "baro_count", "gps_count")
COUNTS = ("imu_count", "mag_count", "baro_count", "gps_count")
_LIB: list = []
_p = c_void_p


class _Loop(ctypes.Structure):  # hil_loop.c's Loop
    _fields_ = [
        ("st", stepper.OneStep), ("fd", c_int64), ("timeout_ms", c_int64), ("save_thread", _p),
        ("restore_thread", _p), ("motors", _p), ("n_motors", c_int64), ("y", _p), ("system", c_int64),
        ("component", c_int64), ("seq", c_int64), ("counts", c_double * 4), ("last_state_us", c_int64),
        ("state_interval_us", c_int64), ("controls", c_double * 16), ("pace_k0", c_int64), ("pace_t0_ns", c_int64),
        ("pace_ns", c_double), ("steps", c_int64), ("hil_sensor", c_int64),
        ("hil_state", c_int64), ("n_controls", c_int64), ("frames_sent", c_int64), ("buf", c_uint8 * 4096),
        ("buf_len", c_int64), ("err", c_int64)]


def library():
    """hil_loop.c, built on first use; loaded with the GIL kept (see the C file)."""
    if not _LIB:
        from fmus.build import shared_library

        lib = ctypes.PyDLL(str(shared_library(SOURCE, headers=(stepper.ONE_STEP_H,))))
        lib.fmulink_hil_serve.restype = ctypes.c_int
        lib.fmulink_hil_serve.argtypes = [POINTER(_Loop), ctypes.c_int]
        _LIB.append(lib)
    return _LIB[0]


def refusal(session, server) -> str | None:
    """Why the lockstep of ``session`` with ``server`` (a :class:`Px4Hil`) cannot run in C (None if it can)."""
    ch = server.channel
    if session.later:
        return "the scenario has timed events (their steps run in Python)"
    if ch.signed or ch.tlog is not None:
        return "the simulator link is signed or logged"
    if getattr(ch.link, "conn", None) is None:
        return "the simulator link is not a TCP connection"
    if why := stepper.refusal(session):
        return why
    try:
        library()
    except BuildError as e:
        return f"the compiled lockstep loop could not be built: {e}"
    return None



class HilLoop:
    """The lockstep of one session in C; ``server`` is the :class:`Px4Hil` (channel, spec, stats, state)."""

    def __init__(self, server, session):
        self.server, self.s = server, session
        self.c = c = stepper.CompiledLoop(session)
        plant, spec = server.plant, server.spec
        self.serve_c = library().fmulink_hil_serve
        self.keep = [stepper.addresses([(plant.u, plant.inputs.index(n)) for n in spec.motors]),
                     stepper.addresses([(plant.y, plant.outputs.index(spec.role(r))) for r in ROLES])]
        lp = self.lp = _Loop()
        lp.timeout_ms = 200
        lp.save_thread, lp.restore_thread = stepper.GIL_RELEASE
        c.one_step(lp.st)
        lp.motors, lp.n_motors = ctypes.addressof(self.keep[0]), len(spec.motors)
        lp.y = ctypes.addressof(self.keep[1])
        lp.system, lp.component = server.channel.mav.srcSystem, server.channel.mav.srcComponent
        session.stepping, session.stepping_reason = "compiled", None

    def run(self) -> bool:
        """Step from the session's current step (PX4's controls flowing) to the stop time: True; False
        when a step is handed back to Python with its controls in ``server._controls`` (bytes left in the
        channel's parser)."""
        server, lp = self.server, self.lp
        conn = server.channel.link.conn
        lp.fd = conn.fileno()
        conn.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", 0, lp.timeout_ms * 1000))
        at, quiet = AT_SENSORS, Quiet(server.clock, lp.timeout_ms / 1000)
        self.s.sample()  # the last step Python took, before the rows of the C loop
        try:
            while True:
                conn.settimeout(None)  # blocking (the link's own reads make it non-blocking), SO_RCVTIMEO bounds it
                self._to_c()
                rc = self.serve_c(lp, at)
                self._from_c()
                self.c.returned_from(lp.st, failed=rc == FAILED)
                if rc in (DONE, FAILED):  # FAILED and not raised: a termination request ended the run
                    return True
                if rc == BLOCK:
                    at = AT_WAIT
                elif rc == GPS:  # this step's messages as the Python loop sends them, HIL_GPS among them
                    t_us = (self.s.t_ns - self.s.master.start_ns) // 1000 + lp.st.step_ns // 1000
                    server._send_sensors(t_us)
                    at = AT_WAIT
                elif rc == BYTES:
                    taken, server._controls = lp.err, None
                    for m in server.channel.feed(bytes(lp.buf[:lp.buf_len])):
                        server._handle(m)
                    if server._controls is None and not taken:
                        server.await_controls(self.s)
                    if server._controls is not None:  # the later controls win, as in the Python loop
                        lp.controls[:] = [float(x) for x in server._controls.controls[:16]]
                    if server.channel.mav.buf_len():
                        if server._controls is None:
                            server._controls = _Controls(list(lp.controls))
                        return False
                    at = AT_STEP
                elif rc == TIMEOUT:  # no controls for the peer timeout: PX4 is gone, as in the Python loop
                    server.silent(self.s, quiet.seconds(server.stats.controls))
                    at = AT_WAIT
                elif rc == CLOSED:
                    server.channel.recv(0.0)  # the link sees it closed and says so
                    raise LinkClosed(f"{server.url}: the peer closed the connection")
                else:
                    raise LinkError(f"{server.url}: send or receive failed: {os.strerror(lp.err)}")
        finally:
            if lp.st.n_rows:  # interrupted (Ctrl-C, SIGTERM) on the way out of the C loop: its rows are kept
                self._from_c()
                self.c.returned_from(lp.st, failed=False, quiet=True)
            if server.channel.link.conn is not None:
                conn.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", 0, 0))

    def _to_c(self) -> None:
        """The MAVLink state Python may have moved (its own steps, acknowledgements) into the loop."""
        lp, server = self.lp, self.server
        lp.st.k = self.s.k
        lp.seq = server.channel.mav.seq
        lp.counts[:] = [server._counts[k] for k in COUNTS]
        lp.last_state_us = -1 if server._last_state_us is None else server._last_state_us
        lp.state_interval_us = server.state_interval_us
        (lp.pace_k0, lp.pace_t0_ns), lp.pace_ns = server.pace, server.pace_ns()

    def _from_c(self) -> None:
        lp, server = self.lp, self.server
        server.channel.mav.seq = lp.seq
        server._counts.update(zip(COUNTS, lp.counts))
        server._last_state_us = None if lp.last_state_us < 0 else lp.last_state_us
        st = server.stats
        st.steps += lp.steps
        st.hil_sensor += lp.hil_sensor
        st.hil_state += lp.hil_state
        st.controls += lp.n_controls
        server.channel.stats.sent += lp.frames_sent
        server.channel.stats.received += lp.n_controls
        lp.steps = lp.hil_sensor = lp.hil_state = lp.n_controls = lp.frames_sent = 0


class _Controls:
    """Controls the C loop took, in the shape of the message the Python loop keeps."""

    def __init__(self, controls):
        self.controls = controls
