"""Autopilot physics backends against clients written from the protocols (no firmware needed)."""

from __future__ import annotations

import json
import socket
import struct
import threading
import time
from dataclasses import replace

import numpy as np
import pytest
from fmpy.util import read_csv

from base.errors import LinkClosed
from bridge import scenario as sc
from bridge.link.channel import MAV, Channel
from bridge.link.transports import open_link
from bridge.physics import hil_loop, json_loop
from bridge.physics.ardupilot import ArduPilotDriver, servo_packet
from cosim.run import execute


def _serve(tmp_path, scenario, driver_class, **spec_changes):
    """``scenario`` run by ``driver_class`` in a thread (the [physics] spec changed); returns
    (port, thread, holder of the outcome or the error)."""
    kind = socket.SOCK_DGRAM if driver_class is ArduPilotDriver else socket.SOCK_STREAM
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    spec = replace(scenario.section("physics"), port=port, wait=10.0, **spec_changes)
    out = {}

    def serve():
        try:
            out["outcome"] = execute(scenario.with_section("physics", spec), tmp_path / "run", driver_class(spec))
        except Exception as e:  # handed to the test thread
            out["error"] = e

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    return port, t, out


def _served(tmp_path, stop_time: float, **spec_changes):
    s = sc.load("ardupilot_quadrotor").with_simulation(stop_ns=int(stop_time * 1e9))
    return _serve(tmp_path, s, ArduPilotDriver, **spec_changes)


def _served_px4(tmp_path, stop_time: float, hello=(), step_ms: int = 4, **spec_changes):
    """The PX4 server in a thread and a client connected to it that sent its HEARTBEAT (and the messages
    ``hello`` in the same write: the server takes them before its first step)."""
    from bridge.physics.px4 import Px4Driver

    s = sc.load("px4_quadrotor").with_simulation(stop_ns=int(stop_time * 1e9), step_ns=step_ms * 1_000_000)
    port, thread, out = _serve(tmp_path, s, Px4Driver, **spec_changes)
    px4 = Channel(open_link(f"tcpout://127.0.0.1:{port}", connect_timeout=10.0), 1, 1)
    px4.send_many([px4.mav.heartbeat_encode(MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_PX4, 0, 0, 0), *hello])
    return px4, thread, out


