"""Faults and expectation windows timed by the flight (cosim.verdicts.moments): the syntax and its load-time
errors, one definition of the flight events online and offline, a fault firing at an exact step, and a
window that never opened failing with that reason."""

from __future__ import annotations

import json

import pytest
from fmpy.util import read_csv

from base.errors import ScenarioError
from bridge import scenario as sc
from bridge.sitl import execute
from cosim.verdicts.moments import FlightWatch, Moment, parse_moment


def test_moments_are_numbers_or_flight_events_with_an_offset():
    assert parse_moment(12.5, "k") == Moment(None, 12.5)
    assert parse_moment("takeoff", "k") == Moment("takeoff", 0.0)
    assert parse_moment("takeoff + 10", "k") == Moment("takeoff", 10.0)
    assert parse_moment(" waypoint 2 - 1.5 ", "k") == Moment("waypoint 2", -1.5)
    assert parse_moment("mode land+2", "k") == Moment("mode LAND", 2.0)
    assert parse_moment("altitude 3", "k").anchor == "altitude 3" and parse_moment("gps_off + 5", "k").anchor == "gps_off"
    for bad in ("takeoff +", "waypoint two", "10 + takeoff", "", True, "mode"):
        with pytest.raises(ScenarioError, match="^k: "):
            parse_moment(bad, "k")


def test_the_flight_events_in_the_order_the_telemetry_tells_them():
    w = FlightWatch([(10, 0), (10, 10)], 1.0, [3.0])
    feed = [(0.5, "armed", True), (0.5, "mode", "GUIDED"), (1.0, "pos", (0, 0, 0.3)), (2.0, "pos", (0, 0, 0.6)),
            (3.0, "pos", (0, 0, 3.2)), (4.0, "pos", (10.5, 0, 3)), (5.0, "pos", (10, 10.2, 3)),
            (6.0, "mode", "LAND"), (7.0, "pos", (10, 10, 0.1)), (8.0, "armed", False)]
    for t, kind, v in feed:
        {"armed": lambda: w.armed(t, v), "mode": lambda: w.mode(t, v), "pos": lambda: w.position(t, *v)}[kind]()
    assert w.times == {"armed": 0.5, "mode GUIDED": 0.5, "takeoff": 2.0, "altitude 3": 3.0, "waypoint 1": 4.0,
                       "waypoint 2": 5.0, "mode LAND": 6.0, "landed": 7.0, "disarmed": 8.0}
    assert w.when(Moment("takeoff", 10)) == 12.0 and w.when(Moment("landed", -1)) == 6.0
    assert w.when(Moment("gps_off", 1)) is None and w.when(Moment(None, 4.0)) == 4.0


def _flight(tmp_path, stack_events: str, expects: str, name: str = "f.toml"):
    """flight_tests/gps_loss (fmulink's vehicle, the square, lockstep) with these [stack] events and
    expectations in place of its own."""
    text = sc.builtin_path("flight_tests/gps_loss").read_text()
    head, _, _ = text.partition("[[expect]]")
    old = '[{ time = 15.0, inject_failure = "gps", failure = "off" }]'
    assert old in head
    p = tmp_path / name
    p.write_text(head.replace(old, f"[{stack_events}]") + expects)
    return p


def test_a_fault_timed_by_the_flight_fires_at_its_moment_and_its_window_is_judged(tmp_path):
    """A GPS failure at takeoff + 6 s (fmulink's vehicle, lockstep): it fires at the first frame 6 s after the
    frame that first showed the vehicle off the ground, the summary says when each flight event and the fault
    happened, LAND comes within 5 s of it, and the same flight flown again is the same, bit for bit."""
    events = '{ time = "takeoff + 6", inject_failure = "gps", failure = "off", name = "gps_off" },'
    expects = '''
[[expect]]
mode = "LAND"
after = "gps_off"
within = 5.0

[[expect]]
value = "altitude"
min = 1.5
during = ["takeoff + 2", "gps_off"]
'''
    p = _flight(tmp_path, events, expects)
    a = execute(sc.load(p), tmp_path / "a").summary
    assert a["status"] == "ok" and a["expectations_failed"] == 0, a["expectations"]
    fe = a["flight_events"]
    fired = [e for e in a["events"] if e.get("name") == "gps_off"]
    assert len(fired) == 1 and fired[0]["moment"] == "takeoff + 6 s" and fired[0]["result"] == "ACCEPTED"
    step = 0.05
    assert fe["takeoff"]["vehicle_s"] + 6.0 <= fired[0]["time_s"] < fe["takeoff"]["vehicle_s"] + 6.0 + step + 1e-9
    assert fe["gps_off"]["vehicle_s"] == fired[0]["time_s"] and fe["mode LAND"]["vehicle_s"] > fired[0]["time_s"]
    assert a["events_not_reached"] == []
    b = execute(sc.load(p), tmp_path / "b").summary
    assert (tmp_path / "a" / "results.csv").read_bytes() == (tmp_path / "b" / "results.csv").read_bytes()
    assert b["flight_events"] == fe


