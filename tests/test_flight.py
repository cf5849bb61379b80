"""Firmware flights in one command (``[firmware]``, bridge.firmware.autopilot and bridge.firmware.flight), as far as they go
without a firmware build: the table, the instance and port rules, and an autopilot that dies or never
becomes ready (a stand-in script as the firmware binary: one clear error with the tail of its log, the
run folder kept, no process left, the instance free again). Flights of real ArduCopter and PX4 are in
tests/test_firmware.py."""

from __future__ import annotations

import json
import os
import stat
import textwrap
import time
from pathlib import Path

import pytest

from base.errors import FmulinkError, ScenarioError
from bridge import scenario as sc
from bridge.firmware.autopilot import claim_instance, command
from bridge.firmware.spec import parse_firmware, ports, system_id
from tests.conftest import assert_one_line_error

FLIGHT = sc.builtin_path("flights/arducopter_square")


def _flight(tmp_path: Path, firmware: str, extra: str = "") -> Path:
    text = FLIGHT.read_text().replace('autopilot = "ardupilot"   #', f'path = "{firmware}"\n{extra}\nautopilot = "ardupilot"   #')
    p = tmp_path / "flight.toml"
    p.write_text(text)
    return p


def _script(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "fake-arducopter"
    p.write_text("#!/bin/sh\n" + textwrap.dedent(body))
    p.chmod(p.stat().st_mode | stat.S_IXUSR)
    parm = tmp_path / "copter.parm"
    parm.write_text("FRAME_CLASS 1\n")
    return p


def test_ports_follow_each_autopilots_instance_rules():
    a, p = ports("ardupilot", 2), ports("px4", 2)
    assert (a.physics, a.mavlink, a.stack_url("ardupilot")) == (9022, 5780, "tcpout://127.0.0.1:5780")
    assert (p.physics, p.mavlink, p.stack_url("px4")) == (4562, 14542, "udpin://127.0.0.1:14542")
    assert system_id("px4", 2) == 3 and system_id("ardupilot", 2) == 1


def test_instances_are_claimed_once_and_free_again_on_release():
    first = claim_instance("ardupilot")
    second = claim_instance("ardupilot")
    try:
        assert first.number != second.number
        with pytest.raises(FmulinkError, match="no free ardupilot instance"):
            claim_instance("ardupilot", first.number)
    finally:
        first.release()
        second.release()
    again = claim_instance("ardupilot", first.number)
    again.release()


def test_firmware_table_errors_name_the_key(tmp_path):
    for bad, needle in ((dict(autopilot="betaflight"), "firmware.autopilot"), (dict(autopilot="ardupilot", speedup=0.5),
                        "firmware.speedup"), (dict(autopilot="px4", instance=99), "firmware.instance"),
                        (dict(autopilot="px4", params={"SYS_X": "a"}), "firmware.params.SYS_X"),
                        (dict(autopilot="px4", colour=1), "firmware.colour"),
                        (dict(autopilot="ardupilot", boot="twice"), "firmware.boot"),
                        (dict(autopilot="px4", boot="once"), "firmware.boot")):
        with pytest.raises(ScenarioError, match=needle.replace(".", r"\.")):
            parse_firmware(bad, "f.toml", tmp_path)
    text = FLIGHT.read_text()
    for change, needle in ((text.replace('[physics]\nautopilot = "ardupilot"', '[physics]\nautopilot = "px4"'),
                            "physics.autopilot is 'px4'"),
                           (text + '\n[vehicle]\nprofile = "uav"\n', "a firmware flight's vehicle is the autopilot")):
        p = tmp_path / "s.toml"
        p.write_text(change)
        with pytest.raises(ScenarioError, match=needle):
            sc.load(p)


def test_a_kept_autopilot_flies_only_flights_that_differ_in_live_parameters(tmp_path):
    """boot = "once": the flights a booted firmware may fly are those whose table is its own but for the
    parameters the firmware reads while it runs (ArduPilot's ATC_*, PSC_*), which the stack then sets."""
    base = {"autopilot": "ardupilot", "boot": "once", "params": {"SIM_WIND_SPD": 0, "PSC_POSXY_P": 1.0}}
    key = parse_firmware(base, "f.toml", tmp_path).boot_key()
    live = dict(base, params={"SIM_WIND_SPD": 0, "PSC_POSXY_P": 2.0, "ATC_RAT_RLL_P": 0.1})
    assert parse_firmware(live, "f.toml", tmp_path).boot_key() == key
    for other in (dict(base, params={"SIM_WIND_SPD": 3, "PSC_POSXY_P": 1.0}), dict(base, speedup=5.0),
                  dict(base, args=["--wipe"])):
        assert parse_firmware(other, "f.toml", tmp_path).boot_key() != key
    from bridge.stack.spec import parse_stack

    assert parse_stack({"set_params": {"PSC_POSXY_P": 1.5}}, "f.toml").set_params == {"PSC_POSXY_P": 1.5}
    for bad, needle in (({"X": "a"}, "stack.set_params.X"), ({"A_NAME_LONGER_THAN_16": 1}, "set_params.A_NAME"),
                        ({"PSC_POSXY_P": float("nan")}, "set_params.PSC_POSXY_P")):
        with pytest.raises(ScenarioError, match=needle.replace(".", r"\.")):
            parse_stack({"set_params": bad}, "f.toml")


def test_the_command_lines_follow_the_table(tmp_path):
    spec = parse_firmware({"autopilot": "ardupilot", "speedup": 20, "params": {"SIM_RATE_HZ": 400},
                           "defaults": ["copter.parm"]}, "f.toml", tmp_path)
    (tmp_path / "copter.parm").write_text("")
    cmd, env = command(spec, tmp_path / "arducopter", 3, tmp_path)
    assert cmd[:6] == [str(tmp_path / "arducopter"), "--model", "JSON:127.0.0.1", "--speedup", "20", "--defaults"]
    assert cmd[6] == f"{tmp_path / 'copter.parm'},{tmp_path / 'fmulink.parm'}" and cmd[7:] == ["-I", "3"] and not env
    assert (tmp_path / "fmulink.parm").read_text() == "SIM_RATE_HZ 400\n"
    px4 = parse_firmware({"autopilot": "px4", "speedup": 0, "params": {"COM_RC_IN_MODE": 4}}, "f.toml", tmp_path)
    cmd, env = command(px4, tmp_path / "build", 1, tmp_path)
    assert cmd == [str(tmp_path / "build" / "bin" / "px4"), "-i", "1", "-d", str(tmp_path / "build" / "etc")]
    assert env == {"PX4_SIM_MODEL": "none_iris", "PX4_PARAM_COM_RC_IN_MODE": "4"}  # speed 0: no speed factor


def test_a_flight_without_its_firmware_says_how_to_name_it(cli, tmp_path, monkeypatch):
    env = {k: v for k, v in os.environ.items() if k != "FMULINK_ARDUCOPTER"}
    import subprocess
    import sys

    from tests.conftest import REPO

    proc = subprocess.run([sys.executable, "-m", "fmulink", "run", "flights/arducopter_square", "--out",
                           str(tmp_path / "run")], env=dict(env, PYTHONPATH=str(REPO)), capture_output=True, text=True,
                          timeout=120)
    assert_one_line_error(proc, "firmware.path", "FMULINK_ARDUCOPTER", "--firmware PATH")


def _instances(*commands: Path) -> list[int]:
    """The ArduPilot instances (-I N) of the firmware command lines in ``commands`` (another fmulink run on the
    machine may hold others: only those the test's own run took are its to check)."""
    out = []
    for c in commands:
        args = c.read_text().split()
        out.append(int(args[args.index("-I") + 1]))
    return out


def _no_process_left(folder: Path) -> None:
    pid = int((folder / "firmware" / "pid").read_text())
    for _ in range(50):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    raise AssertionError(f"the firmware's process {pid} is still there")


def test_a_firmware_that_dies_is_one_error_with_its_log(cli, tmp_path):
    fake = _script(tmp_path, """\
        echo $$ > pid
        echo "SITL: cannot open eeprom.bin"
        exit 3
        """)
    flight = _flight(tmp_path, str(fake), 'defaults = ["copter.parm"]')
    proc = cli("run", str(flight), "--out", str(tmp_path / "run"), "--json")
    line = assert_one_line_error(proc, "firmware: ardupilot ended by itself (exit 3) before it was ready",
                                 "cannot open eeprom.bin")
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["status"] == "error", line
    assert (tmp_path / "run" / "firmware.log").is_file() and (tmp_path / "run" / "firmware" / "command").is_file()
    _no_process_left(tmp_path / "run")
    claim_instance("ardupilot", _instances(tmp_path / "run" / "firmware" / "command")[0]).release()  # free again


def test_a_firmware_that_never_becomes_ready_is_stopped(cli, tmp_path):
    fake = _script(tmp_path, """\
        echo $$ > pid
        echo "starting"
        exec sleep 600
        """)
    flight = _flight(tmp_path, str(fake), 'defaults = ["copter.parm"]\nready_timeout = 1.0')
    proc = cli("run", str(flight), "--out", str(tmp_path / "run"))
    assert_one_line_error(proc, "firmware: ardupilot was not listening on TCP", "within 1 s", "starting")
    _no_process_left(tmp_path / "run")


@pytest.mark.slow
def test_a_campaign_whose_workers_lack_the_firmware_fails_each_run_clearly(tmp_path):
    """Two Dask workers without the firmware: every seed fails at once with the error naming the variable
    (not a hang), the campaign exits 2 and reports each."""
    import subprocess
    import sys

    from tests.conftest import REPO

    env = {k: v for k, v in os.environ.items() if k != "FMULINK_ARDUCOPTER"}
    proc = subprocess.run([sys.executable, "-m", "fmulink", "campaign", "flights/arducopter_square", "--seeds", "2",
                           "--workers", "2", "--out", str(tmp_path / "c"), "--json"], env=dict(env, PYTHONPATH=str(REPO)),
                          capture_output=True, text=True, timeout=300)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert proc.returncode == 2 and out["failed"] == 2 and "Traceback" not in proc.stderr
    assert all("FMULINK_ARDUCOPTER" in r["error"] for r in out["results"])
    assert [w["seed"] for w in out["worst"]] == [1, 2] and all("fmulink run" in w["command"] for w in out["worst"])


@pytest.mark.slow
def test_a_stack_that_ends_before_the_flight_ends_it_at_once(cli, tmp_path):
    """A stand-in firmware that says it listens on SERIAL0 but does not: the stack cannot connect and ends;
    the flight ends at once with the stack's error (not after the firmware's ready timeout), nothing left."""
    fake = _script(tmp_path, """\
        echo $$ > pid
        echo "Waiting for connection ...."
        exec sleep 600
        """)
    flight = _flight(tmp_path, str(fake), 'defaults = ["copter.parm"]\nready_timeout = 100.0\nstop_timeout = 1.0')
    t0 = time.monotonic()
    proc = cli("run", str(flight), "--out", str(tmp_path / "run"))
    assert time.monotonic() - t0 < 60
    assert_one_line_error(proc, "the stack ended before the flight began (exit 2)", "tcpout://127.0.0.1:")
    _no_process_left(tmp_path / "run")


# ---- nothing left behind: kill -9 and SIGTERM of the commands that own firmware --------------------------


STUBBORN = """\
    trap '' TERM INT
    echo "$@" >> "$(dirname "$0")/commands"
    echo $$ >> "$(dirname "$0")/pids"
    echo "Waiting for connection ...."
    exec sleep 600
    """  # a firmware that ignores SIGTERM (as ArduCopter SITL does while it waits for its physics)


def _descendants(pid: int) -> set[int]:
    """Every process below ``pid`` now (from /proc's children lists)."""
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = [int(c) for c in (task / "children").read_text().split()]
            except OSError:
                continue
            for k in kids:
                if k not in out:
                    out.add(k)
                    todo.append(k)
    return out


def _alive(pids) -> list[int]:
    left = []
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
        except OSError:
            continue
        if state != "Z":  # a zombie has ended (its parent reaps it)
            left.append(pid)
    return left


def _gone(pids, seconds: float = 20.0) -> list[int]:
    """The processes of ``pids`` still running after ``seconds`` (polled: [] as soon as all have ended)."""
    deadline = time.monotonic() + seconds
    while (left := _alive(pids)) and time.monotonic() < deadline:
        time.sleep(0.1)
    return left


def _started(tmp_path: Path, args: list[str], n: int = 1):
    """``fmulink ARGS`` in a process of its own, once ``n`` stand-in firmwares have started (their pids)."""
    import subprocess
    import sys

    from tests.conftest import REPO

    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "fmulink", *args], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pids = tmp_path / "pids"
    deadline = time.monotonic() + 120
    while not (pids.exists() and len(pids.read_text().split()) >= n):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    return proc


