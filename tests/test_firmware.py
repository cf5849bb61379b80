"""Real autopilot firmware in the loop (slow; skipped without a build).

``FMULINK_ARDUCOPTER`` names an ArduCopter SITL binary (``build/sitl/bin/arducopter`` of an ArduPilot
checkout; its stock parameters are read from that checkout's
``Tools/autotest/default_params/copter.parm``, or from ``FMULINK_ARDUCOPTER_DEFAULTS``);
``FMULINK_PX4`` names a PX4 SITL build folder (``build/px4_sitl_default``, with ``bin/px4`` and
``etc``). Each test takes a free instance of the autopilot and its ports on 127.0.0.1
(:mod:`bridge.firmware.autopilot`: ArduPilot 5760 + 10N TCP and 9002 + 10N UDP; PX4 4560 + N TCP, 14540 + N
UDP). Each hand-started flight is the README's sequence: ``fmulink physics``
(or the firmware's own physics), the firmware, and ``fmulink stack`` flying a 10 m square at 5 m
(``ardupilot_square`` in GUIDED, ``px4_square`` in offboard), landing and disarming.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

from bridge.firmware.autopilot import Autopilot, claim_instance
from bridge.firmware.spec import READY_TEXT, FirmwareSpec
from fmulink.testing import start_firmware
from tests.conftest import REPO

ARDUCOPTER = os.environ.get("FMULINK_ARDUCOPTER")
PX4 = os.environ.get("FMULINK_PX4")
pytestmark = pytest.mark.slow
needs_arducopter = pytest.mark.skipif(not ARDUCOPTER, reason="FMULINK_ARDUCOPTER (an ArduCopter SITL binary) is not "
                                      "set: the firmware-in-the-loop flights need an in-session ArduPilot build")
needs_px4 = pytest.mark.skipif(not PX4, reason="FMULINK_PX4 (a PX4 SITL build folder) is not set: the "
                               "firmware-in-the-loop flights need an in-session PX4 build")


def _fmulink(*args, cwd: Path, log: Path):
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "fmulink", *args], cwd=cwd, env=env, stdout=log.open("w"),
                            stderr=subprocess.STDOUT)


def _until(ready, proc, what: str, timeout: float = 120.0) -> None:
    """Wait for ``ready()`` (polled), while ``proc`` runs, ``timeout`` s at most."""
    deadline = time.monotonic() + timeout
    while not ready():
        assert proc.poll() is None, f"{proc.args[:4]} ended (exit {proc.returncode}) before {what}"
        assert time.monotonic() < deadline, f"not within {timeout:g} s: {what}"
        time.sleep(0.1)


def _stop(*procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()


def _fly(tmp_path: Path, autopilot: str, scenario: str, own_model: str | None = None) -> dict:
    """The plugin's firmware (fmulink.testing.start_firmware: ``fmulink physics`` unless ``own_model``, the
    firmware's own physics; the firmware on a free instance) and ``fmulink stack`` flying ``scenario``;
    returns the stack's summary (the physics run folder is tmp/physics)."""
    fw = start_firmware(autopilot, tmp_path, model=own_model)
    try:
        stack = _fmulink("stack", "--scenario", scenario, "--link", fw.stack_url, "--system", str(fw.system), "--realtime",
                         "--tlog", str(tmp_path / "stack.tlog"), "--json", cwd=tmp_path, log=tmp_path / "stack.log")
        try:
            stack.wait(timeout=600)
        finally:
            _stop(stack)
        lines = (tmp_path / "stack.log").read_text().splitlines()
        print("\n".join(lines[-12:]))
        return json.loads(lines[-1])
    finally:
        fw.stop()


def _check_square(folder: Path) -> None:
    r = read_csv(folder / "results.csv")
    x, y, h = r["x"], r["y"], -r["z"]
    for cx, cy in ((10, 0), (10, 10), (0, 10)):
        assert np.min(np.hypot(x - cx, y - cy)) < 1.0  # every corner of the square flown
    cruise = h > 4.75
    assert cruise.sum() > 1000 and np.abs(h[cruise] - 5.0).max() < 0.5  # held at 5 m
    assert h[-1] < 0.05  # landed


