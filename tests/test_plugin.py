"""fmulink's pytest plugin as a user has it: installed with fmulink (entry point pytest11), its fixtures
used by a user's own test files run by pytest in a process of their own, with a pymavlink client and
a MAVSDK client under test."""

from __future__ import annotations

import importlib.metadata
import os
from pathlib import Path

import pytest

from tests.conftest import REPO

pytest_plugins = ["pytester"]

PYMAVLINK_CLIENT = '''
import time
from pymavlink import mavutil


def wait(mav, kind, cond=lambda m: True, timeout=30):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = mav.recv_match(type=kind, blocking=True, timeout=0.5)
        if m is not None and cond(m):
            return m
    raise AssertionError(f"no {kind} within {timeout} s")


def take_off(vehicle):
    mav = mavutil.mavlink_connection(vehicle.url, source_system=255, source_component=190)
    wait(mav, "HEARTBEAT")
    mav.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    wait(mav, "COMMAND_ACK", lambda m: m.command == 400)
    mav.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 2.0)
    wait(mav, "LOCAL_POSITION_NED", lambda m: m.z < -1.5)
    mav.close()


def test_my_client_takes_off(fmulink_vehicle, fmulink_expect):
    vehicle = fmulink_vehicle("default", args=["--speed", "4"])  # real time, four times as fast
    take_off(vehicle)
    verdicts = fmulink_expect(vehicle, """
        [[expect]]
        armed = true
        [[expect]]
        command_ack = "NAV_TAKEOFF"
        [[expect]]
        value = "altitude"
        min = 1.5
        when = "eventually"
    """)
    assert len(verdicts) == 3 and vehicle.summary["status"] == "incomplete"  # stopped by SIGTERM, data kept


def test_my_client_claims_too_much(fmulink_vehicle, fmulink_expect):
    vehicle = fmulink_vehicle("default", args=["--speed", "4"])  # real time, four times as fast
    take_off(vehicle)
    fmulink_expect(vehicle, """
        [[expect]]
        name = "reaches 50 m"
        value = "altitude"
        min = 50.0
        when = "eventually"
    """)
'''


def _run_user_tests(pytester, monkeypatch, text: str, *args: str):
    pytester.makepyfile(test_user=text)
    # the vehicle process imports this checkout, as the tests do
    monkeypatch.setenv("PYTHONPATH", str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return pytester.runpytest_subprocess("-p", "no:cacheprovider", "--fmulink-runs", str(pytester.path / "runs"),
                                         *args, timeout=300)


def test_the_plugin_is_installed_as_a_pytest_entry_point():
    eps = {e.name: e.value for e in importlib.metadata.entry_points(group="pytest11")}
    assert eps.get("fmulink") == "fmulink.testing"


@pytest.mark.slow
def test_a_pymavlink_client_under_test_passes_and_fails_by_expectations(pytester, monkeypatch):
    """Two user tests: the one whose expectations hold passes and its run folder is removed; the one
    that claims 50 m fails with the verdicts' table, and its run folder (results.csv, the tlog,
    summary.json) is kept and named in the report."""
    result = _run_user_tests(pytester, monkeypatch, PYMAVLINK_CLIENT)
    result.assert_outcomes(passed=1, failed=1)
    out = result.stdout.str()
    assert "fmulink expectations failed" in out and "FAIL  reaches 50 m" in out
    kept = [line.split("fmulink run folder kept: ", 1)[1].strip() for line in out.splitlines()
            if "fmulink run folder kept: " in line]
    assert len(kept) == 1 and "claims_too_much" in kept[0]
    folder = Path(kept[0]) / "vehicle-0"
    assert (folder / "results.csv").is_file() and (folder / "mavlink.tlog").is_file()
    assert [p.name for p in (pytester.path / "runs").iterdir()] == [Path(kept[0]).name]  # the passed one: removed


MAVSDK_CLIENT = '''
import math
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action.action import Action
from mavsdk.plugins.telemetry.telemetry import Telemetry


def test_mavsdk_client_takes_off_and_lands(fmulink_vehicle, fmulink_expect):
    vehicle = fmulink_vehicle("default", args=["--step", "0.02", "--speed", "4"])
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    sdk.add_any_connection(vehicle.mavsdk_url)
    system = sdk.first_autopilot(20.0)
    assert system is not None
    tel, action = Telemetry(system), Action(system)
    end = time.monotonic() + 20
    while math.isnan(tel.position_velocity_ned().position.north_m) and time.monotonic() < end:
        time.sleep(0.1)
    action.arm()
    action.takeoff()
    end = time.monotonic() + 20
    while tel.position_velocity_ned().position.down_m > -1.9 and time.monotonic() < end:
        time.sleep(0.1)
    action.land()
    end = time.monotonic() + 30
    while tel.armed() and time.monotonic() < end:
        time.sleep(0.1)
    fmulink_expect(vehicle, """
        [[expect]]
        command_ack = "NAV_TAKEOFF"
        [[expect]]
        mode = "LAND"
        [[expect]]
        armed = false
        [[expect]]
        value = "altitude"
        min = 1.8
        when = "eventually"
        [[expect]]
        crash = "never"
    """)
'''


@pytest.mark.slow
def test_a_mavsdk_client_under_test(pytester, monkeypatch):
    pytest.importorskip("mavsdk")
    result = _run_user_tests(pytester, monkeypatch, MAVSDK_CLIENT)
    result.assert_outcomes(passed=1)
    assert not (pytester.path / "runs").exists() or not any((pytester.path / "runs").iterdir())
