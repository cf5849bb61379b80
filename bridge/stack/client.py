"""The controller stack as a MAVLink client: telemetry in, commands out, nothing shared with the vehicle.

The stack knows the vehicle only through MAVLink (and the scenario it was given, for its own
configuration). Its sequence, the same against fmulink's vehicle, PX4 SITL or ArduPilot SITL:

1. wait for a HEARTBEAT from the vehicle (system ``target_system``, autopilot != INVALID); in real
   time ask for LOCAL_POSITION_NED and ATTITUDE at 20 Hz (SET_MESSAGE_INTERVAL, 511);
2. uav profile, PX4: in real time stream the hold setpoint (SET_POSITION_TARGET_LOCAL_NED, frame
   LOCAL_NED = 1, position type mask 0x0DF8) for ``prestream`` seconds, as PX4 requires before
   offboard; then COMMAND_LONG ARM_DISARM (400, param1 = 1) and DO_SET_MODE (176, param1 = 129,
   param2 = 6 = OFFBOARD);
3. uav profile, ArduPilot: DO_SET_MODE (176, param1 = 1, param2 = 4 = GUIDED), ARM_DISARM (400,
   param1 = 1), NAV_TAKEOFF (22, param7 = altitude); every command is re-sent each
   ``command_retry`` s until its COMMAND_ACK, and a refusal stops the stack with an error;
4. answer every telemetry frame with a command (telemetry from another component than the
   vehicle's, or with a value that is not finite, is counted in ``rejected`` and ignored): the controller (``controllers.registry``, by the
   ``[stack] controller`` name) gets what its entry declares it needs: the telemetry as received,
   a state ([positions..., velocities...]), or, with an ``[estimator]`` table, the mean or the
   whole Gaussian of a filter of ``estimators`` run on the telemetry (predicting over the frame
   interval with the command it last sent). Its output goes back as declared: a position setpoint
   (SET_POSITION_TARGET_LOCAL_NED, LOCAL_NED, z = -altitude), a BODY_NED velocity setpoint (speed as
   vx, the turn rate as yaw_rate) or actuator controls (HIL_ACTUATOR_CONTROLS or
   SET_ACTUATOR_CONTROL_TARGET), stamped with the frame's time. In lockstep a frame is
   LOCAL_POSITION_NED + ATTITUDE with one stamp (uav) or one telemetry message (generic), and a
   frame seen twice (the vehicle re-requested it) is answered with the same command, so no step is
   computed twice; in real time every LOCAL_POSITION_NED is answered using the latest ATTITUDE;
5. stop when the vehicle's HEARTBEAT says MAV_STATE_POWEROFF (the run ended).
"""

from __future__ import annotations

import math
import struct
import time
from typing import Callable

import numpy as np

from base.angles import wrap
from base.errors import FmulinkError, ScenarioError
from controllers import registry as controllers
from cosim.verdicts.moments import FlightWatch, altitudes_of
from estimators.registry import make_filter

from bridge.link.channel import MAV, POSITION_MASK, Channel
from bridge.link.flight_log import BOOT_USEC_BELOW
from bridge.link.frames import Lean, offset, warm
from bridge.link.modes import autopilot_name, decode_mode, encode_mode
from bridge.stack.spec import FAILURE_UNITS, StackSpec
from bridge.vehicle.spec import VehicleSpec

_DEBUG_FLOAT_ARRAY = MAV.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY
# where a Lean view's values hold each telemetry message's stamp and values
_DFA_STAMP = offset(MAV.MAVLink_debug_float_array_message, "time_usec")
_DFA_DATA = offset(MAV.MAVLink_debug_float_array_message, "data")
_LPN_STAMP = offset(MAV.MAVLink_local_position_ned_message, "time_boot_ms")
_LPN_X = offset(MAV.MAVLink_local_position_ned_message, "x")  # then y, z
_ATT_STAMP = offset(MAV.MAVLink_attitude_message, "time_boot_ms")
_ATT_YAW = offset(MAV.MAVLink_attitude_message, "yaw")
_ATTITUDE_ID, _LPN_ID = MAV.MAVLINK_MSG_ID_ATTITUDE, MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_FRAME_MESSAGES = ("LOCAL_POSITION_NED", "ATTITUDE", "DEBUG_FLOAT_ARRAY", "NAMED_VALUE_FLOAT")  # a lockstep frame

