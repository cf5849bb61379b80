"""A real client: MAVSDK (pip `mavsdk`, the native binding) flies `fmulink vehicle --plant uav`.

The vehicle runs as a user starts it, in its own process, in real time on udpout://127.0.0.1:PORT
(as PX4 SITL sends to 14540); MAVSDK listens with udpin://. Waits are bounded.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import REPO
from tests.test_mavlink import free_port

mavsdk = pytest.importorskip("mavsdk")

pytestmark = pytest.mark.slow


def wait_until(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.mark.slow
def test_mavsdk_arms_takes_off_and_flies_offboard(tmp_path):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action.action import Action
    from mavsdk.plugins.offboard.offboard import Offboard, PositionNedYaw, VelocityNedYaw
    from mavsdk.plugins.telemetry.telemetry import Telemetry

    port = free_port()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = tmp_path / "run"
    vehicle = subprocess.Popen([sys.executable, "-m", "fmulink", "vehicle", "--plant", "uav", "--link",
                                f"udpout://127.0.0.1:{port}", "--step", "0.02", "--speed", "4", "--stop-time", "480",
                                "--out", str(out),
                                "--json"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = sdk.first_autopilot(20.0)
        assert system is not None and system.is_connected()
        tel, action, offboard = Telemetry(system), Action(system), Offboard(system)

        # telemetry: position (GLOBAL_POSITION_INT), attitude (ATTITUDE), local position (LOCAL_POSITION_NED)
        pos = wait_until(lambda: (p := tel.position()) and not math.isnan(p.latitude_deg) and p, 10, "position")
        assert abs(pos.latitude_deg - 47.397742) < 1e-4 and abs(pos.longitude_deg - 8.545594) < 1e-4
        wait_until(lambda: not math.isnan(tel.attitude_euler().yaw_deg), 10, "attitude")
        wait_until(lambda: not math.isnan(tel.position_velocity_ned().position.north_m), 10, "local position")

        action.arm()  # raises ActionError unless the vehicle ACKs ACCEPTED
        wait_until(lambda: tel.armed(), 5, "armed")
        action.takeoff()
        wait_until(lambda: tel.position_velocity_ned().position.down_m < -1.9, 10, "takeoff altitude")

        offboard.set_position_ned(PositionNedYaw(4.0, 2.0, -2.5, 0.0))
        offboard.start()  # needs DO_SET_MODE ACCEPTED and HEARTBEAT custom_mode = OFFBOARD
        assert offboard.is_active()
        p = wait_until(lambda: (q := tel.position_velocity_ned().position)
                       and math.hypot(q.north_m - 4.0, q.east_m - 2.0) < 0.35 and q, 30, "the position target")
        assert abs(p.down_m + 2.5) < 0.05  # the commanded altitude is reported

        heading = math.radians(tel.attitude_euler().yaw_deg)
        start = tel.position_velocity_ned().position
        offboard.set_velocity_ned(VelocityNedYaw(0.8 * math.cos(heading), 0.8 * math.sin(heading), 0.0,
                                                 math.degrees(heading)))

        def moved():
            q = tel.position_velocity_ned().position
            return math.hypot(q.north_m - start.north_m, q.east_m - start.east_m) > 1.5

        wait_until(moved, 15, "the velocity setpoint to move the vehicle")
        offboard.stop()
        wait_until(lambda: not offboard.is_active(), 5, "offboard to stop")
    finally:
        vehicle.send_signal(signal.SIGTERM)
        stdout, stderr = vehicle.communicate(timeout=30)
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert vehicle.returncode == 130 and summary["status"] == "incomplete"  # stopped by the user: data kept
    assert summary["steps"] > 100 and (out / "results.csv").is_file() and (out / "mavlink.tlog").stat().st_size > 0
    assert summary["mavlink"]["vehicle"]["commands"] > 10