@pytest.mark.parametrize("autopilot, scenario, own_model", [
    pytest.param("ardupilot", "ardupilot_square", None, marks=needs_arducopter, id="arducopter-fmulink_physics"),
    pytest.param("ardupilot", "ardupilot_square", "quad", marks=needs_arducopter, id="arducopter-own_physics"),
    pytest.param("px4", "px4_square", None, marks=needs_px4, id="px4-fmulink_physics"),
    pytest.param("px4", "px4_square", "sihsim_quadx", marks=needs_px4, id="px4-own_physics")])
def test_the_firmware_flies_the_square(tmp_path, autopilot, scenario, own_model):
    """The stack flies each firmware round the square, on fmulink's quadrotor physics (its recording: every
    corner, 5 m held, landed) and on the firmware's own."""
    summary = _fly(tmp_path, autopilot, scenario, own_model)
    assert summary["status"] == "ok" and summary["phase"] == "landed", summary
    if own_model is None:
        _check_square(tmp_path / "physics")


SQUARE_EXPECT = """
[[expect]]
name = "takes off to 5 m and holds it"
value = "altitude"
min = 4.5
max = 5.5
when = "eventually"
for = 10.0
[[expect]]
name = "flies the square"
value = "path_error"
max = {path}
path = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0], [0.0, 0.0]]
[[expect]]
name = "lands at home"
landed = [0.0, 0.0]
radius = {radius}
[[expect]]
crash = "never"
[[expect]]
armed = false
[[expect]]
mode = "{land}"
"""


# PX4 lands where it is when LAND begins, which the stack asks for at the last waypoint while the
# vehicle still cruises: it touched down 2.3 m past home (measured); ArduCopter within 1.5 m
@pytest.mark.parametrize("autopilot, scenario, mode, path, radius", [
    ("ardupilot", "ardupilot_square", "LAND", 2.0, 1.5), ("px4", "px4_square", "LAND", 3.0, 3.0)])
def test_firmware_flight_judged_by_expectations_through_the_plugin(fmulink_firmware, fmulink_expect, autopilot,
                                                                    scenario, mode, path, radius):
    """The plugin's firmware fixture (physics + firmware started and stopped for the test) and the
    stack flying the square, its tlog beside the physics' truth: the verdict checks the truth
    (altitude, path, landing, no crash) and the firmware's own events (disarmed, its LAND mode by
    the autopilot's name)."""
    fw = fmulink_firmware(autopilot)
    log = fw.folder.parent / "stack.log"
    stack = subprocess.Popen([sys.executable, "-m", "fmulink", "stack", "--scenario", scenario, "--link", fw.stack_url,
                              "--system", str(fw.system), "--realtime", "--tlog", str(fw.folder / "mavlink.tlog"),
                              "--json"],
                             stdout=log.open("w"), stderr=subprocess.STDOUT)
    try:
        stack.wait(timeout=600)
    finally:
        if stack.poll() is None:
            stack.kill()
    summary = json.loads(log.read_text().splitlines()[-1])
    assert summary["status"] == "ok" and summary["phase"] == "landed", summary
    verdicts = fmulink_expect(fw, SQUARE_EXPECT.replace("{land}", mode).replace("{path}", str(path))
                              .replace("{radius}", str(radius)))
    assert len(verdicts) == 6


# ---- one command: fmulink owns the physics, the firmware and the stack ([firmware], bridge.firmware.flight) -----


def _run_flight(tmp_path: Path, scenario: str, *args: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-m", "fmulink", *args, scenario, "--json"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=1200)
    assert "Traceback" not in proc.stderr, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1]) | {"exit": proc.returncode}


def _nothing_left(run: Path) -> None:
    """No process of the flight in ``run`` is left: none works in its folder (the firmware's working directory is
    the run's firmware/) or names it on its command line (the observer, the stack). (Not by claiming the
    flight's instance again: beside the other tests another flight may hold it by then.)"""
    run = str(run.resolve())
    deadline = time.monotonic() + 10  # the owned children are killed with their owner: gone within moments
    while True:
        left = []
        for proc in Path("/proc").iterdir():
            if not proc.name.isdigit() or int(proc.name) == os.getpid():
                continue
            try:
                cwd = os.readlink(proc / "cwd")
                cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:  # gone meanwhile, or not ours to read
                continue
            if cwd == run or cwd.startswith(run + "/") or run in cmd:
                left.append(f"{proc.name}: {cmd[:120]}")
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    assert not left, left


@pytest.mark.parametrize("autopilot", [pytest.param("ardupilot", marks=needs_arducopter),
                                       pytest.param("px4", marks=needs_px4)])
