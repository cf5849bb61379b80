"""Expectations (``[[expect]]``, cosim.verdicts.expect): the run's own verdict, on real runs of real FMUs and
real MAVLink logs; the CLI's exit status, JUnit XML and ``fmulink check``."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from base.errors import ScenarioError
from bridge import scenario as sc
from cosim.verdicts import expect
from cosim.verdicts.expr import parse as parse_expr
from fmulink.cli import main

SHIPPED = Path(sc.builtin_path("default")).parent


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_the_expression_language_computes_on_columns_and_executes_nothing():
    t = np.arange(5.0)
    cols = {"px": t, "py": 2 * t, "a": t}
    assert np.allclose(parse_expr("hypot(px - 1, py)", "k").evaluate(cols, t), np.hypot(t - 1, 2 * t))
    assert np.array_equal(parse_expr("-px^2", "k").evaluate(cols, t), -(t ** 2))  # power before the sign
    assert np.array_equal(parse_expr("2 ** 3 ** 2", "k").evaluate(cols, t), np.full(5, 512.0))  # right-assoc.
    assert np.array_equal(parse_expr("rate(py)", "k").evaluate(cols, t), np.full(5, 2.0))
    assert np.allclose(parse_expr("deg(wrap(a + 2 * pi))", "k").evaluate(cols, t), np.degrees(np.arctan2(
        np.sin(t), np.cos(t))))
    assert parse_expr("max(uav.px, LOCAL_POSITION_NED.z, 3)", "k").names == {"uav.px", "LOCAL_POSITION_NED.z"}
    for text, says in [("__import__('os').system('true')", "unexpected \"'\""), ("__import__(os)", "no function '__import__'"), ("px[0]", "unexpected '['"),
                       ("lambda: 1", "unexpected ':'"), ("a..b", "not a column name"),
                       ("open(px)", "no function 'open'"), ("px +", "ends early"), ("(px", "expected ')'"),
                       ("hypot(px)", "two or more"), ("px py", "unexpected 'py'"), ("x" * 2000, "at most")]:
        with pytest.raises(ScenarioError, match="expect\\[0\\].value") as e:
            parse_expr(text, "expect[0].value")
        assert says.replace("\\", "") in str(e.value), (text, str(e.value))


@pytest.mark.parametrize("entry, says", [
    ('value = "px"', "expect[0].value: needs a bound"),
    ('value = "px"\nmax = "high"', "expect[0].max: expected a number, got a string"),
    ('value = "px"\nmax = 1\nwhen = "sometimes"', "expect[0].when: expected one of always, eventually, at_end"),
    ('value = "px"\nmax = 1\nduring = [5.0, 2.0]', "expect[0].during: the window [5, 2] s is empty"),
    ('value = "px"\nmax = 1\nfor = 2.0', "expect[0].for: a duration goes with when = \"eventually\""),
    ('mode = "LOITER"\nmax = 1', "expect[0].max: not a key of a mode expectation"),
    ('value = "px"\nmode = "LOITER"', "expect[0]: expected exactly one of"),
    ('statustext = "(unclosed"', "expect[0].statustext: not a regular expression"),
    ('landed = [1.0]', "expect[0].landed: expected a point [north, east]"),
    ('crash = "maybe"', "expect[0].crash: expected one of never, expected"),
    ('armed = "yes"', "expect[0].armed: expected true (armed) or false"),
    ('value = "px"\nmax = 1\nrate = 2', "expect[0].rate: unknown key"),
])
def test_a_wrong_expectation_is_a_load_time_error_naming_file_and_key(tmp_path, entry, says):
    p = write(tmp_path, f'include = ["{SHIPPED / "uav_open_loop.toml"}"]\n[[expect]]\n{entry}\n')
    with pytest.raises(ScenarioError) as e:
        sc.load(p)
    assert str(e.value).startswith(str(p)) and says in str(e.value), str(e.value)


def test_names_the_run_lacks_are_refused_before_anything_flies(tmp_path):
    """An unknown column, a vocabulary name without a position, an event on a run with no MAVLink log,
    a window outside the run, an unknown MAV_CMD: exit 2 with the file and key, and no run folder."""
    base = f'include = ["{SHIPPED / "default.toml"}"]\n'
    cases = [('value = "pq"\nmax = 1', "expect[0].value: 'pq': no column 'pq' in this run"),
             ('value = "LOCAL_POSITION_NED.q"\nmax = 1', "LOCAL_POSITION_NED has no field 'q'"),
             ('value = "DEBUG_FLOAT_ARRAY.data"\nmax = 1', "is an array of 58"),
             ('value = "px + ATTITUDE.roll"\nmax = 1', "mixes recordings"),
             ('value = "px"\nmax = 1\nduring = [10.0, 100.0]', "expect[0].during: 100 s is outside the run [0, 60] s"),
             ('command_ack = "TAKE_OFF"', "expect[0].command_ack: no MAV_CMD 'TAKE_OFF'"),
             ('mode = "HOVERING"', "expect[0].mode: 'HOVERING' is no mode name")]
    for i, (entry, says) in enumerate(cases):
        p = write(tmp_path, base + f"[[expect]]\n{entry}\n", f"s{i}.toml")
        out = tmp_path / f"r{i}"
        assert main(["run", str(p), "--out", str(out)]) == 2
        assert not (out / "results.csv").exists()
        with pytest.raises(ScenarioError) as e:
            from bridge.sitl import execute

            execute(sc.load(p), out)
        assert says in str(e.value) and str(p) in str(e.value), str(e.value)
    # a direct run has no MAVLink log: event expectations and the MAVLink position need one
    p = write(tmp_path, f'include = ["{SHIPPED / "uav_open_loop.toml"}"]\n[[expect]]\narmed = true\n', "d.toml")
    assert main(["run", str(p), "--out", str(tmp_path / "d")]) == 2
    p = write(tmp_path, f'include = ["{SHIPPED / "uav_open_loop.toml"}"]\n[[expect]]\nvalue = "altitude"\nmin = 0\n',
              "d2.toml")
    with pytest.raises(ScenarioError, match="altitude needs no position in this run"):
        from cosim.run import execute as run_direct

        run_direct(sc.load(p), tmp_path / "d2")


FLIGHT = """
[[expect]]
name = "holds the mission altitude"
value = "altitude"
min = 1.8
max = 2.2
during = [10.0, 30.0]

