"""The vehicle endpoint: any plant FMU as a MAVLink vehicle (SITL), PX4 or ArduPilot flavoured.

The vehicle wraps one plant of a :class:`cosim.master.Master` and steps it through a master
session, so recording, events and the integer clock are the master's. It speaks what a ground
station or SDK expects of an autopilot (MAVSDK, MAVProxy, QGroundControl):

- HEARTBEAT at 1 Hz (type, autopilot, base_mode with the armed flag, custom_mode decoded the PX4
  way, ``(main << 16) | (sub << 24)``, or the ArduCopter way, the mode number), SYS_STATUS with the
  sensors the plant really has marked present, enabled and healthy, SYSTEM_TIME, EXTENDED_SYS_STATE;
  AUTOPILOT_VERSION and HOME_POSITION on request.
- the parameter protocol: every FMU parameter is a MAVLink parameter (list, read by id or index,
  set; a set changes the FMU at once; a fixed parameter is refused by answering with the unchanged
  value and a STATUSTEXT, as the protocol prescribes).
- Validation: a frame addressed to another system or component is ignored (counted); a setpoint,
  actuator command or parameter value that is not finite, or outside the plant variable's declared
  min/max, is refused and never applied (counted; a STATUSTEXT says why, at most once a second; a
  parameter answers with its unchanged value), and a command whose parameters are not usable
  numbers is answered MAV_RESULT_DENIED.
- COMMAND_LONG / COMMAND_INT answered by COMMAND_ACK: ARM_DISARM, DO_SET_MODE (and SET_MODE),
  NAV_TAKEOFF / NAV_LAND / NAV_RETURN_TO_LAUNCH (uav profile), SET_MESSAGE_INTERVAL, REQUEST_MESSAGE,
  REQUEST_AUTOPILOT_CAPABILITIES, INJECT_FAILURE (:mod:`bridge.vehicle.failsafe`: GPS, battery, motor and
  link failures, and the failsafes they fire; a battery model); anything else gets
  MAV_RESULT_UNSUPPORTED, never silence.
- MAVLink FTP: every request is NAKed (FileNotFound), so ground stations fall back to the parameter
  protocol at once. PING and TIMESYNC are answered.

Profiles map the plant to messages (one mechanism: swapping the plant is swapping the FMU and its
mapping, the ``[vehicle]`` table of a scenario, :mod:`bridge.vehicle.spec`, :mod:`bridge.vehicle.mapping`):

- ``uav`` (a plant with the ``uav`` FMU's variables, or renamed by ``variables``): ATTITUDE,
  ATTITUDE_QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT (around ``home``), GPS_RAW_INT from the
  measured outputs; SET_POSITION_TARGET_LOCAL_NED with position, velocity, yaw and yaw-rate type
  masks (frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED) goes through the vehicle's own
  position loop (:class:`bridge.vehicle.position_loop.PlanarAutopilot`) to ``v_cmd``/``wz_cmd``, when armed and in offboard (PX4)
  or guided (ArduPilot) mode. The planar plant keeps a commanded altitude as a reported value.
- ``generic`` (any other plant): the chosen outputs go out in DEBUG_FLOAT_ARRAY (``name`` "fmulink",
  ``data[i]`` the i-th mapped output, the unused slots NaN) or NAMED_VALUE_FLOAT; HIL_ACTUATOR_CONTROLS (or SET_ACTUATOR_CONTROL_TARGET) ``controls[i]`` sets
  the i-th mapped input.

Time. Lockstep: the vehicle publishes the telemetry of step k stamped with t_k (``time_boot_ms`` or
``time_usec``, simulation time since start) and steps the plant exactly once when a command
stamped t_k arrives; a command with another stamp is a duplicate or stale and is ignored. If no
command comes within ``resend_timeout`` wall seconds, step k's telemetry is sent again (a lost frame
is re-requested, never skipped or applied twice); after ``peer_timeout`` seconds of silence the run
stops with an error. Real time: the plant steps at wall-clock pace with the latest command held;
with no command for ``failsafe_timeout`` seconds the vehicle holds (zero speed and turn rate, or zero
inputs), says so in a STATUSTEXT and the log, and resumes when commands return. When the run ends
the vehicle sends a HEARTBEAT with system_status MAV_STATE_POWEROFF.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from base.angles import wrap
from base.clock import sped_up
from base.errors import FmulinkError, LinkError, ScenarioError
from cosim.master import Master, RunResult, Session, interrupted

from bridge.link.channel import MAV, POSITION_MASK, Channel
from bridge.link.frames import Lean, fields, offset, warm
from bridge.vehicle.failsafe import Failsafes
from bridge.vehicle.mapping import ALTITUDE, UAV_VARIABLES, resolve_profile, vehicle_inputs, vehicle_telemetry
from bridge.link.modes import decode_mode, encode_mode, px4_custom_mode
from bridge.vehicle.position_loop import LIMIT, PlanarAutopilot, Setpoint
from bridge.vehicle.spec import VehicleSpec

NAN = float("nan")
FALL_SPEED = 8.0  # m/s: a vehicle whose motor failed comes down this fast


@dataclass(frozen=True)
class _VehicleParameter:
    """A parameter of the vehicle itself, not of its FMU, served like the FMU's."""

    name: str
    type: str = "Integer"
    variability: str = "tunable"
    causality: str = "parameter"
    min: str = "0"
    max: str = "1"


_FAILURE_EN = _VehicleParameter("SYS_FAILURE_EN")
_HAC_CONTROLS = offset(MAV.MAVLink_hil_actuator_controls_message, "controls")  # in a Lean view's values
_SETPOINT_ID = MAV.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED


@dataclass
class VehicleStats:
    steps: int = 0
    commands: int = 0
    stale_commands: int = 0
    resends: int = 0
    rejected_setpoints: int = 0  # not finite, out of range or in an unsupported frame: never applied
    rejected_commands: int = 0  # COMMAND_LONG/INT denied for unusable parameters
    rejected_params: int = 0  # PARAM_SET refused (fixed, not finite, out of range, unknown)
    foreign: int = 0  # frames addressed to another system or component, ignored
    failsafe_engaged: int = 0
    failsafe_steps: int = 0
    unsupported_commands: int = 0
    loop_s: float = 0.0  # wall time from the first frame to the end of the run
    stepping_s: float = 0.0  # wall time from the first step to the end (the stack's handshake left out)
    pacing_ms: dict | None = None  # real time: step lateness and period jitter (p50, p99, max), ms