class Client:
    """ArduPilot's side of the JSON backend, as SIM_JSON.cpp does it."""

    def __init__(self, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.addr = ("127.0.0.1", port)
        self.answered = False  # once the server has answered, a frame waits for its reply (no resends)
        self.sent = 0  # frames sent, resends included
        # the reply to the first frame, while the server may still be answering the copies of it that this
        # client sent while the server opened its FMU (it answers each, in order, before any later frame)
        self.stale: bytes | None = None

    def send(self, data: bytes, timeout: float = 0.3):
        self.sock.setblocking(False)
        try:  # a late reply to a repeated frame is not this frame's
            while self.sock.recv(65536):
                pass
        except BlockingIOError:
            pass
        self.sock.settimeout(timeout)
        self.sock.sendto(data, self.addr)
        self.sent += 1
        try:
            while (reply := self.sock.recv(65536)) == self.stale:
                pass  # a copy of the first frame answered late: not this frame's reply
        except TimeoutError:
            return None
        self.stale = None  # the server is past the first frame's copies
        return reply

    def frame(self, count: int, pwm, rate: int = 1000, tries: int = 30) -> bytes:
        for _ in range(tries):  # the first packets may come before the server listens (ArduPilot resends too)
            reply = self.send(servo_packet(rate, count, pwm), 10.0 if self.answered else 0.3)
            if reply is not None:
                if not self.answered:
                    self.answered, self.stale = True, reply
                return reply
        raise AssertionError(f"no reply to frame {count}")


def state(reply: bytes) -> dict:
    assert reply.startswith(b"\n") and reply.endswith(b"\n") and reply.count(b"\n") == 2
    assert b": " not in reply and b", " not in reply  # ArduPilot's parser wants no space after ':'
    return json.loads(reply)


@pytest.fixture(params=["compiled", "python"])
def frames(request, monkeypatch):
    """Each ArduPilot test on both frame loops: json_loop.c, and the Python loop it falls back to."""
    if request.param == "python":
        monkeypatch.setattr(json_loop, "refusal", lambda session: "asked for by the test")
    return request.param


def test_ardupilot_json_protocol(tmp_path, frames):
    port, thread, out = _served(tmp_path, 2.0)
    c = Client(port)
    s0 = state(c.frame(5, [1000] * 4))  # the first packet: the initial state, not a step
    assert s0["timestamp"] == 0.0 and s0["position"] == [0.0, 0.0, 0.0] and s0["quaternion"] == [1.0, 0.0, 0.0, 0.0]
    assert set(s0) == {"timestamp", "imu", "position", "velocity", "quaternion"}
    assert s0["imu"]["accel_body"][2] == pytest.approx(-9.80665, abs=0.3)  # at rest: -g (with noise)
    r6 = c.frame(6, [1000] * 4)
    assert state(r6)["timestamp"] == 0.001  # one step of 1/frame_rate
    assert c.frame(6, [1000] * 4) == r6  # a resent frame: the same reply, no step
    assert state(c.frame(8, [1000] * 4))["timestamp"] == 0.002  # a gap: counted, still one step
    for bad in (b"\x1aH" * 5, servo_packet(1000, 9, [1000] * 4) + b"\0" * 60,
                struct.pack("<HHI16H", 1234, 1000, 9, *[1000] * 16)):
        assert c.send(bad) is None  # short, oversize, wrong magic: not answered
    assert state(c.frame(9, [2500, 1000, 1000, 1000]))["timestamp"] == 0.003  # out of range: clamped, counted
    assert state(c.frame(2, [1000] * 4))["timestamp"] == 0.0  # a lower frame_count: ArduPilot restarted
    for k in range(3, 2003):  # climb for the rest of the run
        last = state(c.frame(k, [1700] * 4))
    thread.join(10)
    assert "error" not in out, out
    summary = out["outcome"].summary
    stats = summary["physics"]
    assert summary["status"] == "ok" and summary["steps"] == 2000 and summary["stepping"] == frames
    # resent: frame 6 once, and frame 5 as often as this client repeated it while the server opened the FMU
    assert stats["lost"] == 1 and stats["resent"] >= 1 and stats["restarts"] == 1
    assert stats["bad_size"] == 2 and stats["bad_magic"] == 1 and stats["pwm_out_of_range"] == 1
    assert stats["replies"] == 2005 + stats["resent"] and stats["frame_rate"] == 1000
    assert last["timestamp"] == 2.0 and last["position"][2] < -1.0  # 1700 us lifts it
    r = read_csv(tmp_path / "run" / "results.csv")
    assert len(r) == 2001 and np.isclose(r["z"][-1], last["position"][2])  # the recording restarted with the run
    assert r["m1"][-1] == pytest.approx(0.7)


def test_ardupilot_json_frame_loops_agree_bit_for_bit(tmp_path, monkeypatch):
    """The same packets (gaps, a resend, PWM out of range, a restart) to the C and the Python frame loop:
    the same replies byte for byte, the same results.csv."""
    pwm = np.random.default_rng(2).integers(950, 2050, size=(700, 4)).tolist()
    counts = [*range(0, 300), 299, *range(305, 500), *range(3, 200)]  # a resend, a gap, a restart
    got = {}
    for loop in ("compiled", "python"):
        if loop == "python":
            monkeypatch.setattr(json_loop, "refusal", lambda session: "asked for by the test")
        port, thread, out = _served(tmp_path / loop, 10.0, peer_timeout=0.5)
        c = Client(port)
        replies = [c.frame(k, pwm[i]) for i, k in enumerate(counts)]
        thread.join(10)
        summary = out["outcome"].summary  # the peer went quiet: the run ends, normally
        assert summary["stepping"] == loop and summary["ended_by"]["by"] == "autopilot"
        got[loop] = replies, (tmp_path / loop / "run" / "results.csv").read_bytes()
    assert got["compiled"][0] == got["python"][0]
    assert got["compiled"][1] == got["python"][1] and got["compiled"][1].count(b"\n") == 198  # header, t = 0, 196 steps


def test_a_kept_vehicle_is_carried_back_as_a_motion_its_sensors_agree_with():
    """bridge.firmware.kept: between two flights of one ArduCopter, the physics moves the vehicle from where it
    landed (2 m north, 2 m east, heading 90 degrees) back to where it starts: the path its replies state is one
    motion (the velocity is the position's rate, the gyro the heading's, the specific force the velocity's
    rate less gravity, in the body frame), ending at the start, still."""
    from bridge.physics.ardupilot import CARRY_HOLD_S, CARRY_S, GRAVITY, ArduPilotJson

    landed, start = np.zeros(16), np.zeros(16)
    landed[6:9], landed[12], landed[15] = (2.0, 2.0, 0.02), np.cos(np.pi / 4), np.sin(np.pi / 4)
    start[12] = 1.0
    dt = 1 / 1200
    t = np.arange(1, int((CARRY_S + CARRY_HOLD_S) / dt) + 1) * dt
    r = ArduPilotJson.carry_path(landed, start, t)
    pos, vel, yaw = r[:, 6:9], r[:, 9:12], 2 * np.arctan2(r[:, 15], r[:, 12])
    assert np.allclose(np.gradient(pos, dt, axis=0)[1:-1], vel[1:-1], atol=1e-3)  # velocity: the position's rate
    assert np.allclose(np.gradient(yaw, dt)[1:-1], r[1:-1, 2], atol=1e-3)  # yaw rate: the heading's
    acc = np.gradient(vel, dt, axis=0)
    c, s = np.cos(yaw), np.sin(yaw)
    f = acc - [0.0, 0.0, GRAVITY]
    body = np.column_stack([c * f[:, 0] + s * f[:, 1], -s * f[:, 0] + c * f[:, 1], f[:, 2]])
    assert np.allclose(body[1:-1], r[1:-1, 3:6], atol=1e-2)  # specific force, body frame
    assert np.all(r[:, [0, 1]] == 0) and np.allclose(r[:, [13, 14]], 0)  # level all along
    still = t >= CARRY_S
    assert np.allclose(r[still, 6:9], 0) and np.allclose(r[still, 9:12], 0) and np.allclose(yaw[still], 0)
    assert np.allclose(r[still, 3:6], [0.0, 0.0, -GRAVITY])  # at rest on the ground: -g
    assert np.abs(np.diff(pos, axis=0)).max() < 2e-3 and np.abs(np.diff(yaw)).max() < 2e-3  # no jump


def test_a_kept_arducopter_is_answered_on_one_clock_then_its_physics_starts_again(tmp_path, frames):
    """The JSON server of a kept ArduPilot (bridge.firmware.kept): its second run first answers frames with the
    vehicle carried back, the timestamps going on from the first run's last, then the run's first frame with
    the plant's start at timestamp 0 (ArduPilot's physics reset); its clock (since) is the sum of both."""
    from bridge.physics.ardupilot import CARRY_S, ArduPilotJson

    HOLD = 1.0  # s still after the carry ([firmware] settle)
    scenario = sc.load("ardupilot_quadrotor").with_simulation(stop_ns=int(0.5e9))
    spec = replace(scenario.section("physics"), port=0, wait=10.0)
    server = ArduPilotJson(spec)

    class Kept(ArduPilotDriver):  # as bridge.firmware.flight drives a kept autopilot's server
        def prepare(self, scenario):
            scenario = self.server.wait(scenario)
            self.server.carry_back(HOLD)  # (nothing to carry on the first run)
            return scenario

    driver = Kept(spec)
    driver.server, driver.kept = server, True
    c = Client(server.port)
    out = {}

    def run(name):
        try:
            out[name] = execute(scenario.with_section("physics", spec), tmp_path / name, driver)
        except Exception as e:  # handed to the test thread
            out[name] = e

    t = threading.Thread(target=run, args=("a",), daemon=True)
    t.start()
    for k in range(1, 600):
        last = state(c.frame(k, [1600] * 4))
        if last["timestamp"] >= 0.5:
            break
    t.join(10)
    assert out["a"].summary["status"] == "ok" and last["timestamp"] == 0.5 and last["position"][2] < 0
    server.next_flight(spec)
    t = threading.Thread(target=run, args=("b",), daemon=True)
    t.start()
    n = int(round((CARRY_S + HOLD) * 1000))
    replies = [state(c.frame(k, [1000] * 4)) for k in range(1000, 1000 + n + 501)]
    t.join(10)
    stamps = [r["timestamp"] for r in replies[:n]]
    assert stamps[0] == pytest.approx(0.501) and np.allclose(np.diff(stamps), 0.001)  # one clock, going on
    assert replies[0]["position"][2] == pytest.approx(last["position"][2], abs=0.01)  # from where it was left
    assert replies[n - 1]["position"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)  # carried to the start
    assert replies[n]["timestamp"] == 0.0 and replies[n + 1]["timestamp"] == 0.001  # the run starts again
    assert server.carried_s == pytest.approx(n / 1000)
    b = out["b"].summary
    assert b["status"] == "ok" and b["steps"] == 500 and b["stepping"] == frames
    server.end_requested = "done"
    server.close()


def test_ardupilot_json_sigterm_keeps_every_frame_served(tmp_path):
    """`kill` of a served physics run (the frames in C): a normal end (the run it served is over), every
    step taken in results.csv and the summary."""
    import os
    import signal
    import subprocess
    import sys

    from tests.conftest import REPO

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "fmulink", "physics", "--port", str(port), "--stop-time", "100",
                             "--out", str(tmp_path / "run"), "--json"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    c = Client(port)
    for k in range(1234):  # fewer than a recorder block (512 rows) past the last full one
        c.frame(k, [1400] * 4, tries=200)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    summary = json.loads(out.strip().splitlines()[-1])
    assert proc.returncode == 0 and "Traceback" not in err, err
    assert summary["status"] == "ok" and summary["stepping"] == "compiled"
    assert summary["ended_by"]["by"] == "signal"
    assert summary["steps"] == summary["physics"]["frames"] == 1233
    assert len(read_csv(tmp_path / "run" / "results.csv")) == 1234


def test_ardupilot_json_peer_that_stops_ends_the_run_normally(tmp_path, frames):
    """ArduPilot stopped (no packet for the peer timeout): a normal end, said in ended_by, every frame kept."""
    port, thread, out = _served(tmp_path, 60.0, peer_timeout=0.5)
    c = Client(port)
    for k in range(101):
        c.frame(k, [1000] * 4)
    thread.join(10)  # the server ends 0.5 s after the last packet
    assert "error" not in out, out
    summary = out["outcome"].summary
    assert summary["status"] == "ok" and summary["steps"] == 100
    assert summary["ended_by"]["by"] == "autopilot" and "ArduPilot stopped" in summary["ended_by"]["reason"]
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["complete"] is True
    assert len(read_csv(tmp_path / "run" / "results.csv")) == 101


def test_physics_cli_waits_for_the_autopilot_and_says_so(cli, tmp_path):
    from tests.conftest import assert_one_line_error

    proc = cli("physics", "--port", "0", "--out", str(tmp_path / "run"), "--scenario",
               str(_short_wait(tmp_path)))
    assert_one_line_error(proc, "no servo packet from ArduPilot within 0.5 s")


def test_physics_cli_refuses_a_bad_speed(cli, tmp_path):
    from tests.conftest import assert_one_line_error

    proc = cli("physics", "--autopilot", "px4", "--speed", "-1", "--out", str(tmp_path / "run"))
    assert_one_line_error(proc, "--speed must be a factor >= 0")
    bad = tmp_path / "s.toml"
    bad.write_text(sc.builtin_path("px4_quadrotor").read_text().replace("[physics]", "[physics]\nspeed = -2"))
    proc = cli("physics", "--autopilot", "px4", "--scenario", str(bad), "--out", str(tmp_path / "run2"))
    assert_one_line_error(proc, "physics.speed", "expected a factor >= 0")


def _short_wait(tmp_path):
    text = sc.builtin_path("ardupilot_quadrotor").read_text().replace("port = 9002", "port = 9002\nwait = 0.5")
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_px4_hil_protocol_lockstep(tmp_path):
    """A client doing what PX4's simulator_mavlink does: connect to TCP 4560, HEARTBEAT, ask for
    HIL_STATE_QUATERNION every 5 ms, answer each HIL_SENSOR with HIL_ACTUATOR_CONTROLS. The server
    sends nothing new until the controls answer, steps 4 ms per answer, sets fields_updated from the
    sensors that sampled, sends HIL_GPS at 10 Hz, and the sensor values are never constant."""
    px4, thread, out = _served_px4(tmp_path, 2.0, peer_timeout=1.0)
    px4.send(px4.mav.command_long_encode(1, 51, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                         MAV.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 5000, 0, 0, 0, 0, 0))
    sensors, gps, states = [], 0, 0
    answered = 0
    for _ in range(100_000):
        try:
            msgs = px4.recv(0.5)
        except LinkClosed:  # the run ended: the simulator hung up
            break
        for m in msgs:
            kind = m.get_type()
            if kind == "HIL_SENSOR":
                sensors.append((m.time_usec, m.fields_updated, m.zacc, m.abs_pressure))
                if len(sensors) > 20:  # after PX4's start-up: lockstep, one answer per HIL_SENSOR
                    assert len(sensors) == answered + 1  # nothing new came before the last answer
                    controls = [0.6] * 4 + [0.0] * 12
                    px4.send(px4.mav.hil_actuator_controls_encode(m.time_usec, controls, 129, 1))
                    answered = len(sensors)
                else:
                    answered = len(sensors)
            elif kind == "HIL_GPS":
                gps += 1
                assert m.fix_type == 3
            elif kind == "HIL_STATE_QUATERNION":
                states += 1
    px4.close()
    thread.join(10)
    assert "error" not in out, out.get("error")
    t = np.array([x[0] for x in sensors])
    assert t[0] == 4000 and np.all(np.diff(t) == 4000) and len(t) == 500  # 2 s of 4 ms steps, PX4's clock
    fields = np.array([x[1] for x in sensors])
    assert np.all(fields & 0x3F == 0x3F)  # accel and gyro every step (the IMU samples each step)
    assert np.sum(fields & 0x1C0 == 0x1C0) == 200 and np.sum(fields & 0x1A00 == 0x1A00) == 100  # 100 Hz, 50 Hz
    assert gps == 20 and states == len(t) // 2 + (len(t) % 2)  # GPS at 10 Hz; the truth every 5 ms -> 8 ms
    assert len(set(x[2] for x in sensors)) == len(sensors)  # never constant
    summary = out["outcome"].summary
    assert summary["status"] == "ok" and summary["physics"]["controls"] == 480
    assert summary["physics"]["loop_s"] >= 480 * 0.004  # the lockstep held to wall-clock time ([physics] speed 1)
    r = read_csv(tmp_path / "run" / "results.csv")
    assert r["z"][-1] < -0.5  # 0.6 from the 21st step on: it climbed


def test_px4_hil_lockstep_loops_agree_bit_for_bit(tmp_path, monkeypatch):
    """The same PX4 conversation (start-up without controls, the state interval asked for, controls that
    vary every step, HEARTBEATs, frames split across writes mid-lockstep) with the C and the Python
    lockstep loop: the same frames byte for byte (sequence numbers included), the same results.csv."""
    got = {}
    for loop in ("compiled", "python"):
        if loop == "python":
            monkeypatch.setattr(hil_loop, "refusal", lambda session, server: "asked for by the test")
        interval = MAV.MAVLink_command_long_message(1, 51, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                    MAV.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 60000, 0, 0, 0, 0, 0)
        # 20 ms steps: PX4's first controls come well within the step they answer (start-up runs at
        # wall-clock pace, so a late answer would move the step lockstep starts at)
        px4, thread, out = _served_px4(tmp_path / loop, 8.0, hello=[interval], step_ms=20, peer_timeout=2.0, speed=0.0)
        rng = np.random.default_rng(7)
        frames, n = [], 0
        while True:
            try:
                msgs = px4.recv(0.5)
            except LinkClosed:
                break
            for m in msgs:
                if m.get_type() in ("COMMAND_ACK", "HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION"):
                    frames.append(bytes(m.get_msgbuf()))
                if m.get_type() != "HIL_SENSOR":
                    continue
                n += 1
                if n <= 10:  # PX4 starting: no controls yet
                    continue
                controls = px4.mav.hil_actuator_controls_encode(m.time_usec, [*rng.uniform(0.3, 0.8, 4)] + [0.0] * 12,
                                                                129, 1).pack(px4.mav)
                px4.mav.seq = (px4.mav.seq + 1) % 256
                beat = px4.mav.heartbeat_encode(MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_PX4, 0, 0, 0).pack(px4.mav)
                if n % 97 == 0:  # a HEARTBEAT in the same write as the controls
                    px4.link.send(beat + controls)
                elif n % 89 == 0:  # the controls in two writes
                    px4.link.send(controls[:20])
                    time.sleep(0.01)
                    px4.link.send(controls[20:])
                elif n % 83 == 0:  # the controls and the start of a HEARTBEAT whose rest comes later
                    px4.link.send(controls + beat[:5])
                    time.sleep(0.01)
                    px4.link.send(beat[5:])
                else:
                    px4.link.send(controls)
        px4.close()
        thread.join(10)
        assert "error" not in out, out.get("error")
        assert out["outcome"].summary["stepping"] == loop
        got[loop] = frames, (tmp_path / loop / "run" / "results.csv").read_bytes()
    assert len(got["compiled"][0]) > 300 and got["compiled"][0] == got["python"][0]
    assert got["compiled"][1] == got["python"][1]


def test_px4_hil_client_that_disconnects_ends_the_run_normally(tmp_path):
    px4, thread, out = _served_px4(tmp_path, 60.0, peer_timeout=2.0)
    answered = 0
    while answered < 50:
        for m in px4.recv(0.5):
            if m.get_type() == "HIL_SENSOR":
                px4.send(px4.mav.hil_actuator_controls_encode(m.time_usec, [0.0] * 16, 129, 1))
                answered += 1
    px4.close()  # PX4 was stopped mid-run: it closes the simulator connection
    thread.join(10)
    assert "error" not in out, out
    summary = out["outcome"].summary
    assert summary["status"] == "ok" and 49 <= summary["steps"] <= 51
    assert summary["ended_by"] == {"by": "autopilot", "reason": "PX4 closed the simulator connection",
                                   "time_s": summary["sim_time_s"]}
    assert len(read_csv(tmp_path / "run" / "results.csv")) == summary["steps"] + 1


@pytest.mark.slow
def test_bench_physics_in_small():
    """`python -m bench physics` in small: every backend run ends ok (paired raises otherwise) under each
    placement, and the ratios are reported."""
    from bench import physics

    r = physics.run(rounds=1, steps=400)
    assert set(r["ratios"]) == {"ardupilot_json_vs_bare", "px4_hil_vs_bare"} and all(v > 0 for v in r["ratios"].values())
    assert r["placement"] in ("one_cpu", "unpinned")