@pytest.mark.parametrize("command", ["run", "campaign", "test", "tune"])
def test_kill_9_of_a_flight_leaves_no_firmware_no_worker_and_no_port(tmp_path, command):
    """``kill -9`` of ``fmulink run``, of ``fmulink campaign --workers 2``, of ``fmulink test --workers 2`` and
    of ``fmulink tune --param ... --workers 2`` (its first boot) while their firmware (a stand-in that ignores
    SIGTERM) runs: the kernel ends every process they started (firmware, stack, observer, Dask workers),
    and the instances' ports are free again."""
    import signal

    fake = _script(tmp_path, STUBBORN)
    flight = _flight(tmp_path, str(fake), 'defaults = ["copter.parm"]\nready_timeout = 100.0\nstop_timeout = 1.0')
    args = {"run": ["run", str(flight), "--out", str(tmp_path / "run")],
            "campaign": ["campaign", str(flight), "--seeds", "4", "--workers", "2", "--out", str(tmp_path / "c")],
            "test": ["test", str(flight), "--seeds", "4", "--workers", "2", "--out", str(tmp_path / "t")],
            "tune": ["tune", str(flight), "--param", "PSC_POSXY_P=0.5:2", "--objective", "sim_time_s", "--workers", "2", "--out",
                     str(tmp_path / "u")]}[command]
    proc = _started(tmp_path, args, n=2 if command in ("campaign", "test") else 1)
    below = _descendants(proc.pid)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    firmware = [int(p) for p in (tmp_path / "pids").read_text().split()]
    assert not _gone(firmware + sorted(below)), (firmware, sorted(below))
    for line in (tmp_path / "commands").read_text().splitlines():  # every instance the run took is free again
        args = line.split()
        claim_instance("ardupilot", int(args[args.index("-I") + 1])).release()  # (its lock and its ports)