class Vehicle:
    """One plant of ``master`` behind a MAVLink ``channel`` (see the module docstring)."""

    def __init__(self, master: Master, plant_name: str, channel: Channel, spec: VehicleSpec, *, lockstep: bool = True,
                 observers: Sequence = (), log: Callable[[str], None] | None = None, clock=None,
                 connect_timeout: float | None = None, fleet=None):
        self.master, self.channel, self.spec, self.lockstep = master, channel, spec, lockstep
        self.fleet = fleet  # a bridge.fleet.vehicles.Fleet steps the shared session once every vehicle has its command
        self._system, self._component = channel.mav.srcSystem, channel.mav.srcComponent  # whom commands address
        self.plant = master.plants[plant_name]
        self.plant_name = plant_name
        self.observers = list(observers)
        self.log = log or (lambda s: None)
        # the wall clock (real time: sped up by [vehicle] speed, its steps, streams and timeouts with it)
        self.clock = clock or (time.monotonic if lockstep else sped_up(spec.speed))
        self.connect_timeout = connect_timeout  # lockstep: s to wait for the first message (None: forever)
        self._heard = False
        self._last_refusal = -1e9  # wall time of the last refusal's STATUSTEXT
        self._step_walls = np.zeros(100_000)  # real time: the wall time of the last steps (a ring) ...
        self._lateness = np.zeros(100_000)  # ... and how late each was
        self._n_steps_wall = 0
        self._last_stale: int | None = None  # the stamp of the last command that answered no step
        self.flavour = spec.flavour
        self.profile = resolve_profile(spec, self.plant)
        self.inputs = vehicle_inputs(spec, self.plant)
        self.stats = VehicleStats()
        quantum = 1_000_000 if self.profile == "uav" else 1_000
        if lockstep and master.step_ns % quantum:
            unit = "1 ms (time_boot_ms)" if quantum == 1_000_000 else "1 us (time_usec)"
            raise ScenarioError(f"lockstep stamps steps in {unit}: the step {master.step_ns / 1e9} s is not a multiple")
        self.armed = self.profile != "uav"  # a generic plant takes commands without arming
        self.mode = "offboard" if self.profile != "uav" else "manual"
        self.z = 0.0  # the uav's reported altitude (NED z), a commanded value
        self.z_target = 0.0
        self._taking_off = False  # ardupilot: a NAV_TAKEOFF that has not reached its altitude yet
        self._grounded = False  # a cancelled takeoff: the vehicle stays on the ground
        self._disarm_at: float | None = None  # s from boot when the idle grounded vehicle disarms
        self.setpoint: Setpoint | None = None
        self.position_target: tuple[float, float] | None = None  # while a step's setpoint arrives: apply_inputs
        # would steer to this position with nothing else (see _position_setpoint)
        self.command_values = [0.0] * len(self.inputs)
        self.last_command_wall: float | None = None
        self.failsafe = False
        self.session: Session | None = None
        self.done = False
        self.intervals: dict[int, int] = {}  # msg id -> interval in us (real time streams)
        self.last_stream: dict[int, int] = {}
        self._frame: list | bytes = []  # what publish_frame sent last (resend_frame sends it again)
        self._frame_sent_wall = 0.0
        self._last_rx_wall = 0.0
        self._next_heartbeat_ns = 0
        self._boot_wall = self.clock()
        self._handlers: dict[int, Callable | None] = {}
        self._out_idx: dict[str, int] = {}  # output name -> index in plant.y
        self._first_step_wall: float | None = None
        self.failsafes = Failsafes.of(spec)
        self._moving = False  # the last setpoint taken moved something (not a lockstep keep-alive)
        self._z_slot: int | None = None  # a uav's altitude recorded at Session.signals[_z_slot] (attach)
        self._params = [v for v in self.plant.md.modelVariables if v.causality == "parameter"]
        self._params.append(_FAILURE_EN)  # the vehicle's own (PX4's name): failure injection allowed
        self._param_ids = {v.name[:16]: v for v in self._params}
        if lockstep:
            warm()  # its commands' datagrams read in one compiled pass (Channel._parse), from the first
        self._lockstep_uav = lockstep and self.profile == "uav"  # its setpoints: _position_setpoint first
        if self.profile == "uav":
            r = {role: spec.variables.get(role, var) for role, var in UAV_VARIABLES.items()}
            self.roles = r
            v_max = self._param_float("v_max", 1.5)
            wz_max = self._param_float("wz_max", 0.5)
            self.autopilot = PlanarAutopilot(v_max, wz_max, spec.kp_pos, spec.kp_yaw)
            if lockstep:  # a setpoint each step: read as values, no message object (frames.Lean)
                channel.lean([MAV.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED])
        else:
            self.telemetry_vars = vehicle_telemetry(spec, self.plant)
            if lockstep:  # a command each step: read as values, no message object (frames.Lean)
                channel.lean([MAV.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, MAV.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET])

    # -- helpers ------------------------------------------------------------------------------

    def _param_float(self, name: str, default: float) -> float:
        sv = self.master.start_values.get(self.plant_name, {})
        if name in sv:
            return float(sv[name])
        v = self.plant.variables.get(name)
        return float(v.start) if v is not None and v.start is not None else default

    def _y(self, name: str) -> float:
        i = self._out_idx.get(name)
        if i is None:
            i = self._out_idx[name] = self.plant.outputs.index(name)
        return float(self.plant.y[i])

    def _pose(self) -> tuple[float, float, float]:
        """The uav's x, y and heading (its ``x``, ``y`` and ``psi`` roles) the step starts from."""
        idx, y = self._pose_idx, self.plant.y
        return float(y[idx[0]]), float(y[idx[1]]), float(y[idx[2]])

    @property
    def mav(self):
        return self.channel.mav

    def boot_ms(self) -> int:
        """The vehicle's clock (time_boot_ms): the simulated time its plant has reached, in real time too, so
        that what it reports is consistent with itself (a real-time vehicle that fell behind the wall clock
        and catches up steps faster than the wall for a while, and its stamps say so)."""
        return self.boot_us() // 1000

    def boot_us(self) -> int:
        return (self.session.t_ns - self.master.start_ns) // 1_000 if self.session else 0

    def send(self, msg) -> None:
        self.channel.send(msg)

    def status(self, text: str, severity: int = 6) -> None:
        self.log(text)
        self.send(self.mav.statustext_encode(severity, text.encode()[:50]))

    # -- lifecycle ----------------------------------------------------------------------------

    def start(self) -> None:
        """Initialise the plant (a master session) and publish the first frame."""
        self.attach(self.master.start(self.observers))

    def attach(self, session: Session) -> None:
        """Serve ``session`` (this vehicle's own, or a fleet's) from its current step: the first frame."""
        self.session = session
        self._last_rx_wall = self._loop_start = self._last_step_wall = self.clock()
        self._input_idx = [self.plant.inputs.index(n) for n in self.inputs]
        self._input_bounds = [_range(self.plant.variables[n]) for n in self.inputs]
        if self.profile == "uav":
            self._pose_idx = [self.plant.outputs.index(self.roles[k]) for k in ("x", "y", "psi")]
            self._z_slot = session.signal(self.plant_name, ALTITUDE)  # None: not declared (Master.signals)
        if self.profile != "uav":
            self._telemetry_idx = [self.plant.outputs.index(n) for n in self.telemetry_vars]
            # unused slots are NaN ("no value"), not 0.0: pymavlink strips a MAVLink 2 payload's trailing
            # zero bytes one at a time in Python, which made a 4-value frame cost 24 us to pack against 7 us
            self._pad = [NAN] * (58 - len(self._telemetry_idx))
        self.heartbeat()
        self.publish_frame()

    def _pacing(self) -> dict | None:
        """Real time: how late each step was against its wall-clock due time, and how far each step
        period strayed from the step (the last ``len(self._step_walls)`` steps), in ms."""
        n = min(self._n_steps_wall, len(self._step_walls))
        if not self.lockstep and n > 2:
            late = np.sort(self._lateness[:n]) * 1e3
            walls = np.roll(self._step_walls, -(self._n_steps_wall % len(self._step_walls)))[-n:]
            jitter = np.sort(np.abs(np.diff(walls) - self.master.step_ns / 1e9)) * 1e3
            q = lambda a, p: round(float(a[min(len(a) - 1, int(p * len(a)))]), 3)  # noqa: E731
            return {"steps": n, "lateness": {"p50": q(late, 0.5), "p99": q(late, 0.99), "max": round(float(late[-1]), 3)},
                    "period_jitter": {"p50": q(jitter, 0.5), "p99": q(jitter, 0.99), "max": round(float(jitter[-1]), 3)}}
        return None

    def close(self, complete: bool, error: FmulinkError | None = None, finish: bool = True):
        """Say goodbye with a POWEROFF heartbeat (the stack ends on it, not after the recording's end: a big
        fleet's plot takes seconds), then end the session (observers told ``complete``; a fleet's vehicle leaves
        that to the fleet, ``finish=False``)."""
        self.stats.pacing_ms = self._pacing()
        try:
            self.send(self.mav.heartbeat_encode(*self._heartbeat_fields(MAV.MAV_STATE_POWEROFF)))
        except (LinkError, OSError):
            pass
        result = self.session.finish(complete, error) if self.session is not None and finish else None
        self.session = None
        return result

    def poll(self, timeout: float = 0.0, spin: float = 0.0) -> bool:
        """Handle what arrives within ``timeout`` s (polling ``spin`` s first, see Channel.recv) and step
        as the time mode says; False once done."""
        if self.done:
            return False
        return self.take(self.channel.recv(timeout, spin))

    def take(self, msgs: list) -> bool:
        """Handle ``msgs`` (what :meth:`poll` received, or a fleet's share of its shared link's) and step as
        the time mode says; False once done."""
        if self.done:
            return False
        now = self.clock()
        if msgs:
            self._last_rx_wall = now
            self._heard = True
            if len(msgs) == 1 and self._position_setpoint(msgs[0]):  # a lockstep step's one setpoint, taken
                msgs = ()
        for m in msgs:
            self.handle(m)
            if self.done:
                return False
        return self._timers(now)

    def took_position(self, now: float, px: float, py: float, pz: float) -> None:
        """:meth:`take` of the one message :meth:`_position_setpoint` takes, at ``now``, its checks made (by a
        fleet's lane, over many vehicles at once: bridge.fleet.lanes): position (px, py, pz)."""
        self._last_rx_wall = now
        self._heard = True
        self._take_position(px, py, pz)
        self._timers(now)

    def _timers(self, now: float) -> bool:
        """:meth:`take`'s closing part: in lockstep the frame sent again when unanswered (and a silent stack
        an error), in real time the step when due; False once done."""
        if self.lockstep:
            if now - self._frame_sent_wall > self.spec.resend_timeout:
                where = self.channel.link.url if self.fleet is None else f"{self.plant_name} on {self.channel.link.url}"
                if self._heard and now - self._last_step_wall > self.spec.peer_timeout and self._last_stale is not None:
                    raise LinkError(f"{where}: no command answers step {self.session.k} "
                                    f"(expected stamp {self._expected_stamp()}, the stack sends {self._last_stale}) "
                                    f"within {self.spec.peer_timeout:g} s")
                silent = now - self._last_rx_wall
                if self._heard and silent > self.spec.peer_timeout:
                    raise LinkError(f"{where}: no command for step {self.session.k} "
                                    f"(t = {self.session.t_ns / 1e9:g} s) within {self.spec.peer_timeout:g} s: "
                                    "the stack is gone")
                if not self._heard and self.connect_timeout is not None and silent > self.connect_timeout:
                    raise LinkError(f"{where}: no stack answered within {self.connect_timeout:g} s")
                self.stats.resends += 1
                self.resend_frame()
        else:
            self._realtime_tick(now)
        return not self.done

    # -- stepping -----------------------------------------------------------------------------

    def apply_inputs(self) -> None:
        """The plant's inputs for the next step, from the command in and the outputs it steps from."""
        u = self.plant.u
        idx = self._input_idx
        if self.profile == "uav":
            r = self.roles
            if self.failsafes.motor_failed:
                v, wz = 0.0, 0.0
            elif self.armed and self.mode == "offboard" and not self.failsafe and not self._grounded:
                v, wz = self.autopilot.command(self.setpoint, *self._pose())
            elif self.armed and self.mode == "rtl":  # home at the current altitude, then land
                home = Setpoint(position=(0.0, 0.0))
                x, y = self._y(r["x"]), self._y(r["y"])
                if math.hypot(x, y) < 0.5:
                    self.z_target = 0.0
                    self._set_mode("land")
                    v, wz = 0.0, 0.0
                else:
                    v, wz = self.autopilot.command(home, x, y, self._y(r["psi"]))
            else:
                v, wz = 0.0, 0.0  # disarmed, taking off, holding, landing: the planar vehicle stands still
            u[idx[0]], u[idx[1]] = v, wz
        elif self.failsafe or not self.armed:
            u[idx] = 0.0
        else:
            for i, c in zip(idx, self.command_values):
                u[i] = c

    def step(self) -> None:
        """This step's command is in: step the plant (in a fleet, once every vehicle's is)."""
        if self.fleet is not None:
            self.fleet.arrived(self)
            return
        self.before_step()
        self.session.advance()
        try:
            self.after_step()  # the frame goes out first: the observers record the step while the stack answers
        finally:
            self.session.sample()

    def before_step(self) -> None:
        self.stepping(self.clock())
        self.apply_inputs()

    def stepping(self, now: float) -> None:
        """The plant steps now (wall clock ``now``): the step's wall times (a fleet's vehicle has set its
        inputs already, when its command came: ``apply_inputs``)."""
        self._last_step_wall = now
        if self._first_step_wall is None:
            self._first_step_wall = now

    def after_step(self) -> None:
        self.settle()
        if not self.done:
            self.heartbeat()
        self.publish_frame()

    def settle(self) -> None:
        """After a step, before its frame: the vehicle's own state (altitude, failsafes, the run's end)."""
        self.stats.steps += 1
        if self.failsafe:
            self.stats.failsafe_steps += 1
        dt = self.master.step_ns / 1e9
        self._vertical(dt)
        self._failsafes(dt)
        if self._z_slot is not None:
            self.session.signals[self._z_slot] = self.z  # what its frame reports, recorded with the step
        if self.session.done:
            self.done = True
            self.stats.loop_s = self.clock() - self._loop_start
            self.stats.stepping_s = self.clock() - self._first_step_wall

    def _failsafes(self, dt: float) -> None:
        """The failsafes that fire after this step (bridge.vehicle.failsafe), each taken at once."""
        if self.profile != "uav":
            return
        offboard = self.mode == "offboard" and not self._taking_off
        stale = self.failsafe  # real time: no command for failsafe_timeout s
        for action, text in self.failsafes.tick(dt, self.armed, offboard, self._moving, self.lockstep, stale):
            self.status(text, MAV.MAV_SEVERITY_CRITICAL)
            self.log(text)
            self.stats.failsafe_engaged += 1
            if action == "hold":
                self._set_mode("hold")
            elif action == "land":
                self.z_target = 0.0
                self._set_mode("land")
            elif action == "rtl":
                self._set_mode("rtl")

    def _vertical(self, dt: float) -> None:
        if self.profile != "uav":
            return
        if self.failsafes.motor_failed and self.armed:  # it falls; on the ground, the motors stop
            self.z_target = 0.0
            self.z = min(0.0, self.z + FALL_SPEED * dt)
            if self.z >= 0.0:
                self.armed, self.setpoint = False, None
                self.status("Motor failure: crashed, disarmed", MAV.MAV_SEVERITY_CRITICAL)
            return
        dz = self.z_target - self.z
        self.z += max(-dt, min(dt, dz))  # 1 m/s climb and descent
        if self._taking_off and abs(self.z - self.z_target) < 1e-9:
            self._taking_off = False
        if self._disarm_at is not None and self.boot_us() / 1e6 >= self._disarm_at:
            self._disarm_at, self.armed, self.setpoint, self._grounded = None, False, None, False
            self.status("Disarming motors", 4)
        if self.mode == "takeoff" and abs(self.z - self.z_target) < 1e-9:
            self.mode = "hold"
        if self.mode == "land" and self.z >= -1e-9:
            self.z = 0.0
            self.mode = "hold"
            self.armed = False  # landed: disarm, as PX4 and ArduPilot do

    def _realtime_tick(self, now: float) -> None:
        s = self.session
        due = self._boot_wall + (s.t_ns - self.master.start_ns + self.master.step_ns) / 1e9
        if now < due:
            return
        i = self._n_steps_wall % len(self._step_walls)
        self._step_walls[i], self._lateness[i] = now, now - due
        self._n_steps_wall += 1
        stale = self.last_command_wall is None or now - self.last_command_wall > self.spec.failsafe_timeout
        if stale and not self.failsafe and self.last_command_wall is not None:
            self.failsafe = True
            self.stats.failsafe_engaged += 1
            self.status(f"failsafe: no command for {self.spec.failsafe_timeout:g} s, holding")
        elif not stale and self.failsafe:
            self.failsafe = False
            self.status("failsafe cleared: commands resumed")
        self.step()

    # -- publishing ---------------------------------------------------------------------------

    def _heartbeat_fields(self, state: int | None = None):
        if state is None:
            state = MAV.MAV_STATE_ACTIVE if self.armed else MAV.MAV_STATE_STANDBY
        base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        if self.mode == "offboard":
            base |= MAV.MAV_MODE_FLAG_GUIDED_ENABLED
        mav_type = MAV.MAV_TYPE_QUADROTOR if self.profile == "uav" else MAV.MAV_TYPE_GENERIC
        autopilot = MAV.MAV_AUTOPILOT_PX4 if self.flavour == "px4" else MAV.MAV_AUTOPILOT_ARDUPILOTMEGA
        return mav_type, autopilot, base, encode_mode(self.flavour, self.mode), state

    def heartbeat(self) -> None:
        """HEARTBEAT, SYS_STATUS, SYSTEM_TIME, EXTENDED_SYS_STATE once per second of the vehicle's (simulated) time."""
        t = self.session.t_ns
        if t < self._next_heartbeat_ns:
            return
        self.channel.send_rows(self.heartbeat_rows(t))  # packed without message objects, in one write

    def heartbeat_rows(self, t_ns: int) -> list[tuple]:
        """:meth:`heartbeat`'s messages, due at ``t_ns``, as frame rows (message class, the arguments of its
        ``*_encode``); the next are due a second later (a lockstep fleet packs many vehicles' at once:
        bridge.fleet.frames)."""
        self._next_heartbeat_ns = t_ns + 1_000_000_000
        rows = [(MAV.MAVLink_heartbeat_message, (*self._heartbeat_fields(), 3)), self._sys_status(),
                (MAV.MAVLink_system_time_message, (int(time.time() * 1e6), self.boot_ms()))]
        if self.profile == "uav":
            rows.append(self._extended_sys_state())
        return rows

    def _sys_status(self) -> tuple:
        """SYS_STATUS as a frame row (message class, arguments)."""
        sensors = 0
        if self.profile == "uav":
            # the plant measures position (GPS-like) and heading (a compass), and integrates rates
            sensors = (MAV.MAV_SYS_STATUS_SENSOR_GPS | MAV.MAV_SYS_STATUS_SENSOR_3D_MAG
                       | MAV.MAV_SYS_STATUS_SENSOR_3D_GYRO)
        # health is "no error": what is present works, and there is no fence, so no fence breach
        health = sensors | MAV.MAV_SYS_STATUS_GEOFENCE
        if not self.failsafes.gps_ok:
            health &= ~MAV.MAV_SYS_STATUS_SENSOR_GPS
        volts, left = self.failsafes.voltage(), self.failsafes.remaining()
        if left is None:
            return MAV.MAVLink_sys_status_message, (sensors, sensors, health, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0)
        return MAV.MAVLink_sys_status_message, (sensors, sensors, health, 0, int(round(volts * 1000)), -1, int(left),
                                                0, 0, 0, 0, 0, 0)

    def _extended_sys_state(self) -> tuple:
        landed = {True: MAV.MAV_LANDED_STATE_IN_AIR, False: MAV.MAV_LANDED_STATE_ON_GROUND}[self.z < -0.05]
        if self.mode == "takeoff":
            landed = MAV.MAV_LANDED_STATE_TAKEOFF
        elif self.mode == "land" and self.z < -0.05:
            landed = MAV.MAV_LANDED_STATE_LANDING
        return MAV.MAVLink_extended_sys_state_message, (MAV.MAV_VTOL_STATE_UNDEFINED, landed)

    def frame(self) -> list:
        """The telemetry of the current step, stamped with its time, as message objects."""
        return [cls(*args) for cls, args in self.frame_rows()]

    def frame_rows(self) -> list[tuple]:
        """:meth:`frame` as (message class, the arguments of its ``*_encode``): what Channel.send_rows packs
        without making the messages."""
        ms, us = self.boot_ms(), self.boot_us()
        if self.profile != "uav":
            y = self.plant.y
            values = [float(y[i]) for i in self._telemetry_idx]
            if self.spec.telemetry_message == "debug_float_array":
                return [(MAV.MAVLink_debug_float_array_message, (us, b"fmulink", 0, values + self._pad))]
            return [(MAV.MAVLink_named_value_float_message, (ms, n[:10].encode(), v))
                    for n, v in zip(self.telemetry_vars, values)]
        r = self.roles
        x, y, psi = self._y(r["x_meas"]), self._y(r["y_meas"]), self._y(r["psi_meas"])
        vx, vy, wz = self._y(r["vx"]), self._y(r["vy"]), self._y(r["wz"])
        yaw = wrap(psi)
        lat0, lon0, alt0 = self.spec.home
        lat = lat0 + math.degrees(x / 6378137.0)
        lon = lon0 + math.degrees(y / (6378137.0 * math.cos(math.radians(lat0))))
        alt = alt0 - self.z
        hdg = int(round(math.degrees(yaw) % 360 * 100)) % 36000
        speed = math.hypot(vx, vy)
        cog = int(round(math.degrees(math.atan2(vy, vx)) % 360 * 100)) % 36000 if speed > 0.05 else 65535
        ilat, ilon, ialt = int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000))
        gps = (us, 3, ilat, ilon, ialt, 100, 100, int(round(speed * 100)), cog, 10) if self.failsafes.gps_ok else \
            (us, 0, 0, 0, 0, 65535, 65535, 65535, 65535, 0)
        return [
            (MAV.MAVLink_attitude_message, (ms, 0.0, 0.0, yaw, 0.0, 0.0, wz)),
            (MAV.MAVLink_attitude_quaternion_message, (ms, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2), 0.0, 0.0,
                                                        wz)),
            (MAV.MAVLink_local_position_ned_message, (ms, x, y, self.z, vx, vy, 0.0)),
            (MAV.MAVLink_global_position_int_message, (ms, ilat, ilon, ialt, int(round(-self.z * 1000)),
                                                       int(round(vx * 100)), int(round(vy * 100)), 0, hdg)),
            (MAV.MAVLink_gps_raw_int_message, gps),
        ] + ([self._ekf_status()] if self.flavour == "ardupilot" else [])

    def _ekf_status(self) -> tuple:
        """ArduPilot's EKF_STATUS_REPORT (as a frame row): every estimate good once the vehicle is ready
        (``ready_after``)."""
        flags = 0x3FF if self.boot_us() / 1e6 >= self.spec.ready_after else 0
        return MAV.MAVLink_ekf_status_report_message, (flags, 0.01, 0.01, 0.01, 0.01, 0.0)

    def publish_frame(self) -> None:
        """This step's telemetry (:meth:`frame`)."""
        now = self.clock()
        if self.lockstep:
            self._frame = self.channel.send_rows(self.frame_rows())  # signed: messages, signed again when sent again
        else:
            frame = self.frame()
            period_us = int(1e6 / self.spec.rate_hz)
            t_us = self.boot_us()
            for m in frame:
                mid = m.get_msgId()
                interval = self.intervals.get(mid, period_us)
                if interval < 0:
                    continue
                if t_us - self.last_stream.get(mid, -(10**12)) >= interval:
                    self.last_stream[mid] = t_us
                    self.send(m)
        self._frame_sent_wall = now

    def framed(self, frames: bytes, count: int, now: float) -> None:
        """:meth:`publish_frame` of a lockstep fleet's batch (bridge.fleet.frames): this step's ``count``
        frames end to end, sent (and written to the tlog) with the fleet's at wall time ``now``."""
        self.channel.stats.sent += count
        self._frame = frames
        self._frame_sent_wall = now

    def resend_frame(self) -> None:
        if not self._heard:  # nobody answered yet: they may have missed the heartbeat too
            self.send(self.mav.heartbeat_encode(*self._heartbeat_fields()))
        self.channel.again(self._frame)  # the same frame again (a lost one is re-requested, never skipped)
        self._frame_sent_wall = self.clock()

    # -- receiving ------------------------------------------------------------------------------

    def handle(self, m) -> None:
        if self.failsafes.deaf and m.get_srcSystem() != self.mav.srcSystem:
            # the link to the ground is down: nothing it sends is heard; in lockstep its answer still
            # clocks the step (a simulation artefact, not a message), its content dropped
            if self.lockstep and m.get_type() in ("SET_POSITION_TARGET_LOCAL_NED", "HIL_ACTUATOR_CONTROLS",
                                                  "SET_ACTUATOR_CONTROL_TARGET"):
                stamp = m.time_boot_ms if hasattr(m, "time_boot_ms") else m.time_usec
                if self._accept_command(stamp):
                    self._moving = False
                    self.step()
            return
        try:
            handler = self._handlers[m.get_msgId()]
        except KeyError:
            handler = self._handlers[m.get_msgId()] = getattr(self, f"_on_{m.get_type().lower()}", None)
        if handler is not None:
            handler(m)

    def _for_me(self, m) -> bool:
        return self._addressed(getattr(m, "target_system", 0), getattr(m, "target_component", 0))

    def _addressed(self, ts: int, tc: int) -> bool:
        """Target system ``ts`` and component ``tc`` are this vehicle's (0: any); else counted as foreign."""
        if (ts == 0 or ts == self._system) and (tc == 0 or tc == self._component):
            return True
        self.stats.foreign += 1
        return False

    def _refuse(self, counter: str, text: str) -> None:
        """Count a refused frame; say why in a STATUSTEXT at most once a second (a flood stays a flood)."""
        setattr(self.stats, counter, getattr(self.stats, counter) + 1)
        now = self.clock()
        if now - self._last_refusal >= 1.0:
            self._last_refusal = now
            self.status(text[:50], 4)

    def _out_of_range(self, var, value: float) -> bool:
        """Not finite, or outside the FMU variable's declared min/max."""
        lo, hi = _range(var)
        return not (math.isfinite(value) and lo <= value <= hi)

    def _expected_stamp(self) -> int:
        s = self.session
        return (s.t_ns - self.master.start_ns) // (1_000_000 if self.profile == "uav" else 1_000)

    def _accept_command(self, stamp: int) -> bool:
        """Lockstep: True for the command answering the current step (others are counted, ignored)."""
        if not self.lockstep:
            self.last_command_wall = self.clock()
            return True
        if stamp != self._expected_stamp():
            self.stats.stale_commands += 1
            self._last_stale = stamp
            return False
        self._last_stale = None
        return True

    def _position_setpoint(self, m) -> bool:
        """:meth:`handle` of the setpoint a flying uav gets each lockstep step: a LOCAL_NED position target
        addressed to it, answering the current step, while nothing else is going on (no takeoff, no lost
        link). Taken as :meth:`_on_set_position_target_local_ned` takes it (``PlanarAutopilot.parse``'s
        branch for it, inline): True; anything else is left to :meth:`handle`: False."""
        if m.__class__ is not Lean or m.plan.msg_id != _SETPOINT_ID or not self._lockstep_uav:
            return False
        stamp, px, py, pz, _, _, _, _, _, _, _, _, mask, ts, tc, frame = m.values
        if (mask != POSITION_MASK or frame != 1 or ts != self._system or (tc != self._component and tc != 0)
                or stamp != self._expected_stamp() or not self.steady):
            return False
        if not (abs(px) <= LIMIT and abs(py) <= LIMIT and abs(pz) <= LIMIT):  # NaN and inf too: refused there
            return False
        self._take_position(px, py, pz)
        return True

    @property
    def steady(self) -> bool:
        """Nothing going on that a setpoint's handling must see (no takeoff, no lost link): the lane's."""
        return not (self._taking_off or self.failsafes.deaf)

    def _take_position(self, px: float, py: float, pz: float) -> None:
        """The setpoint :meth:`_position_setpoint` checked, taken (its state part)."""
        self._last_stale = None
        self.stats.commands += 1
        self._moving = True
        self.failsafes.link_back()
        self._fly(Setpoint(position=(px, py), z=pz))

    def _on_set_position_target_local_ned(self, m) -> None:
        values = fields(m)  # wire order (a lockstep vehicle reads its setpoints as frames.Lean views)
        if self.profile != "uav" or not self._addressed(values[13], values[14]):
            return
        sp = PlanarAutopilot.parse(values, self._pose)
        if sp is None:
            self._refuse("rejected_setpoints", "setpoint refused: frame, NaN or out of range")
            return
        if not self._accept_command(values[0]):
            return
        self.stats.commands += 1
        moves = sp.position is not None or sp.velocity is not None
        self._moving = moves or sp.yaw is not None or sp.yaw_rate is not None
        if self._moving:
            self.failsafes.link_back()
        if self._taking_off and moves and self.z > -0.05 and self.spec.takeoff_cancel:
            # ArduCopter: a setpoint before the copter left the ground replaces the takeoff; it stays down
            # and disarms disarm_delay later
            self._taking_off, self._grounded = False, True
            self.z_target = 0.0
            self._disarm_at = self.boot_us() / 1e6 + self.spec.disarm_delay
            self.log("takeoff cancelled by a setpoint on the ground")
        self._fly(sp)

    def _fly(self, sp: Setpoint) -> None:
        """A setpoint taken: flown from now on, its altitude the target; in lockstep it answers the step, taken
        now (a position alone, flown in offboard, is ``position_target`` while it is: apply_inputs' law of it
        alone, which a fleet computes for many at once, bridge.fleet.vehicles.FleetLaws)."""
        self.setpoint = sp
        offboard = self.mode == "offboard" and self.armed and not self._grounded
        if offboard and sp.z is not None and math.isfinite(sp.z):
            self.z_target = min(0.0, sp.z)
        if not self.lockstep:
            return
        if (offboard and sp.position is not None and sp.velocity is None and sp.yaw is None and sp.yaw_rate is None
                and not self.failsafe and not self.failsafes.motor_failed):
            self.position_target = sp.position
        self.step()
        self.position_target = None

    def _generic_command(self, stamp: int, controls) -> None:
        if self.profile == "uav":
            return
        values = controls[: len(self.inputs)]
        if not all(math.isfinite(c) and lo <= c <= hi for (lo, hi), c in zip(self._input_bounds, values)):
            self._refuse("rejected_setpoints", "command refused: NaN or out of the input's range")
            return
        if not self._accept_command(stamp):
            return
        self.stats.commands += 1
        self.command_values = values
        if self.lockstep:
            self.step()

    def _on_hil_actuator_controls(self, m) -> None:
        if self.spec.command_message == "hil_actuator_controls":
            if m.__class__ is Lean:  # lockstep: read as values (wire order: time_usec first)
                v = m.values
                self._generic_command(v[0], v[_HAC_CONTROLS:_HAC_CONTROLS + 16])
            else:
                self._generic_command(m.time_usec, m.controls)

    def _on_set_actuator_control_target(self, m) -> None:
        if self.spec.command_message == "set_actuator_control_target" and self._for_me(m):
            self._generic_command(m.time_usec, m.controls)

    # commands
    def _on_command_long(self, m) -> None:
        if self._for_me(m):
            self._command(m, m.command, [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7])

    def _on_command_int(self, m) -> None:
        if self._for_me(m):
            self._command(m, m.command, [m.param1, m.param2, m.param3, m.param4, m.x / 1e7, m.y / 1e7, m.z])

    def _ack(self, m, command: int, result: int) -> None:
        self.send(self.mav.command_ack_encode(command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))

    def _command(self, m, cmd: int, p: list[float]) -> None:
        A = MAV
        result = A.MAV_RESULT_UNSUPPORTED
        uav = self.profile == "uav"
        needed = _NEEDED_PARAMS.get(cmd, ())
        if any(not (math.isfinite(p[i]) and abs(p[i]) < 2**31) for i in needed):  # NaN means "unused" elsewhere
            self.stats.rejected_commands += 1
            self._ack(m, cmd, A.MAV_RESULT_DENIED)
            return
        if cmd == A.MAV_CMD_COMPONENT_ARM_DISARM:
            refusal = self._not_ready() if round(p[0]) else None
            if refusal is not None:  # as the firmware answers while it initialises
                result, text = refusal
                self._ack(m, cmd, result)
                self.status(text, 4)
                return
            self.armed = bool(round(p[0]))
            if not self.armed:
                self._grounded, self._disarm_at = False, None
                if uav:
                    self.setpoint = None
            result = A.MAV_RESULT_ACCEPTED
            self.log(f"{'armed' if self.armed else 'disarmed'}")
        elif cmd == A.MAV_CMD_DO_SET_MODE:
            mode = self._requested_mode(int(p[1]), int(p[2]) if math.isfinite(p[2]) and abs(p[2]) < 2**31 else 0)
            result = A.MAV_RESULT_ACCEPTED if mode else A.MAV_RESULT_DENIED
            if mode:
                self._set_mode(mode)
        elif cmd == A.MAV_CMD_NAV_TAKEOFF and uav:
            if not self.armed:
                result = A.MAV_RESULT_DENIED
            else:
                alt = p[6] if math.isfinite(p[6]) and p[6] > 0 else self.spec.takeoff_altitude
                self.z_target = -alt
                if self.flavour == "px4":
                    self._set_mode("takeoff")  # AUTO.TAKEOFF, then AUTO.LOITER at the altitude
                elif self.mode != "offboard":
                    result = A.MAV_RESULT_DENIED  # ArduCopter takes off in GUIDED only
                else:
                    self._taking_off = True
                result = result if result == A.MAV_RESULT_DENIED else A.MAV_RESULT_ACCEPTED
        elif cmd == A.MAV_CMD_NAV_LAND and uav:
            self.z_target = 0.0
            self._set_mode("land")
            result = A.MAV_RESULT_ACCEPTED
        elif cmd == A.MAV_CMD_NAV_RETURN_TO_LAUNCH and uav:
            result = A.MAV_RESULT_ACCEPTED if self.armed else A.MAV_RESULT_DENIED
            if self.armed:
                self._set_mode("rtl")
        elif cmd == A.MAV_CMD_INJECT_FAILURE:
            result, text = self.failsafes.inject(int(p[0]), int(p[1]))
            self._ack(m, cmd, result)
            if text:
                self.status(text, 4 if result == A.MAV_RESULT_DENIED else 6)
                self.log(text)
            return
        elif cmd == A.MAV_CMD_SET_MESSAGE_INTERVAL:
            if int(p[0]) in A.mavlink_map:  # a message this vehicle could send; anything else is refused
                self.intervals[int(p[0])] = int(p[1]) if int(p[1]) != 0 else int(1e6 / self.spec.rate_hz)
                result = A.MAV_RESULT_ACCEPTED
            else:
                result = A.MAV_RESULT_DENIED
        elif cmd in (A.MAV_CMD_REQUEST_MESSAGE, A.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            msg_id = int(p[0]) if cmd == A.MAV_CMD_REQUEST_MESSAGE else A.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            reply = self._requested(msg_id)
            result = A.MAV_RESULT_ACCEPTED if reply is not None else A.MAV_RESULT_UNSUPPORTED
            if reply is not None:  # acknowledged first, then sent, as PX4 does
                self._ack(m, cmd, result)
                self.send(reply)
                return
        if result == A.MAV_RESULT_UNSUPPORTED:
            self.stats.unsupported_commands += 1
        self._ack(m, cmd, result)

    def _not_ready(self) -> tuple[int, str] | None:
        """(result, STATUSTEXT) refusing an arm request while the vehicle initialises (``ready_after``)."""
        t = self.boot_us() / 1e6
        if t >= self.spec.ready_after:
            return None
        if self.flavour == "px4":
            return MAV.MAV_RESULT_TEMPORARILY_REJECTED, "Arming denied: Resolve system health failures first"
        text = "Arm: System not initialised" if t < self.spec.ready_after / 2 else "Arm: Need Position Estimate"
        return MAV.MAV_RESULT_FAILED, text

    def _requested_mode(self, custom: int, sub: int) -> str | None:
        if self.flavour == "px4":
            return decode_mode("px4", px4_custom_mode(custom, sub))
        return decode_mode("ardupilot", custom)

    def _set_mode(self, mode: str) -> None:
        if mode != self.mode:
            self.log(f"mode {self.mode} -> {mode}")
        self.mode = mode
        if mode == "hold":
            self.setpoint = None

    def _on_set_mode(self, m) -> None:
        if m.target_system in (0, self.mav.srcSystem):
            mode = decode_mode(self.flavour, m.custom_mode)
            if mode:
                self._set_mode(mode)

    def _requested(self, msg_id: int):
        """The message REQUEST_MESSAGE asks for, or None if this vehicle has no such message."""
        mav = self.mav
        if msg_id == MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                    | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | MAV.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)
            version = (1 << 24) | (16 << 16) if self.flavour == "px4" else (4 << 24) | (6 << 16)
            return mav.autopilot_version_encode(caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                                self.mav.srcSystem)
        if msg_id == MAV.MAVLINK_MSG_ID_HOME_POSITION and self.profile == "uav":
            lat, lon, alt = self.spec.home
            return mav.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.boot_us())
        if msg_id == MAV.MAVLINK_MSG_ID_SYS_STATUS:
            cls, args = self._sys_status()
            return cls(*args)
        if msg_id == MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE and self.profile == "uav":
            cls, args = self._extended_sys_state()
            return cls(*args)
        if msg_id == MAV.MAVLINK_MSG_ID_HEARTBEAT:
            return mav.heartbeat_encode(*self._heartbeat_fields())
        for f in self.frame():
            if f.get_msgId() == msg_id:
                return f
        return None

    # parameters
    def _param_value(self, v, index: int):
        value = float(self.failsafes.enabled) if v is _FAILURE_EN else self.plant.get(v.name)
        if v.type in ("Real", "Float64", "Float32"):
            ptype, fvalue = MAV.MAV_PARAM_TYPE_REAL32, float(value)
        else:
            ptype = MAV.MAV_PARAM_TYPE_INT32
            ival = int(value)
            # PX4 puts the integer's bytes in the float field; ArduPilot sends the value as a float
            fvalue = struct.unpack("<f", struct.pack("<i", ival))[0] if self.flavour == "px4" else float(ival)
        return self.mav.param_value_encode(v.name[:16].encode(), fvalue, ptype, len(self._params), index)

    def _on_param_request_list(self, m) -> None:
        if self._for_me(m):
            for i, v in enumerate(self._params):
                self.send(self._param_value(v, i))

    def _on_param_request_read(self, m) -> None:
        if not self._for_me(m):
            return
        if m.param_index >= 0:
            if m.param_index < len(self._params):
                self.send(self._param_value(self._params[m.param_index], m.param_index))
            return
        v = self._param_ids.get(_param_id(m.param_id))
        if v is not None:
            self.send(self._param_value(v, self._params.index(v)))

    def _on_param_set(self, m) -> None:
        if not self._for_me(m):
            return
        pid = _param_id(m.param_id)
        v = self._param_ids.get(pid)
        if v is None:
            self._refuse("rejected_params", f"param {pid}: no such parameter")
            return
        refusal = None
        value = m.param_value
        if v.type not in ("Real", "Float64", "Float32") and math.isfinite(value):
            value = (struct.unpack("<i", struct.pack("<f", value))[0] if self.flavour == "px4"
                     and m.param_type == MAV.MAV_PARAM_TYPE_INT32 else int(round(value)))
        if v.variability != "tunable":
            refusal = f"param {pid} is fixed: not changed"
        elif self._out_of_range(v, float(value)):
            refusal = f"param {pid}: {value} is NaN or out of range"
        else:
            try:
                if v is _FAILURE_EN:
                    self.failsafes.enabled = bool(value)
                else:
                    self.plant.set(v.name, value)
                self.log(f"param {v.name} = {value}")
            except FmulinkError as e:
                refusal = f"param {pid}: {e}"[:50]
        self.send(self._param_value(v, self._params.index(v)))  # the answer first: the (un)changed value
        if refusal:
            self._refuse("rejected_params", refusal)

    # FTP, ping, timesync
    def _on_file_transfer_protocol(self, m) -> None:
        if not self._for_me(m):
            return
        p = list(m.payload)
        seq = p[0] | (p[1] << 8)
        reply = [0] * 251
        reply[0], reply[1] = (seq + 1) & 0xFF, ((seq + 1) >> 8) & 0xFF
        reply[2] = p[2]  # session
        reply[3] = 129  # NAK
        reply[4] = 1  # size
        reply[5] = p[3]  # the request's opcode
        reply[12] = 10  # MAV_FTP_ERR_FILENOTFOUND
        self.send(self.mav.file_transfer_protocol_encode(0, m.get_srcSystem(), m.get_srcComponent(), reply))

    def _on_ping(self, m) -> None:
        if m.target_system == 0:
            self.send(self.mav.ping_encode(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()))

    def _on_timesync(self, m) -> None:
        if m.tc1 == 0:
            self.send(self.mav.timesync_encode(int(time.monotonic_ns()), m.ts1))