[[expect]]
value = "hypot(px - 6, py)"
max = 0.4
when = "eventually"
by = 15.0

[[expect]]
value = "speed"
max = 1.6

[[expect]]
value = "px"
min = 5.5
when = "eventually"
for = 2.0

[[expect]]
mode = "OFFBOARD"
by = 5.0

[[expect]]
armed = true
by = 5.0

[[expect]]
command_ack = "COMPONENT_ARM_DISARM"

[[expect]]
mode = "LAND"
never = true

[[expect]]
name = "never farther than 5 m from the square"
value = "path_error"
max = 5.0

[[expect]]
name = "too tight to hold"
value = "path_error"
max = 0.05
"""


def test_a_mavlink_flight_carries_its_verdict_exit_1_and_junit(tmp_path):
    """The default mission over UDP with ten expectations: nine hold, one is written to fail; the
    summary, the table, the exit status 1 and the JUnit XML say which, with the measured values."""
    p = write(tmp_path, f'include = ["{SHIPPED / "default.toml"}"]\n[simulation]\nstop_time = 30.0\nstep = 0.05\n'
              f'seed = 1\ntransport = "udp"\n' + FLIGHT)
    out, xml = tmp_path / "run", tmp_path / "junit.xml"
    assert main(["run", str(p), "--out", str(out), "--junit", str(xml)]) == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "ok" and s["expectations_failed"] == 1
    by = {e["name"]: e for e in s["expectations"]}
    assert [e["name"] for e in s["expectations"] if not e["passed"]] == ["too tight to hold"]
    tight = by["too tight to hold"]
    assert tight["measured"] > 0.05 and 0 < tight["time_s"] <= 30 and tight["bound"] == "path_error <= 0.05"
    alt = by["holds the mission altitude"]
    assert 1.8 <= alt["measured"] <= 2.2 and 10 <= alt["time_s"] <= 30
    assert by["mode OFFBOARD seen by 5 s"]["measured"] == "OFFBOARD"
    assert by["COMMAND_ACK COMPONENT_ARM_DISARM ACCEPTED seen"]["passed"]
    # JUnit: one testcase per expectation, the failure's message carries the measured value
    root = ET.parse(xml).getroot()
    suite = root.find("testsuite")
    assert suite.get("name") == "fmulink.default" and suite.get("tests") == "10" and suite.get("failures") == "1"
    cases = {c.get("name"): c for c in suite.iter("testcase")}
    assert set(cases) == set(by) and all(c.get("classname") == "fmulink.default" for c in cases.values())
    failure = cases["too tight to hold"].find("failure")
    assert failure is not None and f"{tight['measured']:.6g}" in failure.get("message")
    assert all(cases[n].find("failure") is None for n in by if n != "too tight to hold")

    # fmulink check: the same verdicts from the folder, and other expectations written after the flight
    assert main(["check", str(out), "--json"]) == 1
    later = write(tmp_path, f'include = ["{SHIPPED / "default.toml"}"]\n[[expect]]\nvalue = "path_error"\n'
                  f'max = 5.0\n[[expect]]\nvalue = "LOCAL_POSITION_NED.z"\nmax = -1.5\nwhen = "at_end"\n', "later.toml")
    assert main(["check", str(out), str(later), "--junit", str(tmp_path / "later.xml")]) == 0
    assert ET.parse(tmp_path / "later.xml").getroot().find("testsuite").get("failures") == "0"


def test_check_on_a_folder_gives_the_same_verdicts_as_the_run(tmp_path, capsys):
    p = write(tmp_path, f'include = ["{SHIPPED / "default.toml"}"]\n[simulation]\nstop_time = 30.0\nstep = 0.05\n'
              f'seed = 3\ntransport = "inproc"\n' + FLIGHT)
    assert main(["run", str(p), "--out", str(tmp_path / "r"), "--json"]) in (0, 1)
    run = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert main(["check", str(tmp_path / "r"), "--json"]) == (1 if run["expectations_failed"] else 0)
    checked = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert checked["expectations"] == run["expectations"]
    # the folder must be a run folder
    assert main(["check", str(tmp_path)]) == 2
    assert "not a run folder (no results.csv)" in capsys.readouterr().err


def test_ardupilot_sequence_modes_statustext_acks_and_the_landing(tmp_path):
    """ardupilot_square against fmulink's ArduCopter-flavoured vehicle: GUIDED and LAND by ArduCopter's
    names, the refused arming's STATUSTEXT and COMMAND_ACK FAILED, the accepted takeoff, disarmed
    after landing, landed within 1 m of home (where it touched down: the planar uav plant knows no
    ground, so the wind moves it on after); a landing expected elsewhere fails with the distance."""
    p = write(tmp_path, f'include = ["{SHIPPED / "ardupilot_square.toml"}"]\n' + """