def test_one_command_flies_the_firmware_and_stops_everything(tmp_path, autopilot):
    """`fmulink run flights/X_square`: the physics, the firmware on a free instance and the stack, started
    in order, the square flown under the seed's wind, everything stopped once the stack has landed: a
    normal end said in ended_by, the firmware's state and log in the run folder, its verdicts."""
    name = "arducopter_square" if autopilot == "ardupilot" else "px4_square"
    s = _run_flight(tmp_path, f"flights/{name}", "run", "--seed", "3", "--out", str(tmp_path / "run"))
    assert s["status"] == "ok" and s["ended_by"]["by"] == "stack", s.get("error")
    assert s["stack"]["status"] == "ok" and s["stack"]["phase"] == "landed"
    assert s["firmware"]["autopilot"] == autopilot and s["drawn"]["plants.quad.start_values.wind_speed"] > 0
    assert len(s["expectations"]) == 5 and s["exit"] == (0 if s["expectations_failed"] == 0 else 1)
    run = tmp_path / "run"
    assert (run / "firmware.log").stat().st_size > 0 and (run / "mavlink.tlog").stat().st_size > 0
    assert any((run / "firmware").iterdir())  # its working directory (eeprom, parameters, logs) is the run's
    _nothing_left(run)
    r = read_csv(run / "results.csv")
    assert np.max(-r["z"]) > 4.0 and -r["z"][-1] < 0.1  # flew at about 5 m and landed


@pytest.mark.parametrize("autopilot", [pytest.param("ardupilot", marks=needs_arducopter),
                                       pytest.param("px4", marks=needs_px4)])
def test_the_shipped_failsafe_tests_pass_on_the_firmware(tmp_path, autopilot):
    """`fmulink test` of two of the shipped firmware flight tests, on 2 workers: GPS loss and the loss of the
    stack's link, each fault fired at its moment (the first corner), each failsafe that the firmware's
    parameters promise asserted; the link loss's heard by the observer, whose link no fault cuts."""
    base, cut = ("arducopter", "gcs_link_loss") if autopilot == "ardupilot" else ("px4", "offboard_loss")
    out = _run_flight(tmp_path, f"flight_tests/{base}/{cut}", "test", "--workers", "2", "--out", str(tmp_path / "s"),
                      f"flight_tests/{base}/gps_loss")
    assert out["exit"] == 0 and out["totals"] == {"passed": 2, "failed": 0, "error": 0, "skipped": 0}, out
    suite = json.loads((tmp_path / "s" / "suite.json").read_text())
    link = next(t for t in suite["tests"] if t["name"].endswith(cut))["flights"][0]
    s = json.loads((Path(link["folder"]) / "summary.json").read_text())
    assert s["events"][0]["name"] == "cut" and "waypoint 1" in s["flight_events"]
    assert s["events"][0]["time_s"] == pytest.approx(s["flight_events"]["waypoint 1"]["vehicle_s"], abs=0.5)
    from bridge.link.flight_log import FlightLog

    failsafe = next(e for e in s["expectations"] if e["kind"] == "mode")  # (its source: the observer)
    assert 'source = "observer"' in (REPO / "scenarios" / "flight_tests" / base / f"{cut}.toml").read_text()
    heard = FlightLog(Path(link["folder"]) / "observer.tlog", stamp="next").events("mode")  # the observer's own
    cut_at = s["events"][0]["time_s"]
    assert failsafe["passed"] and cut_at < failsafe["time_s"]
    assert (failsafe["time_s"], failsafe["measured"]) in heard
    assert (tmp_path / "s" / "report.html").is_file()


@needs_arducopter
def test_a_firmware_campaign_on_two_workers(tmp_path):
    """Two seeds of ArduCopter's square on two Dask workers: each run on its own instance and ports, in
    its own folder; the report's distribution, its worst seeds with their commands, JUnit per run and
    expectation."""
    out = _run_flight(tmp_path, "flights/arducopter_square", "campaign", "--seeds", "2", "--workers", "2",
                      "--no-isolate", "--out", str(tmp_path / "c"), "--junit", str(tmp_path / "c.xml"))
    assert out["failed"] == 0 and out["runs"] == 2, out
    summaries = [json.loads((Path(r["folder"]) / "summary.json").read_text()) for r in out["results"]]
    assert all(s["ended_by"]["by"] == "stack" for s in summaries)
    assert out["metrics"]["path_error"]["runs"] == 2 and Path(out["plot"]).is_file()
    import xml.etree.ElementTree as ET

    assert ET.parse(tmp_path / "c.xml").getroot()[0].get("tests") == str(2 * (1 + 5))


