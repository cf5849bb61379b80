"""ArduPilot's JSON physics backend: a plant FMU as the simulator of ``arducopter --model JSON``.

The protocol (ArduPilot ``libraries/SITL/SIM_JSON.cpp``): the physics listens on UDP (9002) and
answers the sender. Every physics frame ArduPilot sends one servo packet, little-endian
``<HHI16H`` (40 bytes: magic 18458, frame_rate in Hz, frame_count, pwm[16]) or ``<HHI32H``
(72 bytes, magic 29569, with SERVO_32_ENABLE), and waits for exactly one reply:
``"\\n" + JSON + "\\n"`` with ``timestamp`` (s, absolute physics time), ``imu`` {``gyro`` (rad/s,
body FRD), ``accel_body`` (m/s^2, specific force)}, ``position`` (m, NED from the origin),
``velocity`` (m/s, NED) and ``quaternion`` (w, x, y, z, body to NED). Its parser is strict: no space
after a colon. With no reply for 1 s ArduPilot sends the same frame again; when it restarts, its
frame_count starts again lower.

What this server does with each packet:
- a new frame_count (higher than the last): the plant steps once by 1/frame_rate (the run's step is
  taken from the first packet's frame_rate, rounded to the nanosecond) with the PWM of the mapped
  channels as motor commands (pwm_min..pwm_max -> 0..1, clamped; a PWM outside it is counted), then
  the state is sent; a gap in frame_count is counted (``lost``) and still one step;
- the same frame_count again: the last reply is sent again, the plant is not stepped (``resent``);
- a lower frame_count: ArduPilot restarted: the plant and the recording start again from the start
  time (``restarts``);
- a packet of another size or magic: counted (``bad_size``, ``bad_magic``) and logged, not answered.
The first packet is answered with the initial state. The run ends at the scenario's stop time, or
when ArduPilot stops (no packet for ``peer_timeout`` s): a normal end, ``ended_by`` the autopilot
(:mod:`.driver`); or when its owner sets ``end_requested`` (a flight whose stack has landed, its ArduPilot
kept running for the next flight: :mod:`bridge.firmware.kept`). The socket then serves that ArduPilot's
next run (:meth:`ArduPilotJson.next_flight`), which first carries the vehicle back to its start
(:meth:`ArduPilotJson.carry_back`: one clock, a motion its sensors agree with), then starts the plant again.
"""

from __future__ import annotations

import socket
import struct
import time
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from base.errors import FmulinkError, Interrupted, LinkError, SimulationError
from cosim.floats import Template
from cosim.master import Master, RunResult

from bridge.physics import json_loop
from bridge.physics.driver import AutopilotEnded, Server, FleetDriver, PhysicsDriver, serve_fleet, serving
from bridge.physics.json_loop import JsonLoop
from bridge.physics.spec import PhysicsSpec

MAGIC_16, MAGIC_32 = 18458, 29569
CARRY_S, CARRY_HOLD_S = 5.0, 30.0  # a kept ArduPilot's vehicle carried back to its start: s moving, s still after
GRAVITY = 9.80665
PACKET_16, PACKET_32 = struct.Struct("<HHI16H"), struct.Struct("<HHI32H")


@dataclass(frozen=True)
class ServoPacket:
    frame_rate: int
    frame_count: int
    pwm: tuple[int, ...]


def servo_fields(data: bytes) -> tuple | str:
    """(magic, frame_rate, frame_count, *pwm) of a servo packet, or the reason it is not one
    (``bad_size``, ``bad_magic``)."""
    n = len(data)
    if n == 40:  # PACKET_16.size
        fields = PACKET_16.unpack(data)
        return fields if fields[0] == MAGIC_16 else "bad_magic"
    if n == 72:  # PACKET_32.size
        fields = PACKET_32.unpack(data)
        return fields if fields[0] == MAGIC_32 else "bad_magic"
    return "bad_size"


def servo_packet(frame_rate: int, frame_count: int, pwm) -> bytes:
    """A 16-channel servo packet, as ArduPilot sends it."""
    pwm = list(pwm) + [0] * (16 - len(pwm))
    return PACKET_16.pack(MAGIC_16, frame_rate, frame_count & 0xFFFFFFFF, *pwm[:16])


# the JSON state ArduPilot's parser takes: compact (no space after ':'), one line between newlines;
# %r is a float's shortest round-trip form, which is valid JSON for the finite values a plant outputs
_REPLY = ('\n{"timestamp":%r,"imu":{"gyro":[%r,%r,%r],"accel_body":[%r,%r,%r]},"position":[%r,%r,%r],'
          '"velocity":[%r,%r,%r],"quaternion":[%r,%r,%r,%r]}\n')