[[expect]]
mode = "GUIDED"
by = 10.0
[[expect]]
mode = "LAND"
[[expect]]
mode = "LOITER"
never = true
by = 45.0
[[expect]]
statustext = "^Arm: System not"
by = 6.0
[[expect]]
command_ack = "COMPONENT_ARM_DISARM"
result = "FAILED"
[[expect]]
command_ack = "NAV_TAKEOFF"
[[expect]]
armed = false
[[expect]]
landed = [0.0, 0.0]
radius = 1.0
[[expect]]
name = "landed at the far corner"
landed = [10.0, 10.0]
radius = 1.0
[[expect]]
crash = "never"
""")
    out = tmp_path / "run"
    assert main(["run", str(p), "--out", str(out)]) == 1
    s = json.loads((out / "summary.json").read_text())
    failed = [e for e in s["expectations"] if not e["passed"]]
    assert [e["name"] for e in failed] == ["landed at the far corner"], failed
    assert failed[0]["measured"] == pytest.approx(np.hypot(10, 10), abs=1.0)
    by = {e["key"]: e for e in s["expectations"]}
    assert by["expect[0]"]["measured"] == "GUIDED" and by["expect[1]"]["measured"] == "LAND"
    assert by["expect[6]"]["time_s"] > by["expect[1]"]["time_s"]  # disarmed after the landing began


def test_a_fall_is_a_crash_and_a_resting_vehicle_is_landed(tmp_path):
    """The quadrotor FMU dropped from 10 m with its motors off (a direct run, the track columns as the
    position): the crash is seen at ~14 m/s, at the time it hits; it rests on the ground after."""
    p = write(tmp_path, """