@pytest.mark.parametrize("command, workers", [("campaign", None), ("campaign", 2), ("test", 2)])
@pytest.mark.slow
def test_sigterm_of_a_campaign_or_suite_stops_its_flights_and_reports_what_finished(tmp_path, command, workers):
    """SIGTERM (as Ctrl-C) of a campaign or a suite while its flights run: they are stopped, nothing is left
    behind, the report of what finished is written marked incomplete, and the command exits 130 saying so."""
    import signal

    fake = _script(tmp_path, STUBBORN)
    flight = _flight(tmp_path, str(fake), 'defaults = ["copter.parm"]\nready_timeout = 100.0\nstop_timeout = 1.0')
    proc = _started(tmp_path, [command, str(flight), "--seeds", "6", "--out", str(tmp_path / "c"), "--json",
                               *(["--workers", str(workers)] if workers else [])], n=workers or 1)
    below = _descendants(proc.pid)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.startswith("fmulink: ")]
    assert len(lines) == 1 and lines[0].startswith("fmulink: interrupted after "), err
    report = json.loads((tmp_path / "c" / ("report.json" if command == "campaign" else "suite.json")).read_text())
    flown = report["runs"] if command == "campaign" else [f for t in report["tests"] for f in t["flights"]]
    assert report["complete"] is False and len(report["not_run"]) + len(flown) == 6
    assert json.loads(out.strip().splitlines()[-1])["status"] == "incomplete"
    firmware = [int(p) for p in (tmp_path / "pids").read_text().split()]
    assert not _gone(firmware + sorted(below)), (firmware, sorted(below))