@needs_arducopter
def test_a_kept_arducopter_flies_a_campaign_to_the_verdicts_of_fresh_boots(tmp_path):
    """``[firmware] boot = "once"``: a campaign's second and third seeds fly the ArduCopter that the first
    booted (landed, disarmed, its vehicle carried back to the start), in fewer simulated seconds, each flight's
    times counted from its own start; every expectation of each seed has the verdict the same seed has on a
    firmware booted for it, its metrics within the firmware's determinism; nothing is left after the command."""
    text = (REPO / "scenarios" / "flights" / "arducopter_steps.toml").read_text()
    assert 'speedup = 10.0' in text
    runs = {}
    for boot in ("once", "each"):
        p = tmp_path / f"steps-{boot}.toml"
        p.write_text(text.replace('speedup = 10.0', f'speedup = 10.0\nboot = "{boot}"', 1))
        out = _run_flight(tmp_path, str(p), "campaign", "--seeds", "3" if boot == "once" else "2", "--seed", "1"
                          if boot == "once" else "2", "--out", str(tmp_path / boot))
        assert out["exit"] in (0, 1) and not out.get("errors"), out
        runs[boot] = {r["seed"]: json.loads((Path(r["folder"]) / "summary.json").read_text())
                      for r in out["results"]}
        _nothing_left(tmp_path / boot)
    once, each = runs["once"], runs["each"]
    assert [once[k]["firmware"]["flight_since_boot"] for k in (1, 2, 3)] == [1, 2, 3]
    assert once[1]["firmware"]["since_s"] == 0 < once[2]["firmware"]["since_s"] < once[3]["firmware"]["since_s"]
    assert all(once[k]["sim_time_s"] < once[1]["sim_time_s"] - 20 for k in (2, 3))  # no boot: 45 s of it
    for seed in (2, 3):
        kept, fresh = ({e["name"]: e for e in r[seed]["expectations"]} for r in (once, each))
        assert {n: e["passed"] for n, e in kept.items()} == {n: e["passed"] for n, e in fresh.items()}
        for n in ("path_error", "altitude_error", "landing_error"):
            assert abs(kept[n]["measured"] - fresh[n]["measured"]) < 0.15, (seed, n, kept[n], fresh[n])
        events = once[seed]["flight_events"]  # on the flight's own clock, as a fresh boot's
        assert 0 < events["takeoff"]["vehicle_s"] < once[seed]["sim_time_s"], events


@needs_arducopter
def test_arducopter_flies_the_same_flight_at_two_speedups(tmp_path):
    """Lockstep on fmulink's physics with the stack on the autopilot's clock: the same seed at speed-up 5
    and 20 is the same flight bit for bit until the stack's commands come (arming, at about 45 s), and the
    same flight after it, by its verdicts and within metres (the commands reach ArduCopter at a wall-clock
    moment, so the frame they land in differs with the machine's load: measured 0.58 m at most between 1x
    and 10x on a quiet machine, 2.5 m between 5x and 20x beside a test suite and two other flights)."""
    flights, events = {}, {}
    for speedup in (5, 20):
        p = tmp_path / f"square-{speedup}.toml"
        text = (REPO / "scenarios" / "flights" / "arducopter_square.toml").read_text()
        p.write_text(text.replace("speedup = 10.0 ", f"speedup = {speedup}.0 "))
        s = _run_flight(tmp_path, str(p), "run", "--out", str(tmp_path / f"run-{speedup}"))
        assert s["status"] == "ok" and s["stack"]["phase"] == "landed", s.get("error")
        assert s["expectations_failed"] == 0, s["expectations"]  # the same verdicts: every one passed
        flights[speedup] = read_csv(tmp_path / f"run-{speedup}" / "results.csv")
        events[speedup] = {k: v["vehicle_s"] for k, v in s["flight_events"].items()}
    a, b = flights[5], flights[20]
    n = min(len(a), len(b))
    d = np.sqrt((a["x"][:n] - b["x"][:n]) ** 2 + (a["y"][:n] - b["y"][:n]) ** 2 + (a["z"][:n] - b["z"][:n]) ** 2)
    boot = np.searchsorted(a["time"], 30.0)  # its boot and EKF alignment (it arms at about 45 s)
    assert boot > 30_000 and np.all(d[:boot] == 0.0)  # the same bits until the stack's commands come
    assert d.max() < 5.0  # the same flight, within the firmware's determinism
    assert events[5].keys() == events[20].keys()  # the same flight events, at about the same vehicle times (the
    assert all(abs(events[5][k] - events[20][k]) < 2.0 for k in events[5]), events  # run's tail after its
    # disarm is wall-clock: the stack's exit, a fraction of a second, is 4x more simulated time at 20x than at 5x


