"""PX4's simulator interface: a plant FMU as the physics of PX4 SITL's ``simulator_mavlink`` module.

PX4 (``PX4_SIM_MODEL=none_iris``, any airframe that runs ``simulator_mavlink``) connects as a TCP
client to the simulator on 127.0.0.1:4560 + instance and exchanges MAVLink (PX4
``src/modules/simulation/simulator_mavlink``):

- to PX4, every step: HIL_SENSOR (id 0; body FRD accelerometer m/s^2, gyroscope rad/s, magnetometer
  gauss, absolute pressure hPa, pressure altitude m, temperature degC), whose ``fields_updated`` bits
  say which sensors have a new sample this step (accel 0x7, gyro 0x38, mag 0x1C0, baro 0x1A00);
  its ``time_usec`` is the time PX4 runs on (lockstep: PX4's clock is set from it). HIL_GPS (fix 3,
  lat/lon 1e7 deg, alt mm, velocities cm/s) at the plant's GPS rate, and HIL_STATE_QUATERNION (the
  ground truth) at the interval PX4 asks for (COMMAND_LONG 511, else every step);
- from PX4: HIL_ACTUATOR_CONTROLS (controls[i] in [0, 1] for motor i + 1; zero while disarmed),
  sent once PX4's mixer has run on the sensors.
Lockstep: once the first HIL_ACTUATOR_CONTROLS has come, each step waits for the controls answering
the previous HIL_SENSOR, then applies them and steps the plant by the scenario's step (4 ms: PX4's
IMU_INTEG_RATE 250 Hz), at ``[physics] speed`` times wall-clock time (1 by default, as PX4's own
simulators run with PX4_SIM_SPEED_FACTOR unset; 0: as fast as PX4 answers); until then (PX4
initialising) the plant steps at wall-clock pace with the motors off. The run ends at the scenario's
stop time, or when PX4 ends (it closes the connection, or sends no controls for ``peer_timeout`` s):
a normal end, ``ended_by`` the autopilot (:mod:`.driver`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from base.errors import FmulinkError, Interrupted, LinkClosed, LinkError
from cosim.master import Master, RunResult

from bridge.link.channel import MAV, Channel
from bridge.link.transports import open_link
from bridge.physics import hil_loop
from bridge.physics.driver import AutopilotEnded, Server, FleetDriver, PhysicsDriver, finished, serve_fleet, serving
from bridge.physics.hil_loop import HilLoop
from bridge.physics.spec import PhysicsSpec

ACCEL, GYRO, MAG, BARO = 0x7, 0x38, 0x1C0, 0x1A00
SIM_SYSTEM, SIM_COMPONENT = 1, 51  # the simulator's MAVLink identity (what jMAVSim and Gazebo use)


@dataclass
class HilStats:
    steps: int = 0
    hil_sensor: int = 0
    hil_gps: int = 0
    hil_state: int = 0
    controls: int = 0  # HIL_ACTUATOR_CONTROLS received
    free_steps: int = 0  # steps before PX4's first controls (wall-clock pace)
    loop_s: float = 0.0


class Px4Hil(Server):
    """The server (see the module docstring); ``spec.port`` is the TCP port PX4 connects to."""

    awaited, autopilot = "HIL_ACTUATOR_CONTROLS", "PX4"  # (Server.silent)

    def __init__(self, spec: PhysicsSpec, host: str = "127.0.0.1", log=None, clock=time.monotonic):
        self.spec, self.log, self.clock = spec, log or (lambda s: None), clock
        self.url = f"tcpin://{host}:{spec.port}"
        self.link = open_link(self.url)
        self.channel = Channel(self.link, SIM_SYSTEM, SIM_COMPONENT)
        self.stats = HilStats()
        self.state_interval_us = 0  # HIL_STATE_QUATERNION: every step until PX4 asks otherwise
        self._controls = None

    def close(self) -> None:
        self.channel.close()

    def wait(self, scenario):
        """Wait for PX4 to connect; the scenario runs as it is (PX4 takes the simulator's step)."""
        self.wait_connected()
        return scenario

    def wait_connected(self) -> None:
        """Block until PX4 connects and sends its HEARTBEAT (``spec.wait`` s at most)."""
        self.log(f"waiting for PX4 on {self.url} (PX4_SIM_MODEL=none_iris px4)")
        deadline = self.clock() + self.spec.wait
        try:
            while True:
                msgs = self.channel.recv(0.2)
                for m in msgs:
                    self._handle(m)
                if any(m.get_type() == "HEARTBEAT" for m in msgs):
                    self.log("PX4 connected")
                    return
                why = self.peer_ended() if self.peer_ended is not None else None
                if why is not None:
                    raise LinkError(f"{self.url}: {why}, before it connected")
                if self.clock() > deadline:
                    raise LinkError(f"{self.url}: PX4 did not connect within {self.spec.wait:g} s")
        except KeyboardInterrupt:
            raise Interrupted("interrupted while waiting for PX4") from None

    def _handle(self, m) -> None:
        kind = m.get_type()
        if kind == "HIL_ACTUATOR_CONTROLS":
            self._controls = m
            self.stats.controls += 1
        elif kind == "COMMAND_LONG" and m.command == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
            if int(m.param1) == MAV.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
                self.state_interval_us = max(0, int(m.param2))
            self.channel.send(self.channel.mav.command_ack_encode(m.command, MAV.MAV_RESULT_ACCEPTED, 0, 0,
                                                                  m.get_srcSystem(), m.get_srcComponent()))

    # -- serving ------------------------------------------------------------------------------------

    def _bind(self, master: Master, plant_name: str) -> None:
        plant = self.plant = master.plants[plant_name]
        self.master = master
        self._motor_idx = [plant.inputs.index(n) for n in self.spec.motors]
        roles = self.spec.roles()
        self._roles = {role: i for i, role in enumerate(roles)}
        self._y = [plant.outputs.index(self.spec.role(role)) for role in roles]
        self._counts = {k: -1.0 for k in ("imu_count", "mag_count", "baro_count", "gps_count")}
        self._last_state_us = None

    def _send_sensors(self, t_us: int) -> None:
        mav, index = self.channel.mav, self._roles
        values = self.plant.y[self._y].tolist()  # one read of every mapped output a step

        def v(role: str) -> float:
            return values[index[role]]

        fields = 0
        for count, bits in (("imu_count", ACCEL | GYRO), ("mag_count", MAG), ("baro_count", BARO)):
            if v(count) != self._counts[count]:
                self._counts[count] = v(count)
                fields |= bits
        pressure = v("baro_pressure")
        alt = 44330.0 * (1.0 - (pressure / 1013.25) ** 0.190263)  # the pressure altitude of the reading
        out = [mav.hil_sensor_encode(t_us, v("accel_x"), v("accel_y"), v("accel_z"), v("gyro_x"), v("gyro_y"),
                                     v("gyro_z"), v("mag_x"), v("mag_y"), v("mag_z"), pressure, 0.0, alt,
                                     v("baro_temp"), fields, 0)]
        self.stats.hil_sensor += 1
        if v("gps_count") != self._counts["gps_count"]:
            self._counts["gps_count"] = v("gps_count")
            vn, ve, vd = v("gps_vn"), v("gps_ve"), v("gps_vd")
            speed = math.hypot(vn, ve)
            cog = int(round(math.degrees(math.atan2(ve, vn)) % 360 * 100)) % 36000 if speed > 0.1 else 65535
            out.append(mav.hil_gps_encode(t_us, 3, int(round(v("gps_lat") * 1e7)), int(round(v("gps_lon") * 1e7)),
                                          int(round(v("gps_alt") * 1000)), 30, 40, int(round(speed * 100)),
                                          int(round(vn * 100)), int(round(ve * 100)), int(round(vd * 100)), cog, 10))
            self.stats.hil_gps += 1
        if self._last_state_us is None or t_us - self._last_state_us >= self.state_interval_us:
            self._last_state_us = t_us
            q = [v("qw"), v("qx"), v("qy"), v("qz")]
            out.append(mav.hil_state_quaternion_encode(
                t_us, q, v("p"), v("q"), v("r"), int(round(v("gps_lat") * 1e7)), int(round(v("gps_lon") * 1e7)),
                int(round(v("gps_alt") * 1000)), int(round(v("vx") * 100)), int(round(v("vy") * 100)),
                int(round(v("vz") * 100)), 0, 0, int(round(v("ax") / 9.80665 * 1000)),
                int(round(v("ay") / 9.80665 * 1000)), int(round(v("az") / 9.80665 * 1000))))
            self.stats.hil_state += 1
        self.channel.send_many(out)  # the step's messages in one write

    def serve(self, master: Master, plant_name: str, observers) -> RunResult:
        """Step in lockstep with PX4 until the master's stop time; raises (result attached) on a dead peer.

        Once PX4's controls flow, the steps run in C when the run allows it (:mod:`.hil_loop`), else
        here; the summary's ``stepping`` says which. Each step's sensors go out before the last step
        is recorded: recording is off the lockstep's path."""
        session = master.start(observers)
        self._bind(master, plant_name)
        step_us = master.step_ns // 1000
        t0 = self.clock()
        compiled, why = None, None
        self.pace = None  # (step, monotonic ns) lockstep started at, for spec.speed
        try:
            while not session.done:
                if self._controls is not None and self.pace is None:
                    self.pace = (session.k, time.monotonic_ns())
                if self._controls is not None and self.channel.mav.buf_len() == 0:
                    if compiled is None and why is None:
                        why = hil_loop.refusal(session, self)
                        compiled = HilLoop(self, session) if why is None else None
                        session.stepping_reason = None if why is None else f"the steps run in Python: {why}"
                    if compiled is not None:
                        if compiled.run():
                            break  # the session ended in C
                        self._step(session)  # handed back with this step's controls in hand
                        continue
                t_us = (session.t_ns - master.start_ns) // 1000 + step_us  # PX4 wants a clock that is > 0
                answered = self._controls
                if answered is not None:
                    self.wait_pace(session.k)
                self._send_sensors(t_us)
                session.sample()  # the last step recorded while PX4 runs on its sensors: off the lockstep's path
                if answered is None:  # PX4 is starting: no controls yet, the plant runs at wall-clock pace
                    due = t0 + (session.t_ns - master.start_ns) / 1e9
                    for m in self.channel.recv(max(0.0, due - self.clock())):
                        self._handle(m)
                    self.stats.free_steps += 1
                else:
                    self._controls = None
                    self.await_controls(session)
                self._step(session)
        except LinkClosed:
            return finished(session, "autopilot", "PX4 closed the simulator connection")
        except (KeyboardInterrupt, AutopilotEnded, FmulinkError) as e:
            return serving(session, e)
        finally:
            self.stats.loop_s = self.clock() - t0
        session.sample()
        return session.finish(True)

    def pace_ns(self) -> float:
        """Wall-clock nanoseconds per lockstep step at ``spec.speed`` (0: not paced)."""
        return self.master.step_ns / self.spec.speed if self.spec.speed > 0 else 0.0

    def wait_pace(self, k: int) -> None:
        """Hold step ``k``'s sensors until its wall-clock time at ``spec.speed``."""
        if self.spec.speed > 0:
            due = self.pace[1] + (k - self.pace[0]) * self.pace_ns()
            left = due - time.monotonic_ns()
            if left > 0:
                time.sleep(left / 1e9)

    def await_controls(self, session, waited: float = 0.0) -> None:
        """Read until HIL_ACTUATOR_CONTROLS come (lockstep), at most the peer timeout (``waited`` s of it
        already gone)."""
        deadline = self.clock() + self.spec.peer_timeout - waited
        while self._controls is None:  # lockstep: the controls answering this HIL_SENSOR
            self.silent(session, self.clock() - deadline + self.spec.peer_timeout)
            for m in self.channel.recv(0.05):
                self._handle(m)

    def _step(self, session) -> None:
        """The controls in hand (none yet: motors off) as the motor inputs, then one step."""
        self._apply()
        session.advance()

    def _apply(self) -> None:
        """The controls in hand (none yet: motors off) as the motor inputs of the coming step."""
        controls = self._controls.controls if self._controls is not None else ()
        u = self.plant.u
        for i, k in enumerate(self._motor_idx):
            u[k] = min(max(float(controls[i]), 0.0), 1.0) if i < len(controls) else 0.0
        self.stats.steps += 1


class Px4Fleet:
    """Several PX4 instances on one master, one clock: ``servers[i]`` (instance i's simulator connection,
    TCP 4560 + i) serves plant ``plants[i]``. Every step sends each instance its sensors; until every
    instance has sent its first controls (they boot at their own pace) the plants step at wall-clock pace
    with the motors of the silent ones off, as one PX4 starts (:class:`Px4Hil`); from then on a step is
    taken once every instance has answered its sensors (lockstep, paced at ``[physics] speed``). Frames
    are served in Python (one select over the connections). An instance that closes its connection or
    falls silent ends the run, naming it (``ended_by`` the autopilot: the flight says whether that was the
    mission's end)."""

    def __init__(self, servers: list[Px4Hil], names: list[str], log=None, clock=time.monotonic):
        self.servers, self.names, self.log, self.clock = servers, names, log or (lambda s: None), clock

    def _read(self, waiting: list[int], timeout: float) -> None:
        """What the connections of ``waiting`` have within ``timeout`` s, handled by their servers."""
        import select

        conns = {self.servers[i].link.conn: i for i in waiting if self.servers[i].link.conn is not None}
        ready, _, _ = select.select(list(conns), [], [], max(0.0, timeout))
        for conn in ready:
            i = conns[conn]
            try:
                for m in self.servers[i].channel.recv(0.0):
                    self.servers[i]._handle(m)
            except LinkClosed:
                raise AutopilotEnded("PX4 closed the simulator connection", self.names[i]) from None

    def serve(self, master: Master, plants: list[str], observers) -> RunResult:
        servers = self.servers
        session = master.start(observers)
        session.stepping_reason = "the steps of a PX4 fleet run in Python (one select over its instances)"
        for s, name in zip(servers, plants):
            s._bind(master, name)
        everyone = list(range(len(servers)))
        step_us = master.step_ns // 1000
        t0 = self.clock()
        lead = servers[0]  # the lockstep's pace (spec.speed) is the fleet's, kept on the first server
        lead.pace = None

        def steps():
            while not session.done:
                lockstep = all(s.stats.controls > 0 for s in servers)
                if lockstep and lead.pace is None:
                    lead.pace = (session.k, time.monotonic_ns())
                    self.log(f"every PX4 instance answers: lockstep from t = {session.t_ns / 1e9:g} s")
                if lockstep:
                    lead.wait_pace(session.k)
                t_us = (session.t_ns - master.start_ns) // 1000 + step_us
                for s in servers:
                    if lockstep:
                        s._controls = None  # the controls answering these sensors are the step's
                    s._send_sensors(t_us)
                session.sample()
                if not lockstep:  # booting: wall-clock pace, whatever comes is handled
                    due = t0 + (session.t_ns - master.start_ns) / 1e9
                    self._read(everyone, due - self.clock())
                    while self.clock() < due:
                        self._read(everyone, due - self.clock())
                    for s in servers:
                        s.stats.free_steps += 1
                else:
                    since = self.clock()
                    waiting = everyone
                    while waiting:
                        self._read(waiting, 0.05)
                        waiting = [i for i in waiting if servers[i]._controls is None]
                        for i in waiting[:1]:  # the longest silent first: each says why it stopped
                            try:
                                servers[i].silent(session, self.clock() - since)
                            except AutopilotEnded as e:
                                raise e.of(self.names[i]) from None
                for s in servers:
                    s._apply()
                session.advance()

        return serve_fleet(session, servers, self.clock, steps)


class Px4FleetDriver(FleetDriver):
    """A ``[fleet]`` of PX4 instances on fmulink's physics (:class:`Px4Fleet`, simulator_mavlink on ``ports[i]``)."""

    server_class = Px4Hil
    fleet_class = Px4Fleet
    label = "px4-hil fleet tcpin://{host}:{ports}"

    def wait(self, scenario):
        for s in self.servers:
            s.wait_connected()
        return scenario  # PX4 takes the simulator's step


class Px4Driver(PhysicsDriver):
    """``fmulink physics --autopilot px4``."""

    server_class = Px4Hil
    label = "px4-hil tcpin://{host}:{port}"