def test_the_observer_records_the_autopilot_and_stamps_its_output_lines(tmp_path):
    """The flight's observer (bridge.firmware.observer) on a TCP port of a stand-in autopilot speaking real
    MAVLink 2 bytes (pymavlink's codec): it asks for SYSTEM_TIME on its own link, not as a ground station
    (its heartbeat: system 250, MAV_TYPE_GENERIC); it records what the autopilot says in its tlog, which
    expectations read as the observer's log; it stamps the firmware's new output lines with the vehicle
    time heard; and it ends when the autopilot closes the link."""
    import socket
    import threading

    from pymavlink.dialects.v20 import ardupilotmega as m

    from bridge.firmware.observer import Observer
    from bridge.link.flight_log import FirmwareLines, FlightLog

    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    log = tmp_path / "firmware.log"
    log.write_text("booting\n")
    heard: list = []

    def autopilot():
        conn, _ = server.accept()
        mav, rx = m.MAVLink(None, 1, 1), m.MAVLink(None, 255, 0)
        conn.settimeout(2.0)
        try:
            end = time.monotonic() + 3.0
            while time.monotonic() < end and not any(h.get_type() == "COMMAND_LONG" for h in heard):
                heard.extend(rx.parse_buffer(conn.recv(4096)) or [])  # its heartbeat, then its request
            for k in range(20):  # 2 s of the vehicle's clock, 0.1 s apart
                t_ms = 10_000 + 100 * k
                mode = 9 if k >= 10 else 4  # GUIDED, then LAND
                if k == 10:
                    with log.open("a") as f:
                        f.write("EKF Failsafe: changed to LAND Mode\n")
                    conn.sendall(mav.statustext_encode(m.MAV_SEVERITY_CRITICAL, b"EKF Failsafe").pack(mav))
                conn.sendall(mav.system_time_encode(0, t_ms).pack(mav) + mav.heartbeat_encode(
                    m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_ARDUPILOTMEGA,
                    m.MAV_MODE_FLAG_SAFETY_ARMED | m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode, 4).pack(mav))
                time.sleep(0.1)  # the observer reads the log between two frames
        finally:
            conn.close()

    t = threading.Thread(target=autopilot, daemon=True)
    t.start()
    obs = Observer(f"tcpout://127.0.0.1:{port}", tmp_path / "observer.tlog", 1, log, tmp_path / "firmware.lines", 5.0)
    obs.run()  # until the stand-in closes its end
    t.join(5.0)
    server.close()
    asked = [h for h in heard if h.get_type() == "COMMAND_LONG"]
    beat = next(h for h in heard if h.get_type() == "HEARTBEAT")
    assert asked and asked[0].command == m.MAV_CMD_SET_MESSAGE_INTERVAL and asked[0].param1 == 2  # SYSTEM_TIME
    assert beat.get_srcSystem() == 250 and beat.type == m.MAV_TYPE_GENERIC and beat.autopilot == m.MAV_AUTOPILOT_INVALID
    flight = FlightLog(tmp_path / "observer.tlog", name="observer", stamp="next")
    assert [v for _, v in flight.events("mode")] == ["GUIDED", "LAND"]
    assert flight.events("mode")[1][0] == pytest.approx(11.1)  # on the vehicle's clock: the SYSTEM_TIME after it
    lines = FirmwareLines(tmp_path / "firmware.lines").events("statustext")
    assert [text for _, text in lines] == ["booting", "EKF Failsafe: changed to LAND Mode"]
    assert 10.9 <= lines[1][0] <= 11.2  # stamped with the vehicle time heard when it came