def test_a_window_that_never_opened_fails_saying_so_and_its_fault_never_fired(tmp_path):
    """Timed by waypoint 9 of a mission of 4... refused at load time; by a mode the flight never enters: the
    fault never fires (events_not_reached) and the expectation tied to it fails, never passes."""
    with pytest.raises(ScenarioError, match=r"stack.events\[0\].time: 'waypoint 9': the mission has \d waypoints?"):
        sc.load(_flight(tmp_path, '{ time = "waypoint 9", param = "X", value = 1 },', "", "w.toml"))
    with pytest.raises(ScenarioError, match=r"expect\[0\].after: 'no_such_event' is no flight event"):
        sc.load(_flight(tmp_path, "", '[[expect]]\narmed = false\nafter = "no_such_event"\n', "n.toml"))
    events = '{ time = "mode RTL + 1", inject_failure = "gps", failure = "off", name = "late" },'
    p = _flight(tmp_path, events, '[[expect]]\nmode = "LAND"\nafter = "late"\nwithin = 5.0\n', "late.toml")
    s = execute(sc.load(p), tmp_path / "late").summary
    assert {"event": "inject_failure gps off", "moment": "mode RTL + 1 s", "name": "late"} in s["events_not_reached"]
    v = s["expectations"][0]
    assert not v["passed"] and v["detail"] == "the window never opened: late never happened", v
    assert json.loads((tmp_path / "late" / "summary.json").read_text())["events_not_reached"] == s["events_not_reached"]
    assert len(read_csv(tmp_path / "late" / "results.csv")) > 10


def test_a_fault_the_autopilot_refuses_fails_its_expectations_saying_so(tmp_path):
    """An injection the vehicle DENIES (failure injection not enabled): recorded with the event, and the
    expectation its window opens fails naming the refusal (not on whatever the flight did then)."""
    events = '{ time = "takeoff + 3", inject_failure = "gps", failure = "off", name = "gps_off" },'
    p = _flight(tmp_path, events, '[[expect]]\nmode = "LAND"\nafter = "gps_off"\nwithin = 5.0\n', "refused.toml")
    p.write_text(p.read_text().replace("failure_injection = true", "failure_injection = false"))
    s = execute(sc.load(p), tmp_path / "r").summary
    assert [e["result"] for e in s["events"]] == ["DENIED"]
    v = s["expectations"][0]
    assert not v["passed"] and v["detail"] == "the fault gps_off was not taken: the autopilot answered DENIED", v


def test_steps_up_and_in_yaw_are_flown_and_measured_as_step_responses(tmp_path):
    """A mission of [north, east, altitude, yaw] waypoints (base.waypoints) on fmulink's vehicle in lockstep: the
    step up is reached at its altitude ("waypoint 2" at 4 m, not before) and measured as a step response over a
    window timed by the waypoints; the yaw goes out with its waypoint's setpoints. (fmulink's planar vehicle
    flies along its heading, so it turns to hold its position rather than to a yaw: the yaw step's response is
    measured on firmware, flights/arducopter_steps and flights/px4_steps.)"""
    p = tmp_path / "steps.toml"  # the default flight (fmulink's uav vehicle, lockstep over UDP), its own mission
    p.write_text(sc.builtin_path("default").read_text().partition("[stack]")[0] + '''
[stack]
controller = "waypoints"
waypoints = [[3.0, 0.0, 2.0, 0.0], [3.0, 0.0, 4.0, 0.0], [3.0, 0.0, 4.0, 90.0]]
acceptance_radius = 0.3
altitude = 2.0
land = true
settle_time = 8.0

[[expect]]
name = "up_rise_time"
value = "altitude"
response = "rise_time"
target = 4.0
max = 3.0
during = ["waypoint 1", "waypoint 2 + 2"]

[[expect]]
landed = [3.0, 0.0]
radius = 0.5

[[expect]]
armed = false
''')
    s = execute(sc.load(p), tmp_path / "r").summary
    assert s["status"] == "ok" and s["expectations_failed"] == 0, s["expectations"]
    fe, m = s["flight_events"], {e["name"]: e["measured"] for e in s["expectations"]}
    # the climb of 2 m at the vehicle's 1 m/s: the step up's waypoint is reached after it, not with the position
    assert 1.6 < fe["waypoint 2"]["vehicle_s"] - fe["waypoint 1"]["vehicle_s"] < 2.5
    assert 1.2 < m["up_rise_time"] < 2.0  # 10 % to 90 % of 2 m at 1 m/s: 1.6 s
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "r" / "mavlink.tlog"))
    yaws = set()
    while (msg := log.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")) is not None:
        if not msg.type_mask & 0x0400:  # yaw used
            yaws.add(round(msg.yaw, 4))
    assert yaws == {0.0, 1.5708}