_UNREAD_IN_LOCKSTEP = (MAV.MAVLINK_MSG_ID_SYS_STATUS, MAV.MAVLINK_MSG_ID_SYSTEM_TIME, MAV.MAVLINK_MSG_ID_GPS_RAW_INT,
                       MAV.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                       MAV.MAVLINK_MSG_ID_EKF_STATUS_REPORT, MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
# (GPS_RAW_INT and EKF_STATUS_REPORT tell a real-time stack the vehicle is ready; a lockstep one arms at once)

_SETPOINT = MAV.MAVLink_set_position_target_local_ned_message
_YAW_IGNORED = 0x0400  # SET_POSITION_TARGET_LOCAL_NED type_mask bit: yaw ignored (POSITION_MASK sets it)
READ_TRIES = 10  # PARAM_REQUEST_READs of a [stack] read_params name before it counts as missing
WRONG_SYSTEM_S = 5.0  # wall s of hearing only other systems' autopilots before discovery says so and ends
VELOCITY_YAW_RATE_MASK = 0x05E3  # z, vx, vy and yaw rate used


class Stack:
    """Estimator + controller behind a MAVLink ``channel`` (see the module docstring)."""

    def __init__(self, channel: Channel, spec: StackSpec, vehicle: VehicleSpec, *, profile: str,
                 telemetry: list[str] | None = None, n_inputs: int = 0, lockstep: bool = True,
                 log: Callable[[str], None] | None = None, clock=time.monotonic, slot: tuple[int, dict] | None = None,
                 origin: tuple[float, float] = (0.0, 0.0), name: str = ""):
        self.channel, self.spec, self.vspec, self.profile, self.lockstep = channel, spec, vehicle, profile, lockstep
        self.target = vehicle.system
        self.name = name  # a fleet's: the vehicle's name, in what the stack says of it
        self.telemetry = telemetry or []
        self.n_inputs = n_inputs
        self.log = log or (lambda s: None)
        self.clock = self._wall = clock
        # uav: where the vehicle's local frame starts in the frame its mission is written in (a firmware fleet:
        # each autopilot's origin is where it started); positions in are moved by it, setpoints out back
        self.origin = (float(origin[0]), float(origin[1]))
        self._boot_s: float | None = None  # the autopilot's latest time_boot_ms, s
        self._boot_origin = 0.0  # its time_boot_ms where the stack's clock was then (the first heard: no jump)
        self._track_boot = not lockstep and spec.clock == "autopilot"
        if self._track_boot:
            self._wall0 = clock()
            self.clock = self._autopilot_clock
        self._filter = self._entry = None
        law = controllers.CONTROLLERS[spec.controller]
        self._needs, self._output = law.needs, law.output
        if spec.estimator is not None:
            self._setup_filter(spec, law)
        elif law.needs in ("mean", "gaussian"):
            models = " or ".join(law.models) if law.models else "any"
            raise ScenarioError(f"stack.controller: {spec.controller!r} runs on a filter's estimate: add an "
                                f"[estimator] table (model {models})")
        if (profile == "uav") != (law.output in ("position", "velocity")):
            raise ScenarioError(f"stack.controller: {spec.controller!r} sends {law.output} commands, which the "
                                f"{profile} profile does not take")
        if law.needs == "state" and self._filter is None:
            missing = [s for s in spec.state if s not in self.telemetry]
            if missing or not spec.state:
                raise ScenarioError(f"stack.state: {missing or 'empty'}: the PD estimate needs telemetry variables "
                                    f"(telemetry: {', '.join(self.telemetry)})")
        context = controllers.Context(n_inputs, self._filter,
                                      self._entry.model_input if self._entry is not None else None,
                                      *(slot if slot is not None else ()))  # a fleet's: (index, shared dict)
        try:
            self.controller = controllers.build(spec.controller, spec.params, context)
        except ValueError as e:
            raise ScenarioError(f"stack: {e}") from None
        self._reference = spec.reference or None
        self._debug_array = profile == "generic" and vehicle.telemetry_message == "debug_float_array"
        self._n_telemetry = len(self.telemetry)
        # the telemetry a lockstep stack reads as values (frames.Lean): message id -> (its key in a frame, where
        # in the view's values its stamp is, where its values are); NAMED_VALUE_FLOAT's read by field name
        self._lean_telemetry = {}
        self._lockstep_uav = lockstep and profile == "uav"  # its frames: _frame_read first
        if lockstep and profile == "uav":
            self._lean_telemetry = {
                MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED: ("LOCAL_POSITION_NED", _LPN_STAMP, slice(_LPN_X, _LPN_X + 3)),
                MAV.MAVLINK_MSG_ID_ATTITUDE: ("ATTITUDE", _ATT_STAMP, slice(_ATT_YAW, _ATT_YAW + 1))}
            channel.skip(_UNREAD_IN_LOCKSTEP)  # what it never reads: checked and counted, not decoded
            channel.lean(self._lean_telemetry)
        elif lockstep:
            if self._debug_array:
                self._lean_telemetry = {_DEBUG_FLOAT_ARRAY: ("DEBUG_FLOAT_ARRAY", _DFA_STAMP,
                                                             slice(_DFA_DATA, _DFA_DATA + self._n_telemetry))}
            channel.lean([_DEBUG_FLOAT_ARRAY, MAV.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT])
        if lockstep:
            warm()  # its frames' datagrams read in one compiled pass (Channel._parse), from the first
        self._state_idx = [self.telemetry.index(s) for s in spec.state] if profile == "generic" and spec.state else []
        self._latest: dict[str, object] = {}
        self.phase = "discover"
        self.done = False
        self.answered: dict[int, object] = {}  # stamp -> what answered it (Channel.again sends it again)
        self.frames = 0
        self.rejected = 0  # telemetry from another component, or with values that are not finite: ignored
        self._pending: dict[int, dict] = {}
        self._want_ack: tuple[int, list[float]] | None = None
        self._ack_sent = 0.0
        self._prestream_until = None
        self._last_stream = 0.0
        self.position = (0.0, 0.0, 0.0)
        self.altitude = 0.0  # -z of the latest LOCAL_POSITION_NED
        self.status_text = ""  # the vehicle's latest STATUSTEXT
        self._arm_first: float | None = None
        self._arm_retry_at: float | None = None
        self._climb_t0: float | None = None
        self._offboard_seen = False
        self._progress: tuple | None = None  # (target, closest distance, vehicle time then)
        self._settle_from: tuple | None = None  # (vehicle time, x, y) since when it has held the last waypoint
        self._next_heartbeat = 0.0
        self._vehicle_s = 0.0  # the latest frame's time (lockstep: the clock the waits run on)
        self._gps_fix = 0  # GPS_RAW_INT fix_type
        self._ekf_flags = 0  # ArduPilot's EKF_STATUS_REPORT flags
        self._ready_t0: float | None = None
        self._clocked = sorted((ev for ev in spec.events if not ev.time.relative), key=lambda ev: ev.time.offset)
        self._next_event = 0  # those events timed by the vehicle's clock (in time order) not yet run, from this index
        self._timed = [ev for ev in spec.events if ev.time.relative]  # those timed by the flight, not yet run
        moments = [m for ev in spec.events for m in (ev.time, ev.until) if m is not None]
        self.flight = FlightWatch(*spec.mission(), altitudes_of(moments)) if any(m.relative for m in moments) else None
        self._flight_t = 0.0  # the vehicle's clock as its messages tell it (cosim.verdicts.moments: as a log reads it)
        self.event_log: list[dict] = []  # each event run: its time, what, and the autopilot's answer
        self._event_ack: dict[int, dict] = {}  # command -> its event_log entry awaiting a COMMAND_ACK
        self._event_param: dict[str, dict] = {}  # parameter -> its entry awaiting a PARAM_VALUE
        self._link_until: float | None = None  # the link to the vehicle is down until this vehicle time
        self._cut_clock_s = 0.0  # the vehicle time of the frames a cut dropped (when the cut ends)
        self.params_read: dict[str, float] = {}  # [stack] read_params as the autopilot answered them
        self._reads_left = {n: READ_TRIES for n in spec.read_params}  # names not answered yet: tries left
        self._sets_left = {n: READ_TRIES for n in spec.set_params}  # [stack] set_params not confirmed yet: tries left
        self.params_set: dict[str, float] = {}  # set_params as the autopilot confirmed them
        self._next_read = self._next_set = 0.0
        self._heard_wall: float | None = None  # wall clock of the vehicle's latest message (None: not heard yet)
        self._others: dict[int, float] = {}  # discovering: the other autopilots heard on the link, since when

    def _setup_filter(self, spec: StackSpec, law) -> None:
        """The [estimator]: a filter on the telemetry, predicting with the commands last sent."""
        e = spec.estimator
        if self.profile == "uav" and law.output != "velocity":
            raise ScenarioError("estimator: on the uav profile the stack's filter serves controller = \"guidance\" "
                                "(it predicts with the speed and turn-rate setpoints it sends); the other uav "
                                "controllers send position setpoints to the vehicle's own loop")
        if law.models and e.model not in law.models:
            raise ScenarioError(f"stack.controller: {spec.controller!r} needs the {' or '.join(law.models)} "
                                f"estimator model, got {e.model!r}")
        if self.profile == "uav":
            self.telemetry = ["x", "y", "psi"]  # LOCAL_POSITION_NED x, y and ATTITUDE yaw
        self._filter, self._entry = make_filter(e.filter, e.model, e.q, e.r, 1.0)
        missing = [n for n in self._entry.measured if n not in self.telemetry]
        if missing:
            raise ScenarioError(f"estimator: model {e.model!r} measures {', '.join(missing)}, which the vehicle's "
                                f"telemetry lacks (telemetry: {', '.join(self.telemetry)})")
        self._meas_idx = [self.telemetry.index(n) for n in self._entry.measured]
        self._pd_idx = list(self._entry.positions) + list(self._entry.velocities)
        self._est = None
        self._last_t = 0.0
        self._last_u = np.zeros(self._entry.inputs)
        self.estimates = 0

    def _estimate(self, t: float, measured):
        """Filter one frame: predict over [t_last, t] with the last command, update with the telemetry."""
        z = np.array([float(measured[i]) for i in self._meas_idx])
        f = self._filter
        if self._est is None:
            state = self._entry.prior(z)
        else:
            state = f.predict(self._est, self._entry.model_input(self._last_u, self._last_t, 0), t - self._last_t)
        a = self._entry.angle
        if a is not None:  # a reported heading is wrapped to (-pi, pi]: unwrap it against the prediction
            z[a] = state.mean[a] + wrap(z[a] - state.mean[a])
        self._est, _ = f.update(state, z)
        self._last_t = t
        self.estimates += 1
        if self._needs == "gaussian":
            return self._est
        return self._est.mean[self._pd_idx] if self._needs == "state" else self._est.mean

    @property
    def vehicle_time_s(self) -> float:
        """The vehicle's time in its latest telemetry frame [s] (0 before the first)."""
        return self._vehicle_s

    @property
    def mav(self):
        return self.channel.mav

    def _autopilot_clock(self) -> float:
        """Real time, ``clock = "autopilot"``: the autopilot's own time (the latest time_boot_ms it sent), so
        the waits, retries and heartbeats follow its speed-up; the wall clock since the stack started until
        it has sent one, and the autopilot's time on from there (one booted long before: bridge.firmware.kept)."""
        if self._boot_s is None:
            return self._wall() - self._wall0
        return self._boot_s - self._boot_origin

    def poll(self, timeout: float = 0.0, spin: float = 0.0) -> bool:
        """Handle what arrives within ``timeout`` s (polling ``spin`` s first); False once the vehicle
        has ended the run."""
        return self.take(self.channel.recv(timeout, spin))

    def take(self, msgs: list) -> bool:
        """Handle ``msgs`` (what :meth:`poll` received, or what a shared channel received for every stack on
        it: each hears its own vehicle only), then the timers; False once the vehicle has ended the run."""
        heard = bool(msgs)
        if heard:
            self._heard_wall = self._wall()
        if len(msgs) == 2 and self._lockstep_uav and self._frame_read(*msgs):  # a lockstep step's two, taken
            msgs = ()
        for m in msgs:
            self.handle(m)
            if self.done:
                return False
        if heard:  # the time spent on them is the stack's own (a filter compiled on its first frame), not the
            self._heard_wall = self._wall()  # vehicle's silence
        self._tick(self.clock())
        return not self.done

    def _command(self, cmd: int, params: list[float]) -> None:
        self._want_ack = (cmd, params)
        self._ack_sent = self.clock()
        self.channel.send(self.mav.command_long_encode(self.target, 1, cmd, 0, *params))

    def _tick(self, now: float) -> None:
        if self._heard_wall is not None and not self.done:
            silent = (self._wall() if self._track_boot else now) - self._heard_wall  # (lockstep: now is the wall's)
            if silent > self.vspec.peer_timeout:
                who = f"the vehicle {self.name} (system {self.target})" if self.name else f"the vehicle (system {self.target})"
                raise FmulinkError(f"{self.channel.link.url}: nothing from {who} for {self.vspec.peer_timeout:g} s "
                                   f"([vehicle] peer_timeout): it is gone (the stack was {self.phase}, at vehicle "
                                   f"time {self._vehicle_s:g} s)")
        if self._others and self.phase == "discover" and self._wall() - min(self._others.values()) > WRONG_SYSTEM_S:
            raise FmulinkError(f"{self.channel.link.url}: the autopilot heard here is system "
                               f"{', '.join(map(str, sorted(self._others)))}, not the stack's vehicle (system "
                               f"{self.target}: set [vehicle] system, or fmulink stack --system N)")
        if self._link_down():
            return  # nothing goes out while the link is cut
        if not self.lockstep and now >= self._next_heartbeat:  # a ground station says it is there
            self._next_heartbeat = now + 1.0
            self.channel.send(self.mav.heartbeat_encode(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0,
                                                        MAV.MAV_STATE_ACTIVE))
        if self._want_ack is not None and now - self._ack_sent > self.spec.command_retry:
            self._command(*self._want_ack)
        if self.phase != "discover" and now >= self._next_read and any(self._reads_left.values()):
            self._next_read = now + self.spec.command_retry
            for name, left in self._reads_left.items():
                if left:
                    self._reads_left[name] = left - 1
                    self.channel.send(self.mav.param_request_read_encode(self.target, 1, name.encode(), -1))
        if self.phase != "discover" and now >= self._next_set and self._sets_left:
            self._next_set = now + self.spec.command_retry
            for name, left in list(self._sets_left.items()):
                if not left:
                    raise FmulinkError(f"stack.set_params: the autopilot did not confirm {name} = "
                                       f"{self.spec.set_params[name]:g} (no PARAM_VALUE after {READ_TRIES} PARAM_SETs)")
                self._sets_left[name] = left - 1
                self.channel.send(self._param_set(name, self.spec.set_params[name]))
        waits = self._wait_clock()
        if self.phase == "arming" and self._arm_retry_at is not None and waits >= self._arm_retry_at:
            self._arm_retry_at = None
            self._command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, [1, 0, 0, 0, 0, 0, 0])
        if self.phase == "climbing" and waits - self._climb_t0 > self.spec.takeoff_timeout:
            raise FmulinkError(f"the vehicle made no progress toward the takeoff altitude: at {self.altitude:.2f} m "
                               f"of {self.spec.altitude:g} m after {self.spec.takeoff_timeout:g} s"
                               + (f" (last STATUSTEXT: {self.status_text})" if self.status_text else ""))
        if self.phase == "ready":
            if self._reports_ready():
                self.log("the vehicle reports a GPS fix and a position estimate: arming")
                self._after_ready()
            elif now - self._ready_t0 > self.spec.ready_timeout:
                raise FmulinkError(f"the vehicle reported no position estimate within {self.spec.ready_timeout:g} s "
                                   f"(GPS fix type {self._gps_fix}, EKF flags {self._ekf_flags:#x})"
                                   + (f"; last STATUSTEXT: {self.status_text}" if self.status_text else ""))
        px4_streaming = self.vspec.flavour != "ardupilot" and self.profile == "uav" and not self.lockstep
        if px4_streaming and self.phase in ("prestream", "arming", "mode") and now - self._last_stream > 0.05:
            # PX4 takes OFFBOARD only while a setpoint stream runs: keep it up until the mission's own
            self._last_stream = now
            self._send_setpoint(0, *self.position[:2])
        if self.phase == "prestream" and now >= self._prestream_until:
            self._begin_arming()

    def _reports_ready(self) -> bool:
        """What MAVSDK and DroneKit wait for before arming: a 3D GPS fix and, from ArduPilot, an EKF that
        uses it (EKF_STATUS_REPORT with a good absolute horizontal position)."""
        ekf_ok = self.vspec.flavour != "ardupilot" or self._ekf_flags & MAV.EKF_POS_HORIZ_ABS
        return self._gps_fix >= 3 and bool(ekf_ok) and not self._sets_left  # (and [stack] set_params confirmed)

    def _await_ready(self) -> None:
        """Real time: wait for the vehicle to report itself ready (:meth:`_reports_ready`), then arm."""
        self.phase = "ready"
        self._ready_t0 = self.clock()

    def _guided(self) -> None:
        self.phase = "mode"
        self._command(MAV.MAV_CMD_DO_SET_MODE, [MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                encode_mode("ardupilot", "offboard"), 0, 0, 0, 0, 0])

    def _after_ready(self) -> None:
        if self.vspec.flavour == "ardupilot":
            self._guided()
        else:
            self.phase = "prestream"
            self._prestream_until = self.clock() + self.spec.prestream

    def _wait_clock(self) -> float:
        """The clock the waits (arming retries, timeouts) run on: the vehicle's time in lockstep (its time
        only goes on when the stack answers), the wall clock in real time."""
        return self._vehicle_s if self.lockstep else self.clock()

    def _begin_arming(self) -> None:
        self.phase = "arming"
        self._arm_first = self._wait_clock()
        self._command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, [1, 0, 0, 0, 0, 0, 0])

    def _refused(self, m) -> None:
        """A command the vehicle did not accept: arming while it is not ready is asked again until
        ``ready_timeout``; anything else ends the stack with an error."""
        why = f" ({self.status_text})" if self.status_text else ""
        retry = (MAV.MAV_RESULT_TEMPORARILY_REJECTED, MAV.MAV_RESULT_DENIED, MAV.MAV_RESULT_FAILED,
                 MAV.MAV_RESULT_IN_PROGRESS)
        if m.command == MAV.MAV_CMD_COMPONENT_ARM_DISARM and m.result in retry:
            waited = self._wait_clock() - self._arm_first
            if waited > self.spec.ready_timeout:
                raise FmulinkError(f"the vehicle did not become ready to arm within {self.spec.ready_timeout:g} s: "
                                   f"COMMAND_ACK result {m.result}{why}")
            self._want_ack = None
            self._arm_retry_at = self._wait_clock() + self.spec.arm_retry
            self.log(f"arming refused (result {m.result}){why}: the vehicle is not ready, asking again in "
                     f"{self.spec.arm_retry:g} s")
            return
        raise FmulinkError(f"the vehicle refused command {m.command} (result {m.result}){why}")

    def _watch(self, m) -> None:
        """While taking off and flying: an unexpected disarm or a mode change away from offboard
        (GUIDED) ends the stack with an error."""
        mode = decode_mode(self.vspec.flavour, m.custom_mode)
        if mode == "offboard":
            self._offboard_seen = True
        armed = bool(m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
        if self.spec.on_failsafe == "follow" and (not armed or (self._offboard_seen and mode != "offboard")):
            self.log(f"the vehicle {'disarmed' if not armed else 'left offboard'} by itself ({autopilot_name(m)}"
                     + (f"; {self.status_text}" if self.status_text else "") + "): following it until it disarms")
            self.phase, self._want_ack = "landing", None
            return
        if not armed:
            raise FmulinkError(f"the vehicle disarmed while {self.phase}"
                               + (f" (last STATUSTEXT: {self.status_text})" if self.status_text else ""))
        if self._offboard_seen and mode != "offboard":
            name = "GUIDED" if self.vspec.flavour == "ardupilot" else "offboard"
            raise FmulinkError(f"the vehicle left {name} while {self.phase} (custom_mode {m.custom_mode}: "
                               f"{autopilot_name(m)})" + (f"; last STATUSTEXT: {self.status_text}" if self.status_text
                                                          else ""))

    def _settled(self, t: float, target) -> bool:
        """The vehicle has held the last waypoint ``target`` for ``settle_time`` s: within ``settle_distance`` m
        of it all along, and moved less than ``settle_speed`` m/s on average over that time (from its position
        then to its position now: a reported position's noise does not read as speed)."""
        x, y = self.position[0], self.position[1]
        if math.hypot(x - target[0], y - target[1]) > self.spec.settle_distance:
            self._settle_from = None
            return False
        if self._settle_from is None:
            self._settle_from = (t, x, y)
        t0, x0, y0 = self._settle_from
        if t - t0 < self.spec.settle_time - 1e-9:
            return False
        if self.spec.settle_time > 0 and math.hypot(x - x0, y - y0) / (t - t0) > self.spec.settle_speed:
            self._settle_from = (t, x, y)  # still moving: a new window from here
            return False
        return True

    def _land(self) -> None:
        self.phase = "landing"
        self.log("mission complete: landing")
        self._command(MAV.MAV_CMD_NAV_LAND, [0, 0, 0, 0, 0, 0, 0])

    def handle(self, m) -> None:
        if m.__class__ is Lean:  # a lockstep frame's telemetry, read as values (a frame's messages heard even
            read = self._lean_telemetry.get(m.plan.msg_id)  # while the link is cut: they clock the step)
            if read is not None:
                if m.src_system == self.target:
                    key, stamp_at, at = read
                    v = m.values
                    values = v[at]
                    if self._usable(m.src_component, values):
                        self._collect(v[stamp_at], key, values)
                return
        if m.get_srcSystem() != self.target:
            if self.phase == "discover" and m.get_type() == "HEARTBEAT" and m.autopilot != MAV.MAV_AUTOPILOT_INVALID:
                self._others.setdefault(m.get_srcSystem(), self._wall())  # another system's autopilot, heard
            return
        kind = m.get_type()
        if self._track_boot:
            boot = getattr(m, "time_boot_ms", None)
            if boot is not None:
                if self._boot_s is None:
                    self._boot_origin = boot / 1000.0 - (self._wall() - self._wall0)
                self._boot_s = boot / 1000.0
        if self._link_until is not None:  # a cut's end is timed by the clock of the frames it drops (the fault's
            heard = getattr(m, "time_boot_ms", None)  # own clock, not the stack's, which hears nothing meanwhile)
            if heard is not None:
                self._cut_clock_s = max(self._cut_clock_s, heard / 1000.0)
        if self.flight is not None:
            self._watch_flight(m, kind)
        if self._link_down() and not (self.lockstep and kind in _FRAME_MESSAGES):
            self._progress = None  # (the progress watch starts again once the link is back)
            return  # the link is cut: heard only what clocks a lockstep step
        if kind == "COMMAND_ACK" and m.command in self._event_ack:
            self._event_answer(self._event_ack.pop(m.command), m.result)
        elif kind == "PARAM_VALUE" and m.param_id.rstrip("\x00") in self._sets_left:
            name = m.param_id.rstrip("\x00")
            value = float(self._param_value(m))
            if np.float32(value) == np.float32(self.spec.set_params[name]):  # (an echo of another value: ask again)
                self.params_set[name] = value
                del self._sets_left[name]
        elif kind == "PARAM_VALUE" and m.param_id.rstrip("\x00") in self._reads_left:
            name = m.param_id.rstrip("\x00")
            self.params_read[name] = float(self._param_value(m))
            del self._reads_left[name]
        elif kind == "PARAM_VALUE" and self._event_param:
            entry = self._event_param.pop(m.param_id.rstrip("\x00"), None)
            if entry is not None:
                entry["result"] = f"PARAM_VALUE {self._param_value(m):g}"
        if kind == "GPS_RAW_INT":
            self._gps_fix = m.fix_type
        elif kind == "EKF_STATUS_REPORT":
            self._ekf_flags = m.flags
        if kind == "STATUSTEXT":
            self.status_text = m.text
            self.log(f"vehicle says: {m.text}")
            if (m.severity <= MAV.MAV_SEVERITY_CRITICAL and self.phase in ("climbing", "flying")
                    and self.spec.on_failsafe == "error"):
                raise FmulinkError(f"the vehicle reported a critical condition while {self.phase}: {m.text}")
        elif kind == "HEARTBEAT":
            if m.system_status == MAV.MAV_STATE_POWEROFF:
                self.done = True
                self.log("the vehicle ended the run")
                if self.spec.land and self.profile == "uav" and self.phase != "landed":
                    raise FmulinkError(f"the vehicle ended the run before the mission completed (the stack was "
                                       f"{self.phase})")
            elif self.profile == "uav" and self.phase in ("climbing", "flying"):
                self._watch(m)
            elif self.phase == "mode_confirm":
                if decode_mode(self.vspec.flavour, m.custom_mode) == "offboard":
                    self._begin_arming()
                elif self.clock() - self._mode_asked > self.spec.arm_retry:  # not taken: ask again
                    self.log(f"the vehicle is still in custom_mode {m.custom_mode}: asking for GUIDED again")
                    self._guided()
            elif self.phase == "landing" and not m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED:
                self.phase = "landed"
                self.log("landed and disarmed: mission complete")
                if not self.lockstep:
                    self.done = True
            elif self.phase == "discover" and m.autopilot != MAV.MAV_AUTOPILOT_INVALID:
                self.log("vehicle found")
                if self.profile == "uav" and not self.lockstep:
                    # ArduPilot streams nothing until asked; PX4 accepts the request too
                    streams = ((MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED, self.spec.stream_interval_us),
                               (MAV.MAVLINK_MSG_ID_ATTITUDE, self.spec.stream_interval_us),
                               (MAV.MAVLINK_MSG_ID_GPS_RAW_INT, 500_000), (MAV.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 500_000))
                    for msg_id, interval in streams:
                        self.channel.send(self.mav.command_long_encode(self.target, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                                       0, msg_id, interval, 0, 0, 0, 0, 0))
                if self.profile != "uav":
                    self.phase = "flying"
                elif self.vspec.flavour == "ardupilot" and not self.lockstep:  # when ready: GUIDED, arm, ...
                    self._await_ready()
                elif self.vspec.flavour == "ardupilot":  # GUIDED first, then arm, take off, fly
                    self._guided()
                elif self.lockstep:
                    self._begin_arming()
                else:
                    self._await_ready()
        elif kind == "COMMAND_ACK" and self._want_ack is not None and m.command == self._want_ack[0]:
            if m.result != MAV.MAV_RESULT_ACCEPTED:
                self._refused(m)
                return
            self._want_ack = None
            ardupilot = self.vspec.flavour == "ardupilot"
            if self.phase == "arming" and not ardupilot:  # PX4: arm, then OFFBOARD
                self.phase = "mode"
                self._command(MAV.MAV_CMD_DO_SET_MODE,
                              [MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV.MAV_MODE_FLAG_SAFETY_ARMED, 6, 0, 0, 0, 0, 0])
            elif self.phase == "mode" and ardupilot:  # ArduPilot: GUIDED, then arm, then NAV_TAKEOFF
                if self.lockstep:
                    self._begin_arming()
                else:  # the mode counts once HEARTBEAT shows it (ArduCopter resets it at the end of its boot)
                    self.phase = "mode_confirm"
                    self._mode_asked = self.clock()
            elif self.phase == "arming":
                self.phase = "takeoff"
                self._command(MAV.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, 0, 0, 0, self.spec.altitude])
            elif self.phase == "takeoff":  # ArduPilot: a setpoint on the ground would cancel the takeoff
                self.phase = "climbing"
                self._climb_t0 = self._wait_clock()
                self.log(f"taking off to {self.spec.altitude:g} m")
            elif self.phase == "mode":
                self.phase = "flying"
                self.log("offboard: flying the mission")
        elif self.profile == "uav" and kind in ("LOCAL_POSITION_NED", "ATTITUDE"):
            values = (m.x, m.y, m.z) if kind == "LOCAL_POSITION_NED" else (m.yaw,)
            if self._usable(m.get_srcComponent(), values):
                self._collect(m.time_boot_ms, kind, values)
        elif self.profile == "generic" and kind == "DEBUG_FLOAT_ARRAY" and self.vspec.telemetry_message == "debug_float_array":
            values = m.data[: self._n_telemetry]
            if self._usable(m.get_srcComponent(), values):
                self._collect(m.time_usec, kind, values)
        elif self.profile == "generic" and kind == "NAMED_VALUE_FLOAT" and self.vspec.telemetry_message == "named_value_float":
            if self._usable(m.get_srcComponent(), (m.value,)):
                self._collect(m.time_boot_ms, m.name, m.value)

    def _watch_flight(self, m, kind: str) -> None:
        """What the flight did, for the events timed by it: the vehicle's clock (the latest time field it sent,
        as bridge.link.flight_log times a log), its arming and modes (HEARTBEAT), its position."""
        if hasattr(m, "time_boot_ms"):
            self._flight_t = m.time_boot_ms / 1e3
        elif 0 < getattr(m, "time_usec", 0) < BOOT_USEC_BELOW:
            self._flight_t = m.time_usec / 1e6
        if kind == "HEARTBEAT" and m.autopilot != MAV.MAV_AUTOPILOT_INVALID:
            self.flight.mode(self._flight_t, autopilot_name(m))
            self.flight.armed(self._flight_t, bool(m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED))

    def _frame_read(self, att, lpn) -> bool:
        """:meth:`handle` of the two messages of a uav's lockstep frame a stack reads (ATTITUDE, then
        LOCAL_POSITION_NED, as the vehicle sends them), when they are its vehicle's, of one step not answered
        yet with nothing else pending, and usable: the frame answered as :meth:`_collect` answers it once
        whole. True; anything else is left to :meth:`handle`: False."""
        if att.__class__ is not Lean or lpn.__class__ is not Lean or att.plan.msg_id != _ATTITUDE_ID \
                or lpn.plan.msg_id != _LPN_ID:
            return False
        a, p = att.values, lpn.values
        stamp, yaw, x, y, z = a[_ATT_STAMP], a[_ATT_YAW], p[_LPN_X], p[_LPN_X + 1], p[_LPN_X + 2]
        target, component = self.target, self.vspec.component
        if (p[_LPN_STAMP] != stamp or att.src_system != target or lpn.src_system != target
                or att.src_component != component or lpn.src_component != component or not self.open_for(stamp)):
            return False
        if not (math.isfinite(yaw) and math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return False
        self._take_frame(stamp, yaw, x, y, z)
        return True

    def open_for(self, stamp: int) -> bool:
        """A lockstep uav frame of ``stamp`` is :meth:`_frame_read`'s to take: nothing pending, not answered."""
        return not self._pending and stamp not in self.answered

    def took_frame(self, stamp: int, yaw: float, x: float, y: float, z: float) -> None:
        """:meth:`take` of the two messages :meth:`_frame_read` takes, its checks made (by a fleet's lane, over
        many stacks at once: bridge.fleet.lanes): the frame of ``stamp``, yaw, position (x, y, z)."""
        now = self._heard_wall = self.clock()  # (a lane's stack is in lockstep: its clock is the wall's)
        self._take_frame(stamp, yaw, x, y, z)
        self._tick(now)

    def _take_frame(self, stamp: int, yaw: float, x: float, y: float, z: float) -> None:
        self.altitude = -z
        self.position = (x, y, yaw)
        self._answer(stamp, self.position)

    def _usable(self, component: int, values) -> bool:
        """Telemetry from the vehicle's own component with finite values; anything else is counted and
        ignored (a hostile or corrupted frame must not steer the estimator or the controller)."""
        if component == self.vspec.component and all(map(math.isfinite, values)):
            return True
        self.rejected += 1
        return False

    def _collect(self, stamp: int, key: str, values) -> None:
        """One telemetry message's values (LOCAL_POSITION_NED (x, y, z), ATTITUDE (yaw,), a DEBUG_FLOAT_ARRAY's
        data, a NAMED_VALUE_FLOAT's value) into the frame of ``stamp``; the frame answered once whole."""
        if stamp in self.answered:
            if self.lockstep:
                self.channel.again([self.answered[stamp]])  # a re-requested frame: same answer
            return
        if self._debug_array:  # one message is the whole frame
            self._answer(stamp, values)
            return
        frame = self._pending.setdefault(stamp, {})
        frame[key] = values
        if self.profile == "uav":
            if key == "LOCAL_POSITION_NED":
                self.altitude = -values[2]
            if not self.lockstep:
                # a real autopilot stamps each stream on its own: fly on the latest of each, answer
                # every position update
                self._latest[key] = values
                self._pending = {}
                p, a = self._latest.get("LOCAL_POSITION_NED"), self._latest.get("ATTITUDE")
                if key == "LOCAL_POSITION_NED" and a is not None:
                    self.position = (p[0], p[1], a[0])
                    self._answer(stamp, self.position)
            elif "LOCAL_POSITION_NED" in frame and "ATTITUDE" in frame:
                p, a = frame["LOCAL_POSITION_NED"], frame["ATTITUDE"]
                self.position = (p[0], p[1], a[0])
                self._answer(stamp, self.position)
        elif len(frame) == len(self.telemetry):
            names = [n[:10] for n in self.telemetry]
            self._answer(stamp, np.array([frame[n] for n in names]))

    def _answer(self, stamp: int, measured) -> None:
        if self._pending:
            if len(self._pending) == 1 and stamp in self._pending:  # the usual case: this frame only
                self._pending = {}
            else:
                self._pending = {k: v for k, v in self._pending.items() if k > stamp}
        if self.phase == "climbing" and self.altitude >= 0.95 * self.spec.altitude:
            self.phase = "flying"
            self.log("guided: at the takeoff altitude, flying the mission")
        ms_stamped = self.profile == "uav" or not self._debug_array  # time_boot_ms, else time_usec
        t = stamp / (1e3 if ms_stamped else 1e6)
        self._vehicle_s = t
        if self.flight is not None:
            self._flight_t = t
            if self.profile == "uav":
                self.flight.position(t, self.position[0], self.position[1], self.altitude)
            if self._timed:
                self._run_timed(t)
        if self._next_event < len(self._clocked):
            self._run_events(t)
        if self._link_down():  # lockstep: the frame still needs an answer to step; it carries nothing
            self._progress = None  # (the progress watch starts again once the link is back)
            if self.lockstep:
                self._keepalive(stamp)
            return
        waiting = self.phase in ("climbing", "landing", "landed") or self._arm_retry_at is not None
        if waiting:  # the vehicle's time must go on (it initialises, climbs, lands) while nothing is commanded
            if self.lockstep:  # a lockstep frame still needs an answer to step: one that moves nothing
                self._keepalive(stamp)
            return
        if self.phase != "flying":
            return

        self.frames += 1
        if self._filter is not None:
            estimate = self._estimate(t, measured)
        elif self._needs == "state":
            estimate = [measured[i] for i in self._state_idx]
        elif self.profile == "uav":
            estimate = (*measured, self.altitude)  # a uav's telemetry: north, east, yaw, altitude
        else:
            estimate = measured
        if self.origin != (0.0, 0.0):
            estimate = (estimate[0] + self.origin[0], estimate[1] + self.origin[1], *estimate[2:])
        u = self.controller(t, estimate, self._reference)
        if self.origin != (0.0, 0.0) and self._output == "position":
            u = (u[0] - self.origin[0], u[1] - self.origin[1], *u[2:])
        if self._filter is not None:
            self._last_u = np.asarray(u, dtype=float)[: self._entry.inputs]
        if self._output == "velocity":
            frame = self._send_velocity(stamp, *u)
        elif self._output == "position":
            frame = self._send_setpoint(stamp, *u)
            self._check_progress(t, u)
        else:
            controls = [float(c) for c in u] + [0.0] * (16 - len(u))
            usec = stamp * 1000 if ms_stamped else stamp  # the command answers in time_usec
            if self.vspec.command_message == "hil_actuator_controls":
                frame = self.channel.send_args(MAV.MAVLink_hil_actuator_controls_message, usec, controls,
                                               MAV.MAV_MODE_FLAG_SAFETY_ARMED, 1)
            else:
                frame = self.channel.send_args(MAV.MAVLink_set_actuator_control_target_message, usec, 0, self.target,
                                               1, controls[:8])
        if self.lockstep:
            self.answered = {stamp: frame}  # only the latest frame can be re-requested
        else:
            self.answered[stamp] = frame
            if len(self.answered) > 64:
                self.answered.pop(next(iter(self.answered)))
        if self.spec.land and self.profile == "uav" and getattr(self.controller, "finished", False) \
                and self._settled(t, u):
            self._land()

    # -- [stack] events: failures, parameters and link cuts at a vehicle time -----------------------------
    def _link_down(self) -> bool:
        if self._link_until is None:
            return False
        until = self._link_until.offset if self._link_until.anchor is None else self.flight.when(self._link_until)
        return until is None or max(self._vehicle_s, self._cut_clock_s) < until  # (a moment not reached yet: down)

    def _run_events(self, t: float) -> None:
        """The events timed by the vehicle's clock whose time has come (they are sorted by it)."""
        events = self._clocked
        while self._next_event < len(events) and events[self._next_event].time.offset <= t + 1e-9:
            self._next_event += 1
            self._fire(events[self._next_event - 1], t)

    def _run_timed(self, t: float) -> None:
        """The events timed by the flight whose moment has come (its flight event has happened, plus the
        offset); one that fires may be the moment of others (by its name)."""
        fired = True
        while fired:
            fired = False
            for ev in list(self._timed):
                at = self.flight.when(ev.time)
                if at is not None and at <= t + 1e-9:
                    self._timed.remove(ev)
                    self._fire(ev, t)
                    fired = True

    def _fire(self, ev, t: float) -> None:
        entry = {"time_s": t, "event": ev.describe(), "result": None, "moment": ev.time.text()}
        if ev.label:
            entry["name"] = ev.label
            if self.flight is not None:
                self.flight.fired(ev.label, t)
        self.event_log.append(entry)
        self.log(f"event at {t:g} s ({ev.time.text()}): {ev.describe()}")
        if ev.kind == "link":
            self._link_until = ev.until
            entry["result"] = "cut"
        elif ev.kind == "mode":  # the autopilot's own RTL, LAND or LOITER / HOLD
            self._event_ack[MAV.MAV_CMD_DO_SET_MODE] = entry
            code = encode_mode(self.vspec.flavour, ev.name)
            params = ([MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, code, 0] if self.vspec.flavour == "ardupilot" else
                      [MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, (code >> 16) & 0xFF, (code >> 24) & 0xFF])
            self.channel.send(self.mav.command_long_encode(self.target, 1, MAV.MAV_CMD_DO_SET_MODE, 0, *params,
                                                           0, 0, 0, 0))
        elif ev.kind == "inject_failure":
            self._event_ack[MAV.MAV_CMD_INJECT_FAILURE] = entry
            self.channel.send(self.mav.command_long_encode(self.target, 1, MAV.MAV_CMD_INJECT_FAILURE, 0,
                                                           FAILURE_UNITS[ev.name], ev.value, ev.instance, 0, 0, 0, 0))
        else:
            self._event_param[ev.name] = entry
            self.channel.send(self._param_set(ev.name, ev.value))

    def summary(self) -> dict:
        """What ``fmulink stack --json`` says of this stack, however it ended: its frames, phase, link counters,
        the faults its link took, and its events as they fired (and those whose moment never came)."""
        out = {"frames": self.frames, "phase": self.phase, "vehicle_ended": self.done,
               "link": self.channel.stats.as_dict()}
        if hasattr(self.channel.link, "counts"):
            out["faults"] = dict(self.channel.link.counts)
        if self.event_log or self.events_not_reached():
            out["events"], out["events_not_reached"] = self.event_log, self.events_not_reached()
        if self.spec.read_params:
            out["params"] = dict(self.params_read)
            out["params_missing"] = [n for n in self.spec.read_params if n not in self.params_read]
        if self.spec.set_params:
            out["params_set"] = dict(self.params_set)
        return out

    def events_not_reached(self) -> list[dict]:
        """The events whose moment never came (their flight event did not happen): each with its moment."""
        return [{"event": ev.describe(), "moment": ev.time.text(), **({"name": ev.label} if ev.label else {})}
                for ev in self._timed]

    def _param_value(self, m):
        """A PARAM_VALUE's value: an INT32 of PX4 is the float field's bytes, ArduPilot's the value itself."""
        if m.param_type == MAV.MAV_PARAM_TYPE_INT32 and self.vspec.flavour == "px4":
            return struct.unpack("<i", struct.pack("<f", m.param_value))[0]
        return m.param_value

    def _param_set(self, name: str, value):
        """PARAM_SET: an integer as INT32 (PX4 reads its bytes from the float field; ArduPilot the value)."""
        if isinstance(value, int) and not isinstance(value, bool):
            raw = (struct.unpack("<f", struct.pack("<i", value))[0] if self.vspec.flavour == "px4" else float(value))
            return self.mav.param_set_encode(self.target, 1, name.encode(), raw, MAV.MAV_PARAM_TYPE_INT32)
        return self.mav.param_set_encode(self.target, 1, name.encode(), float(value), MAV.MAV_PARAM_TYPE_REAL32)

    def _event_answer(self, entry: dict, result: int) -> None:
        r = MAV.enums["MAV_RESULT"].get(result)
        entry["result"] = r.name.removeprefix("MAV_RESULT_") if r is not None else str(result)
        if result != MAV.MAV_RESULT_ACCEPTED:
            self.log(f"the vehicle refused {entry['event']}: {entry['result']}"
                     + (f" ({self.status_text})" if self.status_text else ""))

    def _keepalive(self, stamp: int) -> None:
        """A SET_POSITION_TARGET_LOCAL_NED with every field ignored: it answers a lockstep frame and
        moves nothing."""
        self.answered = {stamp: self.channel.send_args(_SETPOINT, stamp, self.target, 1, MAV.MAV_FRAME_LOCAL_NED,
                                                       0x0FFF, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)}

    def _check_progress(self, t: float, target) -> None:
        """No 0.5 m of progress toward the same setpoint for ``progress_timeout`` s of vehicle time: an error."""
        dist = math.hypot(target[0] - self.position[0], target[1] - self.position[1])
        p = self._progress
        target = tuple(target)
        if p is None or p[0] != target or dist < p[1] - 0.5:
            self._progress = (target, dist, t)
        elif t - p[2] > self.spec.progress_timeout and dist > 0.5:
            raise FmulinkError(f"the vehicle made no progress toward the setpoint ({target[0]:g}, {target[1]:g}) "
                               f"for {self.spec.progress_timeout:g} s: still {dist:.1f} m away"
                               + (f" (last STATUSTEXT: {self.status_text})" if self.status_text else ""))

    def _send_setpoint(self, stamp: int, x: float, y: float, altitude: float | None = None, yaw_deg: float | None = None):
        """A position setpoint (LOCAL_NED, POSITION_MASK) at ``altitude`` (default: the stack's), with a yaw where
        one is given (a waypoint's, base.waypoints); returns it (Channel.send_args)."""
        z = -(self.spec.altitude if altitude is None else altitude)
        if yaw_deg is None:
            return self.channel.send_args(_SETPOINT, stamp, self.target, 1, MAV.MAV_FRAME_LOCAL_NED, POSITION_MASK, x, y,
                                          z, 0, 0, 0, 0, 0, 0, 0, 0)
        return self.channel.send_args(_SETPOINT, stamp, self.target, 1, MAV.MAV_FRAME_LOCAL_NED,
                                      POSITION_MASK & ~_YAW_IGNORED, x, y, z, 0, 0, 0, 0, 0, 0,
                                      wrap(math.radians(yaw_deg)), 0)

    def _send_velocity(self, stamp: int, v: float, wz: float):
        """Speed along the heading and a turn rate: a body-frame velocity (v, 0) and a yaw rate, at the
        altitude (BODY_NED, type mask 0x05E3: x, y, vz, accelerations and yaw ignored); returns it."""
        return self.channel.send_args(_SETPOINT, stamp, self.target, 1, MAV.MAV_FRAME_BODY_NED, VELOCITY_YAW_RATE_MASK,
                                      0, 0, -self.spec.altitude, v, 0, 0, 0, 0, 0, 0, wz)