[simulation]
stop_time = 3.0
step = 0.004
[plants.quad]
fmu = "quadrotor"
start_values = { z0 = -10.0 }
[output]
track = ["x", "y", "z"]
[[expect]]
crash = "expected"
speed = 5.0
[[expect]]
name = "no crash"
crash = "never"
[[expect]]
landed = [0.0, 0.0]
radius = 0.5
[[expect]]
value = "altitude"
max = 0.2
when = "eventually"
for = 1.0
""")
    out = tmp_path / "run"
    assert main(["run", str(p), "--out", str(out)]) == 1
    s = json.loads((out / "summary.json").read_text())
    v = {e["key"]: e for e in s["expectations"]}
    assert v["expect[0]"]["passed"] and not v["expect[1]"]["passed"]
    hit = np.sqrt(2 * 9.80665 * 10.0)  # 14 m/s, less the drag
    assert 0.8 * hit < v["expect[0]"]["measured"] <= hit and 1.3 < v["expect[0]"]["time_s"] < 1.6
    assert v["expect[2]"]["passed"] and v["expect[3]"]["passed"]


def test_a_failed_run_keeps_its_verdicts_and_exits_2(tmp_path):
    """An expectation on a run that ends in an error is still evaluated on what was recorded; the exit
    status stays 2 (an error), and the JUnit report holds the error as a testcase of its own."""
    p = write(tmp_path, f'include = ["{SHIPPED / "uav_open_loop.toml"}"]\n[[expect]]\nvalue = "px"\nmax = 1e9\n')
    out = tmp_path / "run"
    out.mkdir()
    (out / "results.csv").mkdir()  # the recorder cannot write its file: the run fails at its start
    xml = tmp_path / "j.xml"
    assert main(["run", str(p), "--out", str(out), "--junit", str(xml)]) == 2
    suite = ET.parse(xml).getroot().find("testsuite")
    assert suite.get("errors") == "1" and suite.find("testcase/error") is not None


def test_thousands_of_expectations_read_each_column_once(tmp_path):
    """2,000 expectations over three columns of a 20,000-row results.csv: one read of those columns,
    every verdict right."""
    from cosim.observers import CsvRecorder

    rows = 20_000
    t = np.arange(rows) * 0.01
    rec = CsvRecorder(tmp_path / "results.csv")
    rec.start(["a", "b", "c", "unused"])
    for i in range(rows):
        rec.sample(int(round(t[i] * 1e9)), np.array([np.sin(t[i]), t[i], -t[i], 7.0]))
    rec.finish(True)
    entries = "".join(f'[[expect]]\nname = "e{i}"\nvalue = "a + b * {i % 7}"\nmax = {t[-1] * (i % 7) + 1.0}\n'
                      for i in range(2000))
    p = write(tmp_path, "[simulation]\nstop_time = 200.0\nstep = 0.01\n[plants.p]\nfmu = \"uav\"\n" + entries)
    s = sc.load(p)
    csv = expect.CsvColumns(tmp_path / "results.csv")
    reads = []
    original = csv._load
    csv._load = lambda names: (reads.append(list(names)), original(names))[1]
    verdicts = expect.evaluate(s.expect, expect.Recording([csv]))
    assert len(verdicts) == 2000 and all(v.passed for v in verdicts)
    assert reads == [["a", "b"]]


def test_a_killed_runs_last_row_cut_short_is_left_out_of_the_verdicts(tmp_path):
    """A kill during the recorder's write may leave a partial last line (see cosim.observers): the
    expectations read the whole rows before it, and only those."""
    from cosim.observers import CsvRecorder

    rec = CsvRecorder(tmp_path / "results.csv")
    rec.start(["a", "b"])
    for i in range(50):
        rec.sample(i * 10**7, np.array([float(i), 1.0]))
    rec.finish(False)
    with (tmp_path / "results.csv").open("a") as f:
        f.write("0.5,99")  # the 51st row, cut short in its second column
    csv = expect.CsvColumns(tmp_path / "results.csv")
    t, cols = csv.read("results.csv", ["a", "b"])
    assert len(t) == 50 and cols["a"][-1] == 49.0 and np.all(cols["b"] == 1.0)


def _fleet_tlog(path: Path) -> Path:
    """A fleet's tlog in real MAVLink 2 bytes (pymavlink's codec): vehicle 1 flies GUIDED then LAND and
    disarms at 8 s; vehicle 2 stays GUIDED and armed; each on its own clock (ATTITUDE.time_boot_ms), the
    ground station's frames (system 255) among them."""
    import struct

    from pymavlink.dialects.v20 import ardupilotmega as m

    mavs = {s: m.MAVLink(None, srcSystem=s, srcComponent=1) for s in (1, 2, 255)}
    armed = m.MAV_MODE_FLAG_SAFETY_ARMED | m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    with path.open("wb") as f:
        for k in range(20):  # 0.5 s apart
            t = k * 0.5
            for s in (1, 2):
                mode, base = (9, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) if s == 1 and t >= 8 else \
                    ((9, armed) if s == 1 and t >= 6 else (4, armed))  # 4 GUIDED, 9 LAND (ArduCopter)
                msgs = [mavs[s].attitude_encode(int(t * 1000) + 100 * s, 0, 0, 0, 0, 0, 0),
                        mavs[s].heartbeat_encode(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_ARDUPILOTMEGA, base, mode, 4)]
                for msg in msgs:
                    f.write(struct.pack(">Q", int(t * 1e6)) + msg.pack(mavs[s]))
            gcs = mavs[255].heartbeat_encode(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            f.write(struct.pack(">Q", int(t * 1e6)) + gcs.pack(mavs[255]))
    return path


def test_a_fleets_events_are_per_vehicle(tmp_path):
    """One tlog with two vehicles: each system keeps its own mode and armed state (a mixed log read as one
    vehicle would see the mode flip at every heartbeat), and `system = N` judges one vehicle's."""
    from bridge.link.flight_log import FlightLog

    log = FlightLog(_fleet_tlog(tmp_path / "mavlink.tlog"))
    assert log.systems() == [1, 2]
    assert [v for _, v in log.events("mode", 1)] == ["GUIDED", "LAND"]
    assert [v for _, v in log.events("mode", 2)] == ["GUIDED"]
    assert [v for _, v in log.events("armed", 1)] == [True, False] and log.events("armed", 2) == [(0.2, True)]
    assert log.events("mode", 1)[1][0] == pytest.approx(6.1)  # on vehicle 1's own clock
    entries = [{"mode": "LAND", "system": 1}, {"mode": "LAND", "system": 2}, {"mode": "LAND"},
               {"armed": False, "system": 2}, {"mode": "LAND", "never": True, "system": 2}]
    verdicts = expect.evaluate(expect.parse(entries, "s.toml"), expect.Recording([log]))
    assert [v.passed for v in verdicts] == [True, False, True, False, True]
    assert verdicts[0].name == "mode LAND seen (system 1)"
    with pytest.raises(ScenarioError, match=r"expect\[0\]\.system: expected a MAVLink system id 1\.\.254, got 300"):
        expect.parse([{"mode": "LAND", "system": 300}], "s.toml")
    with pytest.raises(ScenarioError, match=r"expect\[0\]\.system: not a key of a value expectation"):
        expect.parse([{"value": "x", "max": 1.0, "system": 2}], "s.toml")


def _tlog(path: Path, modes: list[tuple[float, int]], until: float) -> Path:
    """One ArduCopter's tlog in MAVLink 2 bytes: ATTITUDE (its clock) and HEARTBEAT every 0.5 s up to ``until``,
    in the custom mode of ``modes`` (time, mode) last begun."""
    import struct

    from pymavlink.dialects.v20 import ardupilotmega as m

    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    armed = m.MAV_MODE_FLAG_SAFETY_ARMED | m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    with path.open("wb") as f:
        for k in range(int(until / 0.5) + 1):
            t = k * 0.5
            mode = [mo for t0, mo in modes if t0 <= t][-1]
            for msg in (mav.attitude_encode(int(t * 1000), 0, 0, 0, 0, 0, 0),
                        mav.heartbeat_encode(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_ARDUPILOTMEGA, armed, mode, 4)):
                f.write(struct.pack(">Q", 1_700_000_000_000_000 + int(t * 1e6)) + msg.pack(mav))
    return path


def test_an_expectation_reads_the_source_it_names(tmp_path):
    """A firmware flight's stack log goes quiet when the fault cuts its link (GUIDED to 3 s); the observer's
    log hears the failsafe's LAND at 6 s, and the firmware's own lines say why: `source` picks the recording,
    the default being the stack's log; a source the run lacks is refused before anything flies."""
    from bridge.link.flight_log import FirmwareLines, FlightLog

    stack = FlightLog(_tlog(tmp_path / "mavlink.tlog", [(0.0, 4)], 3.0))
    observer = FlightLog(_tlog(tmp_path / "observer.tlog", [(0.0, 4), (6.0, 9)], 10.0), name="observer")
    (tmp_path / "firmware.lines").write_text("0.000\tArduCopter V4.7\n6.100\tEKF Failsafe: changed to LAND Mode\n")
    lines = FirmwareLines(tmp_path / "firmware.lines")
    (tmp_path / "results.csv").write_text('"time","x"\n0.0,0.0\n10.0,0.0\n')
    csv = expect.CsvColumns(tmp_path / "results.csv")
    entries = [{"mode": "LAND"}, {"mode": "LAND", "source": "observer", "after": 5.0, "within": 2.0},
               {"mode": "LAND", "source": "stack"}, {"statustext": "EKF Failsafe", "source": "firmware"},
               {"statustext": "EKF Failsafe", "source": "observer"}, {"value": "x", "max": 1.0, "source": "results"},
               {"value": "ATTITUDE.roll", "max": 0.1, "source": "observer"}]
    rec = expect.Recording([csv, stack, observer, lines])
    parsed = expect.parse(entries, "s.toml")
    rec.check(parsed, "s.toml")
    verdicts = expect.evaluate(parsed, rec)
    assert [v.passed for v in verdicts] == [False, True, False, True, False, True, True]
    assert verdicts[1].time_s == pytest.approx(6.0) and verdicts[3].time_s == pytest.approx(6.1)
    with pytest.raises(ScenarioError, match=r"s\.toml: expect\[0\]\.source: this run records no observer log"):
        expect.Recording([csv, stack]).check(expect.parse([{"mode": "LAND", "source": "observer"}], "s.toml"),
                                             "s.toml")
    with pytest.raises(ScenarioError, match=r"expect\[0\]\.source: the firmware recording has no mode events"):
        rec.check(expect.parse([{"mode": "LAND", "source": "firmware"}], "s.toml"), "s.toml")
    with pytest.raises(ScenarioError, match=r"expect\[0\]\.source: expected one of results, stack, observer, "
                                            r"firmware, got 'tlog'"):
        expect.parse([{"mode": "LAND", "source": "tlog"}], "s.toml")


def test_a_step_responses_oscillations_count_its_swings_through_the_band(tmp_path):
    """Second-order steps of 2 m (natural frequency 1 rad/s, in closed form): each extreme past the target is
    exp(-zeta pi / sqrt(1 - zeta^2)) of the one before, on the other side. Damping 0.4 swings once beyond a 5 %
    band (25.4 % over, then 6.5 % under, then 1.6 %); damping 0.1 rings: 8 swings (its first 9 extremes, 72.9 %
    down to 5.8 %, are beyond 5 %); a step that never reaches the target swings 0 times."""
    t = np.arange(0.0, 30.0, 0.01)
    tau = np.clip(t - 1.0, 0.0, None)
    cols = {}
    for name, zeta in (("damped", 0.4), ("ringing", 0.1)):
        wd = math.sqrt(1 - zeta ** 2)
        cols[name] = 2.0 * (1 - np.exp(-zeta * tau) * (np.cos(wd * tau) + zeta / wd * np.sin(wd * tau)))
    cols["short"] = 1.5 * (1 - np.exp(-tau))
    rows = "".join(",".join(repr(float(x)) for x in r) + "\n" for r in zip(t, *cols.values()))
    (tmp_path / "results.csv").write_text('"time",' + ",".join(f'"{c}"' for c in cols) + "\n" + rows)
    entries = [{"value": c, "response": "oscillations", "target": 2.0, "max": 2, "during": [1.0, 30.0]}
               for c in cols]
    recording = expect.Recording([expect.CsvColumns(tmp_path / "results.csv")])
    v = expect.evaluate(expect.parse(entries, "s.toml"), recording)
    assert [x.measured for x in v] == [1.0, 8.0, 0.0] and [x.passed for x in v] == [True, False, True]
    assert v[1].unit == "swings" and "8 swings through 2 +- 5 %" in v[1].detail
    wider = expect.parse([dict(entries[1], band=0.2)], "s.toml")  # 72.9, 53.1, 38.7, 28.2, 20.6 % beyond 20 %
    assert expect.evaluate(wider, recording)[0].measured == 4.0


def test_a_step_responses_rise_time_overshoot_and_settling_time(tmp_path):
    """A second-order step of 2 m from t = 1 s (damping 0.4, natural frequency 1 rad/s, in closed form): rise time
    10 to 90 %, overshoot past the target in % of the step, settling time into the band to stay, each bounded by
    min/max, in s and %; a response that never gets there is measured inf and fails; errors name the key."""
    t = np.arange(0.0, 30.0, 0.01)
    zeta, wn = 0.4, 1.0
    wd = wn * math.sqrt(1 - zeta ** 2)
    tau = np.clip(t - 1.0, 0.0, None)
    y = 2.0 * (1 - np.exp(-zeta * wn * tau) * (np.cos(wd * tau) + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * tau)))
    rows = "".join(f"{a!r},{b!r}\n" for a, b in zip(t.tolist(), y.tolist()))
    (tmp_path / "results.csv").write_text('"time","north"\n' + rows)
    entries = [{"value": "north", "response": "overshoot", "target": 2.0, "max": 30.0, "during": [1.0, 30.0]},
               {"value": "north", "response": "rise_time", "target": 2.0, "max": 2.0, "during": [1.0, 30.0]},
               {"value": "north", "response": "settling_time", "target": 2.0, "max": 10.0, "during": [1.0, 30.0]},
               {"value": "north", "response": "rise_time", "target": 3.0, "max": 5.0, "during": [1.0, 30.0],
                "name": "never there"}]
    parsed = expect.parse(entries, "s.toml")
    v = expect.evaluate(parsed, expect.Recording([expect.CsvColumns(tmp_path / "results.csv")]))
    overshoot = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2))  # 25.4 %: the closed form
    assert v[0].passed and v[0].measured == pytest.approx(overshoot, abs=0.1) and v[0].unit == "%"
    assert v[1].passed and 1.0 < v[1].measured < 2.0 and v[1].unit == "s"  # about 1.5 s for these
    settle = 3.912 / (zeta * wn)  # about ln(1 / 0.05) / (zeta wn) for a 5 % band: the envelope bound
    assert v[2].unit == "s" and 0.6 * settle < v[2].measured <= settle + 0.1 and v[2].passed == (v[2].measured <= 10)
    assert not v[3].passed and v[3].measured == math.inf and "never 90 %" in v[3].detail
    assert v[0].name == "overshoot of north to 2 <= 30 % during [1, 30] s"
    for entry, says in [({"value": "north", "response": "peak", "target": 2.0, "max": 1.0, "during": [0, 1]},
                         r"expect\[0\]\.response: expected one of rise_time, overshoot, settling_time"),
                        ({"value": "north", "response": "overshoot", "max": 1.0, "during": [0, 1]},
                         r"expect\[0\]\.response: needs target"),
                        ({"value": "north", "response": "overshoot", "target": 2.0, "max": 1.0},
                         r"expect\[0\]\.response: needs a window that begins at the step"),
                        ({"value": "north", "target": 2.0, "max": 1.0}, r"expect\[0\]\.target: goes with response")]:
        with pytest.raises(ScenarioError, match=says):
            expect.parse([entry], "s.toml")