_REPLY_PIECES = _REPLY.split("%r")  # the same text, for cosim.floats.Template
REPLY_ROLES = ("gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z", "x", "y", "z", "vx", "vy", "vz",
               "qw", "qx", "qy", "qz")  # the [physics] roles of the reply's values after the timestamp


@dataclass
class PhysicsStats:
    frames: int = 0  # steps taken
    replies: int = 0
    resent: int = 0
    lost: int = 0  # frame_count gaps
    restarts: int = 0
    bad_size: int = 0
    bad_magic: int = 0
    pwm_out_of_range: int = 0
    frame_rate: int = 0
    loop_s: float = 0.0
    reasons: dict = field(default_factory=dict)


class ArduPilotJson(Server):
    """The server (see the module docstring); ``spec`` maps the plant, ``log`` gets one line per event."""

    awaited, autopilot = "servo packet", "ArduPilot"  # (Server.silent)

    def __init__(self, spec: PhysicsSpec, host: str = "127.0.0.1", log=None, clock=time.monotonic):
        self.spec, self.log, self.clock = spec, log or (lambda s: None), clock
        self.stats = PhysicsStats()
        self.url = f"udpin://{host}:{spec.port}"
        try:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind((host, spec.port))
        except OSError as e:
            raise LinkError(f"{self.url}: cannot bind: {e.strerror or e}") from None
        self.port = self.sock.getsockname()[1]
        self.first: tuple[ServoPacket, tuple] | None = None
        self.end_requested: str | None = None  # set (from any thread): end the run now, why (a kept autopilot's
        # flight ends with its mission, the firmware left waiting on its next servo packet's reply)
        self.last: tuple[float, np.ndarray] | None = None  # (timestamp, REPLY_ROLES values) of the last reply
        self.start_state: np.ndarray | None = None  # the REPLY_ROLES values the last run started from
        self.carried_s = 0.0  # the autopilot's time spent carrying the vehicle back before this run (next_flight)

    def next_flight(self, spec: PhysicsSpec, log=None) -> None:
        """Serve a kept ArduPilot's next flight (bridge.firmware.kept): its next servo packet is the first, its
        plant starts again from the start time (timestamps from 0: ArduPilot's physics reset, its clock going
        on), new counters."""
        self.spec, self.log = spec, log or (lambda s: None)
        self.first, self.end_requested = None, None
        self.stats = PhysicsStats()
        self.carried_s = 0.0

    def close(self) -> None:
        self.sock.close()

    def _recv(self, timeout: float):
        """(packet, sender) or None when nothing valid came within ``timeout`` s."""
        self.sock.settimeout(max(timeout, 1e-4))
        try:
            data, addr = self.sock.recvfrom(65536)
        except socket.timeout:
            return None
        except OSError as e:
            raise LinkError(f"{self.url}: receive failed: {e.strerror or e}") from None
        fields = self.take(data, len(data), addr)
        return None if fields is None else (ServoPacket(fields[1], fields[2], tuple(fields[3:])), addr)

    def _ignored(self, reason: str, size: int, addr) -> None:
        """Count a packet that is not a servo packet (the first three of a kind are logged)."""
        setattr(self.stats, reason, getattr(self.stats, reason) + 1)
        if getattr(self.stats, reason) <= 3:
            self.log(f"ignored a {size}-byte packet from {addr[0]}:{addr[1]} ({reason.replace('_', ' ')})")

    def wait(self, scenario):
        """Wait for ArduPilot; the scenario at its frame rate (the step is 1/frame_rate)."""
        rate = self.wait_first().frame_rate
        sim = scenario.simulation
        step = round(1e9 / rate)
        steps = max(1, -(-(sim.stop_ns - sim.start_ns) // step))
        return scenario.with_simulation(step_ns=step, stop_ns=sim.start_ns + steps * step)

    def wait_first(self) -> ServoPacket:
        """Block until the autopilot's first servo packet (``spec.wait`` s at most)."""
        deadline = self.clock() + self.spec.wait
        self.log(f"waiting for ArduPilot on {self.url} (arducopter --model JSON:127.0.0.1)")
        try:
            while self.first is None:
                left = deadline - self.clock()
                if left <= 0:
                    raise LinkError(f"{self.url}: no servo packet from ArduPilot within {self.spec.wait:g} s")
                why = self.peer_ended() if self.peer_ended is not None else None
                if why is not None:
                    raise LinkError(f"{self.url}: {why}, before its first servo packet")
                got = self._recv(min(left, 0.5))
                if got is not None:
                    if got[0].frame_rate <= 0:
                        self.stats.reasons["bad_rate"] = self.stats.reasons.get("bad_rate", 0) + 1
                        continue
                    self.first = got
        except KeyboardInterrupt:
            raise Interrupted("interrupted while waiting for ArduPilot") from None
        self.stats.frame_rate = self.first[0].frame_rate
        self.log(f"ArduPilot connected from {self.first[1][0]}:{self.first[1][1]} at {self.stats.frame_rate} Hz")
        return self.first[0]

    # -- serving ------------------------------------------------------------------------------------

    def _bind(self, master: Master, plant_name: str) -> None:
        plant = master.plants[plant_name]
        self.plant, self.master = plant, master
        self._motor_idx = [plant.inputs.index(n) for n in self.spec.motors]
        self._state = np.array([plant.outputs.index(self.spec.role(r)) for r in REPLY_ROLES])
        self._text = Template(_REPLY_PIECES)

    def _reply(self, session) -> bytes:
        """The JSON state after the last step (time from the run's start)."""
        x = self._text.values
        x[0] = (session.t_ns - self.master.start_ns) / 1e9
        x[1:] = self.plant.y[self._state]
        reply = self._text.fill()
        if reply is None:
            raise SimulationError(f"ardupilot json: the plant's state is not finite at t = {x[0]:g} s: "
                                  f"{dict(zip(REPLY_ROLES, x[1:].tolist()))}")
        return reply

    def _apply(self, fields: tuple) -> None:
        """The packet's PWM (``fields[3:]``, channels 1..) as the motor commands."""
        spec, u = self.spec, self.plant.u
        lo, hi, span = spec.pwm_min, spec.pwm_max, spec.pwm_max - spec.pwm_min
        for ch, i in enumerate(self._motor_idx, start=3):
            p = fields[ch] if ch < len(fields) else 0
            if p < lo or p > hi:
                self.stats.pwm_out_of_range += 1
                p = lo if p < lo else hi
            u[i] = (p - lo) / span

    def serve(self, master: Master, plant_name: str, observers) -> RunResult:
        """Answer servo packets until the master's stop time; raises (result attached) on a dead peer.

        The frames are served in C when the run allows it (:mod:`.json_loop`), else in Python
        (:meth:`_frames`); the summary's ``stepping`` says which. Either way each frame's reply is sent
        as soon as the plant has stepped and the step is recorded after it, while ArduPilot works on
        the reply: recording is off the lockstep's path."""
        if self.first is None:
            self.wait_first()
        session = master.start(observers)  # binds the plant's inputs and outputs
        self._bind(master, plant_name)
        pkt, addr = self.first
        count = pkt.frame_count
        t0 = self.clock()
        self.start_state = self.plant.y[self._state].copy()
        try:
            while True:
                self.ending()
                why = json_loop.refusal(session)
                if why is None:
                    frames = JsonLoop(self, session, self.plant, self._motor_idx, self._state, self._text).serve
                else:
                    session.stepping_reason = f"the frames are served in Python: {why}"
                    frames = partial(self._frames, session)
                restart = frames(count, addr)
                if restart is None:
                    break
                self.stats.restarts += 1  # ArduPilot restarted: so does the physics
                self.log(f"ArduPilot restarted (frame {restart[0]}): plant reset")
                (count, addr), _ = restart, session.finish(False)
                session = master.start(observers)
        except (KeyboardInterrupt, AutopilotEnded, FmulinkError) as e:
            return serving(session, e)
        finally:
            self.stats.loop_s = self.clock() - t0
            self.last = ((session.t_ns - master.start_ns) / 1e9, self.plant.y[self._state].copy())
        return session.finish(True)

    @staticmethod
    def carry_path(start: np.ndarray, end: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The REPLY_ROLES values at times ``t`` (s, an array) of carrying the vehicle level from ``start`` (where
        the last flight left it) to ``end`` (where the run starts): position and heading on a minimum-jerk path
        over :data:`CARRY_S`, then still; velocity, rates and specific force those of that motion, so the autopilot's
        estimator follows a move (no jump in position or heading for it to reject). One row per time."""
        T = CARRY_S
        u = np.clip(np.asarray(t, dtype=float) / T, 0.0, 1.0)
        s = u ** 3 * (10.0 - 15.0 * u + 6.0 * u ** 2)  # minimum jerk: at rest, unaccelerated at both ends
        ds = 30.0 * u ** 2 * (1.0 - u) ** 2 / T
        dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / T ** 2
        p0, p1 = start[6:9], end[6:9]
        yaw0 = 2.0 * np.arctan2(start[15], start[12])  # the heading of (qw, qz): level, about down
        dyaw = (2.0 * np.arctan2(end[15], end[12]) - yaw0 + np.pi) % (2.0 * np.pi) - np.pi
        yaw = yaw0 + s * dyaw
        a = np.outer(dds, p1 - p0)
        a[:, 2] -= GRAVITY  # specific force, NED
        c, sn = np.cos(yaw), np.sin(yaw)
        out = np.zeros((len(t), 16))
        out[:, 2] = dyaw * ds
        out[:, 3], out[:, 4], out[:, 5] = c * a[:, 0] + sn * a[:, 1], -sn * a[:, 0] + c * a[:, 1], a[:, 2]
        out[:, 6:9] = p0 + np.outer(s, p1 - p0)
        out[:, 9:12] = np.outer(ds, p1 - p0)
        out[:, 12], out[:, 15] = np.cos(yaw / 2.0), np.sin(yaw / 2.0)
        return out

    def carry_back(self, hold_s: float = CARRY_HOLD_S) -> None:
        """Before a kept ArduPilot's next flight (after :meth:`wait`): answer its frames with the vehicle carried
        back to where the last run started (:meth:`carry_path`, timestamps going on from the last run's), then
        ``hold_s`` still on the ground; the next frame is the run's first (answered with the plant's start, timestamp 0:
        ArduPilot's physics reset, its clock going on)."""
        if self.last is None or self.start_state is None:
            return
        t_last, start = self.last
        end = self.start_state
        pkt, addr = self.first
        count = pkt.frame_count
        try:
            count, addr = self._carry(count, addr, t_last, start, end, 1.0 / pkt.frame_rate, hold_s)
        except KeyboardInterrupt:
            raise Interrupted("interrupted while carrying the vehicle back to its start") from None
        except AutopilotEnded as e:
            raise LinkError(f"{self.url}: {e.reason}, while the vehicle was carried back to its start") from None
        self.first = (ServoPacket(pkt.frame_rate, count, pkt.pwm), addr)

    def _carry(self, count: int, addr, t_last: float, start: np.ndarray, end: np.ndarray, step: float,
               hold_s: float) -> tuple[int, tuple]:
        frames = int(round((CARRY_S + hold_s) / step))
        k = np.arange(1, frames + 1)
        rows = np.empty((frames, 17))
        rows[:, 0] = t_last + k * step
        rows[:, 1:] = self.carry_path(start, end, k * step)
        text = Template(_REPLY_PIECES)
        self.sock.settimeout(0.2)
        for row in rows:
            text.values[:] = row
            reply = text.fill()
            self._send(reply, addr)
            fields, addr = self._next_frame(count, reply)
            count = fields[2]
        self.carried_s = frames * step
        return count, addr

    def _next_frame(self, count: int, reply: bytes, session=None) -> tuple[tuple, tuple]:
        """(fields, sender) of the next servo packet that is not frame ``count`` again (a repeat is answered with
        ``reply``, the frame's own); the socket's timeout set by the caller, ``session`` the run it serves."""
        last_rx = self.clock()
        recv = self.sock.recvfrom
        while True:
            try:
                data, addr = recv(65536)
            except socket.timeout:
                self.silent(session, self.clock() - last_rx)
                continue
            except OSError as e:
                raise LinkError(f"{self.url}: receive failed: {e.strerror or e}") from None
            fields = self.take(data, len(data), addr)
            if fields is None:
                continue
            if fields[2] == count:
                last_rx = self.clock()
                self.stats.resent += 1
                self._send(reply, addr)
                continue
            return fields, addr

    def ending(self) -> None:
        """Raise :class:`AutopilotEnded` once :attr:`end_requested` says the run ends (checked between blocks)."""
        if self.end_requested is not None:
            raise AutopilotEnded(self.end_requested)

    def _frames(self, session, last_count: int, addr) -> tuple[int, tuple] | None:
        """The Python frame loop, as :meth:`JsonLoop.serve`: from frame ``last_count`` (just taken from
        ``addr``: its reply goes first) to the stop time; (count, sender) of a restart's first packet,
        or None when the session is done."""
        reply = self._reply(session)
        self._send(reply, addr)
        stats = self.stats
        self.sock.settimeout(0.2)
        while not session.done:
            fields, addr = self._next_frame(last_count, reply, session)
            count = fields[2]
            if count < last_count:
                return count, addr
            stats.lost += count - last_count - 1
            last_count = count
            self._apply(fields)
            session.advance()
            stats.frames += 1
            reply = self._reply(session)
            self._send(reply, addr)
            session.sample()
            if self.end_requested is not None:
                self.ending()
        return None

    def take(self, data: bytes, size: int, addr) -> tuple | None:
        """The fields of a servo packet (``size``: the datagram's length, ``data`` its start), or None for
        anything else (counted, and the first three of a kind logged)."""
        fields = servo_fields(data) if size == len(data) else "bad_size"
        if isinstance(fields, str):
            self._ignored(fields, size, addr)
            return None
        return fields

    def _send(self, data: bytes, addr) -> None:
        try:
            self.sock.sendto(data, addr)
        except OSError as e:
            raise LinkError(f"{self.url}: send to {addr[0]}:{addr[1]} failed: {e.strerror or e}") from None
        self.stats.replies += 1


class ArduPilotDriver(PhysicsDriver):
    """``fmulink physics --autopilot ardupilot``."""

    server_class = ArduPilotJson
    label = "ardupilot-json udpin://{host}:{port}"


class JsonFleet:
    """Several ArduPilot instances on one master, one clock: each ``servers[i]`` (its own socket, on its own
    port) serves plant ``plants[i]``; a step is taken once every instance has sent its next servo packet
    (each waits for its reply, so the instances run in lockstep with one another), then every instance
    gets its reply. Frames are served in Python (one select over the sockets)."""

    def __init__(self, servers: list, names: list[str] | None = None, log=None, clock=time.monotonic):
        self.servers, self.log, self.clock = servers, log or (lambda s: None), clock
        self.names = names or [str(i) for i in range(len(servers))]
        rates = {s.first[0].frame_rate for s in servers}
        if len(rates) != 1:
            raise LinkError(f"the ArduPilot instances run at different frame rates ({sorted(rates)} Hz): a fleet "
                            "steps them on one clock")

    def serve(self, master: Master, plants: list[str], observers) -> RunResult:
        import select

        servers = self.servers
        session = master.start(observers)
        session.stepping_reason = "the frames of a fleet are served in Python (one select over its instances)"
        for s, name in zip(servers, plants):
            s._bind(master, name)
        last = [s.first[0].frame_count for s in servers]
        addrs = [s.first[1] for s in servers]
        replies = [s._reply(session) for s in servers]
        for s, r, a in zip(servers, replies, addrs):
            s._send(r, a)
        socks = {s.sock.fileno(): i for i, s in enumerate(servers)}
        heard = [self.clock()] * len(servers)

        def steps():
            while not session.done:
                waiting = set(range(len(servers)))
                while waiting:
                    ready, _, _ = select.select([servers[i].sock for i in waiting], [], [], 0.2)
                    now = self.clock()
                    if not ready:  # the longest silent: it says why it stopped
                        i = min(waiting, key=lambda j: heard[j])
                        try:
                            servers[i].silent(session, now - heard[i])
                        except AutopilotEnded as e:
                            raise e.of(self.names[i]) from None
                        continue
                    for sock in ready:
                        i = socks[sock.fileno()]
                        s = servers[i]
                        data, addr = sock.recvfrom(65536)
                        fields = s.take(data, len(data), addr)
                        if fields is None:
                            continue
                        heard[i], addrs[i] = now, addr
                        count = fields[2]
                        if count == last[i]:
                            s.stats.resent += 1
                            s._send(replies[i], addr)
                            continue
                        if count < last[i]:
                            raise LinkError(f"{s.url}: ArduPilot instance {i} restarted (frame {count}): a fleet "
                                            "does not restart one vehicle")
                        s.stats.lost += count - last[i] - 1
                        last[i] = count
                        s._apply(fields)
                        waiting.discard(i)
                session.advance()
                for i, s in enumerate(servers):
                    s.stats.frames += 1
                    replies[i] = s._reply(session)
                    s._send(replies[i], addrs[i])
                session.sample()

        return serve_fleet(session, servers, self.clock, steps)


class JsonFleetDriver(FleetDriver):
    """A ``[fleet]`` of ArduPilot instances on fmulink's physics (:class:`JsonFleet`, JSON on ``ports[i]``)."""

    server_class = ArduPilotJson
    fleet_class = JsonFleet
    label = "ardupilot-json fleet udpin://{host}:{ports}"

    def wait(self, scenario):
        for s in self.servers:
            s.wait_first()
        return self.servers[0].wait(scenario)  # the step is 1 / the (common) frame rate