@needs_arducopter
def test_three_arducopter_instances_fly_a_formation_on_one_master(tmp_path):
    """flights/arducopter_formation: three ArduCopter instances on free instances and their ports, their
    three quadrotor FMUs on one master (one clock), one stack process flying the V in GUIDED: every
    vehicle landed, the separation kept, every process stopped."""
    s = _run_flight(tmp_path, "flights/arducopter_formation", "run", "--out", str(tmp_path / "run"))
    assert s["status"] == "ok" and s["ended_by"]["by"] == "stack", s.get("error")
    assert [v["phase"] for v in s["stack"]["vehicles"]] == ["landed"] * 3
    assert s["expectations_failed"] == 0, s["expectations"]
    instances = [v["instance"] for v in s["firmware"]["vehicles"].values()]
    assert len(set(instances)) == 3 and s["fleet"]["min_separation"] > 2.0
    _nothing_left(tmp_path / "run")
    r = read_csv(tmp_path / "run" / "results.csv")
    for name in ("lead", "left", "right"):
        assert np.max(-r[f"{name}.z"]) > 4.0 and -r[f"{name}.z"][-1] < 0.1  # each flew at about 5 m and landed


@needs_px4
def test_two_px4_instances_fly_a_formation_on_one_master(tmp_path):
    """flights/px4_formation: two PX4 instances on free instances and their ports, their quadrotor FMUs on
    one master (wall-clock pace until both answer, then one lockstep), one stack process flying the pair in
    offboard: both landed, the separation kept, every process stopped."""
    s = _run_flight(tmp_path, "flights/px4_formation", "run", "--out", str(tmp_path / "run"))
    assert s["status"] == "ok" and s["ended_by"]["by"] == "stack", s.get("error")
    assert [v["phase"] for v in s["stack"]["vehicles"]] == ["landed"] * 2
    assert s["expectations_failed"] == 0, s["expectations"]
    instances = [v["instance"] for v in s["firmware"]["vehicles"].values()]
    assert len(set(instances)) == 2 and s["fleet"]["min_separation"] > 2.0
    vehicles = s["physics"]["vehicles"]
    assert all(v["controls"] > 1000 for v in vehicles.values())  # each answered its sensors, step after step
    _nothing_left(tmp_path / "run")
    r = read_csv(tmp_path / "run" / "results.csv")
    for name in ("lead", "wing"):
        assert np.max(-r[f"{name}.z"]) > 4.0 and -r[f"{name}.z"][-1] < 0.1  # each flew at about 5 m and landed


def _process_in(work: Path) -> int | None:
    """The pid of the process whose working directory is ``work`` (an Autopilot's: run/firmware/NAME)."""
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and Path(os.readlink(proc / "cwd")) == work:
                return int(proc.name)
        except OSError:
            continue
    return None


def _flying(results: Path, column: str) -> bool:
    """The recorded altitude in ``column`` (NED z) has passed 1 m: the fleet is up, in lockstep."""
    try:
        lines = results.read_text().splitlines()
    except OSError:
        return False
    if len(lines) < 3:
        return False
    at = [c.strip('"') for c in lines[0].split(",")].index(column)
    return any(-float(line.split(",")[at]) > 1.0 for line in lines[-20:-1] if line.count(",") == lines[0].count(","))


@pytest.mark.parametrize("autopilot, victim", [pytest.param("ardupilot", "left", marks=needs_arducopter),
                                               pytest.param("px4", "wing", marks=needs_px4)])
