"""Faults on the autopilot and the link (MAV_CMD_INJECT_FAILURE, PARAM_SET, link cuts, fmulink's
vehicle's battery and failsafes) and the shipped flight tests (scenarios/flight_tests/), each a
scenario whose expectations give its verdict, flown against fmulink's vehicle over UDP."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pymavlink import mavutil

from base.errors import ScenarioError
from bridge import scenario as sc
from fmulink.cli import main

FLIGHT_TESTS = sorted(p.stem for p in (Path(sc.builtin_path("default")).parent / "flight_tests").glob("*.toml"))
MAV = mavutil.mavlink


def test_the_shipped_flight_tests_are_there():
    assert set(FLIGHT_TESTS) >= {"hover_gusts", "gps_loss", "link_loss", "low_battery", "motor_failure"}


@pytest.mark.parametrize("name", FLIGHT_TESTS)
def test_a_shipped_flight_test_passes_against_fmulinks_vehicle(tmp_path, name):
    """`fmulink run flight_tests/NAME` exits 0 with every expectation passed, and the run ended at its
    stop time (a failure in flight ends cleanly: recorded, never hung, never an error)."""
    out = tmp_path / "run"
    assert main(["run", f"flight_tests/{name}", "--out", str(out), "--junit", str(tmp_path / "j.xml")]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "ok" and s["expectations_failed"] == 0 and len(s["expectations"]) >= 3
    assert s["ended_by"]["by"] == "stop_time"


def _run(tmp_path, text: str, name="s.toml"):
    p = tmp_path / name
    p.write_text(f'include = ["{sc.builtin_path("flight_tests/gps_loss")}"]\n' + text)  # its tables replaced by text's
    out = tmp_path / name.replace(".toml", "")
    code = main(["run", str(p), "--out", str(out)])
    return code, json.loads((out / "summary.json").read_text()), out


def _acks_and_texts(tlog: Path):
    log = mavutil.mavlink_connection(str(tlog))
    acks, texts = [], []
    while (m := log.recv_match(type=["COMMAND_ACK", "STATUSTEXT"])) is not None:
        if m.get_type() == "COMMAND_ACK":
            acks.append((m.command, m.result))
        else:
            texts.append(m.text)
    return acks, texts


def test_failure_injection_is_refused_until_enabled_and_the_refusal_is_recorded(tmp_path):
    """Without failure_injection (PX4's SYS_FAILURE_EN = 0) the vehicle answers INJECT_FAILURE DENIED
    with a STATUSTEXT; the stack records the refusal, the failsafe never fires and the mission goes on.
    A PARAM_SET SYS_FAILURE_EN = 1 event first (as a PX4 user does) makes the same injection accepted."""
    code, s, out = _run(tmp_path, "[vehicle]\nprofile = \"uav\"\nfailure_injection = false\n"
                        "[[expect]]\nmode = \"LAND\"\nnever = true\nby = 30.0\n", "denied.toml")
    events = s["mavlink"]["stack_events"]
    assert events == [{"time_s": 15.0, "event": "inject_failure gps off", "result": "DENIED", "moment": "15 s"}]
    acks, texts = _acks_and_texts(out / "mavlink.tlog")
    assert (MAV.MAV_CMD_INJECT_FAILURE, MAV.MAV_RESULT_DENIED) in acks
    assert any("SYS_FAILURE_EN" in t for t in texts) and not any("GPS lost" in t for t in texts)
    assert [e["name"] for e in s["expectations"] if e["passed"]] == ["mode LAND never seen by 30 s"]
    assert code == 0

    code, s, out = _run(tmp_path, "[vehicle]\nprofile = \"uav\"\nfailure_injection = false\n[stack]\n"
                        "controller = \"waypoints\"\nwaypoints = [[6.0, 0.0], [6.0, 6.0]]\naltitude = 2.0\n"
                        "on_failsafe = \"follow\"\nevents = [{ time = 5.0, param = \"SYS_FAILURE_EN\", value = 1 },"
                        " { time = 15.0, inject_failure = \"gps\" }]\n", "enabled.toml")
    assert [e["result"] for e in s["mavlink"]["stack_events"]] == ["PARAM_VALUE 1", "ACCEPTED"]
    assert code == 0, s["expectations"]


def test_unsupported_failures_are_answered_not_ignored(tmp_path):
    code, s, _ = _run(tmp_path, "[stack]\ncontroller = \"waypoints\"\nwaypoints = [[6.0, 0.0]]\naltitude = 2.0\n"
                      "events = [{ time = 5.0, inject_failure = \"airspeed\", failure = \"stuck\" }]\n"
                      "[[expect]]\ncommand_ack = \"INJECT_FAILURE\"\nresult = \"UNSUPPORTED\"\n", "unsupported.toml")
    assert s["mavlink"]["stack_events"][0]["result"] == "UNSUPPORTED"
    assert s["expectations"][0]["passed"] and code == 0


def test_the_stack_errors_on_a_failsafe_unless_told_to_follow(tmp_path):
    """on_failsafe = "error" (the default): a failsafe in flight (its CRITICAL STATUSTEXT, the vehicle
    leaving offboard by itself) ends the run with an error saying what the vehicle said, exit 2, the
    recording kept."""
    code, s, out = _run(tmp_path, "[stack]\ncontroller = \"waypoints\"\nwaypoints = [[6.0, 0.0], [6.0, 6.0]]\n"
                        "altitude = 2.0\nevents = [{ time = 15.0, inject_failure = \"gps\" }]\n", "error.toml")
    assert code == 2 and s["status"] == "incomplete"
    assert "critical condition while flying: Failsafe: GPS lost, landing" in s["error"]
    assert (out / "results.csv").is_file()


@pytest.mark.parametrize("table, says", [
    ('events = [{ time = 1.0, inject_failure = "warp_drive" }]', "stack.events[0].inject_failure: expected one of gyro"),
    ('events = [{ time = 1.0, inject_failure = "gps", failure = "melted" }]', "stack.events[0].failure: expected one of ok"),
    ('events = [{ time = 1.0, param = "A_NAME_LONGER_THAN_16" , value = 1 }]', "1 to 16 characters"),
    ('events = [{ time = 1.0, param = "X" }]', "stack.events[0].value: missing"),
    ('events = [{ time = 5.0, link = "down", until = 2.0 }]', "stack.events[0].until: must be after time 5"),
    ('events = [{ time = 5.0, link = "up", until = 8.0 }]', 'stack.events[0].link: expected "down"'),
    ('events = [{ time = 1.0, param = "X", value = 1, link = "down" }]', "exactly one of inject_failure, param, link"),
    ('events = [{ time = 1.0, param = "X", value = 1, failure = "off" }]', "not a key of a param event"),
    ('on_failsafe = "panic"', "stack.on_failsafe: expected one of error, follow"),
])
def test_bad_stack_events_are_load_time_errors(tmp_path, table, says):
    p = tmp_path / "s.toml"
    p.write_text(f'include = ["{sc.builtin_path("default")}"]\n[stack]\ncontroller = "waypoints"\n'
                 f'waypoints = [[1.0, 0.0]]\n{table}\n')
    with pytest.raises(ScenarioError) as e:
        sc.load(p)
    assert str(p) in str(e.value) and says in str(e.value), str(e.value)


def test_a_plant_event_outside_the_run_is_a_load_time_error(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(f'include = ["{sc.builtin_path("uav_open_loop")}"]\n[[events]]\ntime = 100.0\nset = "uav.v_cmd"\n'
                 'value = 1.0\n')
    with pytest.raises(ScenarioError, match=r"events\[0\]\.time: 100 s is outside the run \[0, 60\] s"):
        sc.load(p)


def test_events_a_shorter_run_never_reaches_are_listed_and_left_out_of_its_scenario_toml(tmp_path):
    out = tmp_path / "r"
    assert main(["run", "uav_open_loop", "--stop-time", "15", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert [e["time_s"] for e in s["events_not_reached"]] == [18.0, 30.0, 38.0, 50.0]
    assert main(["run", str(out / "scenario.toml"), "--out", str(tmp_path / "again")]) == 0  # reruns as it ran


@pytest.mark.parametrize("table, says", [
    ('low_battery_action = "explode"', "vehicle.low_battery_action: expected one of none, hold, land, rtl"),
    ("low_battery = 120", "vehicle.low_battery: expected a percentage"),
    ("battery_s = 0", "vehicle.battery_s: must be positive"),
])
def test_bad_vehicle_failsafe_options_are_load_time_errors(tmp_path, table, says):
    p = tmp_path / "s.toml"
    p.write_text(f'include = ["{sc.builtin_path("default")}"]\n[vehicle]\nprofile = "uav"\n{table}\n')
    with pytest.raises(ScenarioError, match=says.replace(".", r"\.")):
        sc.load(p)


def test_a_link_cut_in_lockstep_is_the_same_run_on_every_transport(tmp_path):
    """The link cut is on the stack's vehicle clock, so it is deterministic: over inproc and TCP the
    recorded runs are the same, bit for bit."""
    import numpy as np
    from fmpy.util import read_csv

    runs = {}
    for t in ("inproc", "tcp"):
        p = tmp_path / f"{t}.toml"
        p.write_text(f'include = ["{sc.builtin_path("flight_tests/link_loss")}"]\n[simulation]\nstop_time = 30.0\n'
                     f'step = 0.05\nseed = 1\ntransport = "{t}"\n')
        assert main(["run", str(p), "--out", str(tmp_path / t)]) == 0
        runs[t] = read_csv(tmp_path / t / "results.csv")
    assert all(np.array_equal(runs["inproc"][n], runs["tcp"][n]) for n in runs["inproc"].dtype.names)