# the COMMAND_LONG parameters (0-based) a command cannot do without: NaN or inf there is refused
_NEEDED_PARAMS = {MAV.MAV_CMD_COMPONENT_ARM_DISARM: (0,), MAV.MAV_CMD_DO_SET_MODE: (0, 1),
                  MAV.MAV_CMD_INJECT_FAILURE: (0, 1),
                  MAV.MAV_CMD_SET_MESSAGE_INTERVAL: (0, 1), MAV.MAV_CMD_REQUEST_MESSAGE: (0,)}


def _range(var) -> tuple[float, float]:
    """An FMU variable's declared [min, max] (unbounded where it declares none)."""
    return _bound(var.min, -math.inf), _bound(var.max, math.inf)


def _bound(text, default: float) -> float:
    try:
        return float(text) if text is not None else default
    except (TypeError, ValueError):
        return default


def _param_id(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00")[0]


def served(side, loop: Callable[[], None]) -> RunResult:
    """``loop()`` serves the vehicle side ``side`` (a :class:`Vehicle`, or a fleet's vehicles: ``start``,
    ``poll``, ``close``, ``session``) until its run ends; then the side is closed and its run's result
    returned. An error, or the user's Ctrl-C (raised as :func:`cosim.master.interrupted`), closes it
    incomplete and carries that result (``e.result``) to :func:`cosim.run.execute`."""
    try:
        loop()
        return side.close(True)
    except FmulinkError as e:
        e.result = side.close(False, e)
        raise
    except KeyboardInterrupt:  # the user stopped it: what was flown recorded, marked incomplete
        e = interrupted(side.session)
        e.result = side.close(False, e)
        raise e from None


def fly(side, stacks, steady=None) -> RunResult:
    """The vehicle side ``side`` and the stack side ``stacks`` (``poll``) in this process, in lockstep, polled
    in turn until the run ends, then the stacks' goodbye heard (:func:`served`); ``steady``: a context the
    polling runs in (a fleet's :func:`bridge.fleet.polling.frozen`)."""
    from contextlib import nullcontext

    def loop():
        side.start()
        with steady or nullcontext():
            while side.poll(0.0) and stacks.poll(0.0):
                pass
        for _ in range(100):  # the goodbye heartbeat(s)
            if not stacks.poll(0.001):
                break

    return served(side, loop)