def test_a_fleet_vehicle_whose_firmware_dies_ends_the_flight_naming_it(tmp_path, autopilot, victim):
    """One instance of a flying formation killed (SIGKILL): the flight ends with one error naming that vehicle
    and its signal (not a peer that stopped after it, its lockstep gone), every vehicle's recording kept up to
    the end, marked incomplete, and every instance stopped and free again."""
    name = "arducopter_formation" if autopilot == "ardupilot" else "px4_formation"
    run = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "fmulink", "run", f"flights/{name}", "--out", str(run), "--json"],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 600
        while not _flying(run / "results.csv", f"{victim}.z"):
            assert proc.poll() is None and time.monotonic() < deadline, "the formation never flew"
            time.sleep(0.1)
        pid = _process_in((run / "firmware" / victim).resolve())
        assert pid is not None, f"no process runs in {run / 'firmware' / victim}"
        os.kill(pid, 9)
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 2 and "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"fmulink: error: firmware: {victim}'s {autopilot} (instance "), err
    assert "ended by itself (signal 9)" in lines[0] and f"firmware-{victim}.log" in lines[0], err
    s = json.loads(out.strip().splitlines()[-1])
    assert s["status"] == "incomplete" and s["complete"] is False, s
    r = read_csv(run / "results.csv")
    names = list(s["firmware"]["vehicles"])
    assert all(f"{n}.z" in r.dtype.names for n in names) and np.max(-r[f"{victim}.z"]) > 1.0
    assert r["time"][-1] >= s["sim_time_s"] - 1.0  # recorded to the end (a second of rows at most in a buffer)
    _nothing_left(run)


@pytest.mark.parametrize("autopilot", [pytest.param("ardupilot", marks=needs_arducopter),
                                       pytest.param("px4", marks=needs_px4)])
def test_hand_started_fleet_on_one_fmulink_physics(tmp_path, autopilot):
    """The three-terminal way, for a fleet: `fmulink physics --scenario flights/X_formation` serves every
    instance on one master (ArduPilot JSON on 9002 + 10 N, PX4 on TCP 4560 + N, from --port), the instances
    started by hand (-I N / -i N, consecutive), and `fmulink stack --scenario ...` flies them: all land, the
    physics ends when they stop."""
    import tomllib

    import tomli_w

    name = "arducopter_formation" if autopilot == "ardupilot" else "px4_formation"
    raw = tomllib.loads((REPO / "scenarios" / "flights" / f"{name}.toml").read_text())
    names = [v["name"] for v in raw["fleet"]["vehicles"]]
    claimed = [claim_instance(autopilot)]
    for _ in names[1:]:  # the port rule: the fleet's instances are consecutive
        claimed.append(claim_instance(autopilot, claimed[-1].number + 1))
    raw["firmware"]["instances"] = [i.number for i in claimed]  # the stack's links: these instances' ports
    raw.pop("expect")
    (tmp_path / "fleet.toml").write_text(tomli_w.dumps(raw))
    spec = FirmwareSpec(autopilot=autopilot)
    binary = spec.located()
    autopilots = [Autopilot(spec, binary, inst, tmp_path, n) for inst, n in zip(claimed, names)]
    physics = _fmulink("physics", "--autopilot", autopilot, "--scenario", str(tmp_path / "fleet.toml"), "--port",
                       str(claimed[0].ports.physics), "--out", str(tmp_path / "run"), "--json", cwd=tmp_path,
                       log=tmp_path / "physics.log")
    try:
        server = "ArduPilot" if autopilot == "ardupilot" else "PX4"
        _until(lambda: f"waiting for {server} on" in (tmp_path / "physics.log").read_text(), physics, "the physics listens")
        for a in autopilots:
            a.start()
        if autopilot == "ardupilot":  # each steps once its stack is on its SERIAL0
            for a in autopilots:
                _until(lambda a=a: a.said(READY_TEXT), physics, f"{a.name} listens on SERIAL0")
        stack = _fmulink("stack", "--scenario", str(tmp_path / "fleet.toml"), "--realtime", "--json", cwd=tmp_path,
                         log=tmp_path / "stack.log")
        stack.wait(timeout=600)
        summary = json.loads((tmp_path / "stack.log").read_text().splitlines()[-1])
        assert summary["status"] == "ok" and [v["phase"] for v in summary["vehicles"]] == ["landed"] * len(names), \
            summary
    finally:
        for a in autopilots:
            a.stop()
        try:
            physics.wait(30)  # it ends by itself once every instance has stopped
        finally:
            _stop(physics)
            for i in claimed:
                i.release()
    s = json.loads((tmp_path / "physics.log").read_text().splitlines()[-1])
    assert s["status"] == "ok" and s["ended_by"]["by"] == "autopilot", s
    assert set(s["physics"]["vehicles"]) == set(names)
    r = read_csv(tmp_path / "run" / "results.csv")
    for n in names:
        assert np.max(-r[f"{n}.z"]) > 4.0 and -r[f"{n}.z"][-1] < 0.1
