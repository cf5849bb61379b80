"""Fleets: many uav vehicles in one co-simulation, one stack flying them all over MAVLink in lockstep
(bridge.fleet, its rooms and bridge.fleet.spec; the shipped scenarios/fleet_square.toml)."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from fmpy.util import read_csv
from pymavlink import mavutil

from base.errors import ScenarioError
from bridge import scenario as sc
from cosim.observers import separation
from bridge.fleet.separation import encounters
from bridge.sitl import execute
from tests.conftest import assert_one_line_error

FLEET = sc.builtin_path("fleet_square").read_text()


def _fleet(tmp_path, text: str = FLEET, name: str = "fleet.toml"):
    p = tmp_path / name
    p.write_text(text)
    return sc.load(p)


def test_three_vehicles_fly_their_own_squares_on_one_clock(tmp_path, capsys):
    """Each vehicle its own uav FMU (its own seed), start, system id and link; each reaches its own
    corners; the separation is measured and judged."""
    out = execute(sc.load("fleet_square"), tmp_path / "run")
    s = out.summary
    assert s["status"] == "ok" and s["expectations_failed"] == 0, s.get("error")
    r = read_csv(tmp_path / "run" / "results.csv")
    for i, v in enumerate(("v1", "v2", "v3")):
        x, y = r[f"{v}.px"], r[f"{v}.py"]
        assert abs(y[0] - 4.0 * i) < 1e-9 and x[0] == 0.0  # its start
        assert np.min(np.hypot(x - 6.0, y - (4.0 * i + 3.0))) < 0.6  # its own far corner
        assert np.hypot(x[-1], y[-1] - 4.0 * i) < 0.5  # back home
    assert not np.array_equal(r["v1.px_meas"] - r["v1.px"], r["v2.px_meas"] - r["v2.px"])  # own noise seeds
    paths = np.stack([np.stack([r[f"{v}.px"], r[f"{v}.py"]], axis=1) for v in ("v1", "v2", "v3")], axis=1)
    best, _ = separation(paths)
    assert s["fleet"]["min_separation"] == pytest.approx(best.min()) and s["fleet"]["encounters"] == []
    (sep,) = [e for e in s["expectations"] if e["name"] == "the vehicles keep 1 m apart"]
    assert sep["measured"] == pytest.approx(best.min())
    systems = set()
    log = mavutil.mavlink_connection(str(tmp_path / "run" / "mavlink.tlog"))
    while (m := log.recv_match(type="HEARTBEAT")) is not None:
        systems.add(m.get_srcSystem())
    assert systems == {1, 2, 3}  # each vehicle its own system id (the lockstep stack sends no heartbeat)
    assert (tmp_path / "run" / "scenario.toml").read_text().count("[plants.") == 1  # the fleet as written
    # events per vehicle from the fleet's one tlog (fmulink check on the folder): each vehicle was armed and in
    # OFFBOARD; system 4 is no vehicle of this fleet; a MESSAGE.field column mixes the vehicles: refused
    from fmulink.cli import main

    later = tmp_path / "later.toml"
    later.write_text(f'include = ["{sc.builtin_path("fleet_square")}"]\n' + "".join(
        f'[[expect]]\nmode = "OFFBOARD"\nsystem = {n}\n[[expect]]\narmed = true\nsystem = {n}\n' for n in (1, 2, 3, 4)))
    assert main(["check", str(tmp_path / "run"), str(later), "--json"]) == 1
    verdicts = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["expectations"]
    assert [v["passed"] for v in verdicts] == [True] * 6 + [False] * 2
    later.write_text(f'include = ["{sc.builtin_path("fleet_square")}"]\n[[expect]]\nvalue = "LOCAL_POSITION_NED.z"\n'
                     'max = 0.0\n')
    assert main(["check", str(tmp_path / "run"), str(later)]) == 2
    assert "a fleet's MAVLink log holds every vehicle's messages" in capsys.readouterr().err


def test_a_fleet_run_is_the_same_bit_for_bit_again_and_over_any_transport(tmp_path):
    first = execute(sc.load("fleet_square"), tmp_path / "a")
    again = execute(sc.load("fleet_square"), tmp_path / "b")
    inproc = execute(sc.load("fleet_square").with_simulation(transport="inproc"), tmp_path / "c")
    assert first.summary["status"] == again.summary["status"] == inproc.summary["status"] == "ok"
    data = [(tmp_path / d / "results.csv").read_bytes() for d in "abc"]
    assert data[0] == data[1] == data[2]


@pytest.mark.parametrize("flavour, link", [("px4", "shared"), ("ardupilot", "per_vehicle")])
def test_the_steady_steps_fast_lanes_fly_the_run_the_general_handling_flies(tmp_path, monkeypatch, flavour, link):
    """A flying vehicle's one setpoint a step (Vehicle._position_setpoint) and its stack's two telemetry
    messages (Stack._frame_read) are taken by lanes of their own; on a shared link a datagram of them is
    taken whole (bridge.fleet.lanes: read as columns, checked at once); and a poll's position targets'
    inputs are set at once (FleetLaws). With every lane closed (everything through ``handle``) and each
    vehicle applying its own inputs, the run is the same, bit for bit, and the same commands were counted;
    the lanes took most steps (ArduCopter's takeoff and climb, and the frames a heartbeat joined, went the
    general way), on a shared link the datagram lanes."""
    from bridge.fleet.vehicles import FleetLaws
    from bridge.fleet.lanes import FrameLane, SetpointLane
    from bridge.stack.client import Stack
    from bridge.vehicle.endpoint import Vehicle

    text = FLEET.replace('flavour = "px4"', f'flavour = "{flavour}"').replace("separation_radius = ", f'link = "{link}"\nseparation_radius = ')
    taken = {"setpoint": 0, "frame": 0, "setpoints whole": 0, "frames whole": 0}

    def counted(cls, name, key):
        method = getattr(cls, name)

        def wrapped(*a):
            taken[key] += 1
            return method(*a)
        monkeypatch.setattr(cls, name, wrapped)

    counted(Vehicle, "_take_position", "setpoint")  # by either lane
    counted(Stack, "_take_frame", "frame")
    counted(Vehicle, "took_position", "setpoints whole")  # by the datagram lane
    counted(Stack, "took_frame", "frames whole")
    fast = execute(_fleet(tmp_path, text), tmp_path / "fast").summary
    monkeypatch.setattr(Vehicle, "_position_setpoint", lambda self, m: False)
    monkeypatch.setattr(Stack, "_frame_read", lambda self, a, b: False)
    for closed in (FleetLaws, SetpointLane, FrameLane):  # each vehicle's own inputs, each datagram read as messages
        monkeypatch.setattr(closed, "fits", staticmethod(lambda members: False))
    general = execute(_fleet(tmp_path, text), tmp_path / "general").summary
    assert fast["status"] == general["status"] == "ok", (fast.get("error"), general.get("error"))
    assert (tmp_path / "fast" / "results.csv").read_bytes() == (tmp_path / "general" / "results.csv").read_bytes()
    counts = lambda s: [(v["steps"], v["commands"], v["rejected_setpoints"], v["foreign"])  # noqa: E731
                        for v in s["mavlink"]["vehicles"]]
    assert counts(fast) == counts(general)
    assert fast["mavlink"]["stack_frames"] == general["mavlink"]["stack_frames"]
    for a, b in zip(fast["mavlink"]["vehicles"], general["mavlink"]["vehicles"]):  # a stale answer follows a frame
        if a["resends"] == b["resends"]:  # sent again, and that follows the wall clock (a stalled machine resends)
            assert a["stale_commands"] == b["stale_commands"]

    def positions(run):  # what each vehicle reported, altitude included (sent again when re-requested: once)
        log, out = mavutil.mavlink_connection(str(tmp_path / run / "mavlink.tlog")), set()
        while (m := log.recv_match(type="LOCAL_POSITION_NED")) is not None:
            out.add((m.get_srcSystem(), m.time_boot_ms, m.x, m.y, m.z))
        return sorted(out)

    assert positions("fast") == positions("general")
    steps = 3 * fast["mavlink"]["vehicles"][0]["steps"]
    assert steps * 0.6 < taken["setpoint"] <= steps and steps * 0.6 < taken["frame"] <= steps, (taken, steps)
    whole = (taken["setpoints whole"], taken["frames whole"])
    assert all(steps * 0.6 < n for n in whole) if link == "shared" else whole == (0, 0), (taken, steps)


@pytest.mark.parametrize("stepping", ["auto", "python"])
def test_each_vehicles_altitude_is_recorded_as_it_reports_it_and_judged(tmp_path, stepping):
    """A uav vehicle's altitude is its own (its plant moves in the plane): recorded beside its plant as ``pz``
    (``v1.pz``, ...), each sample what that step's LOCAL_POSITION_NED reported (the tlog, as a ground station
    sees it), through the takeoff's climb, on the fleet's compiled step and in Python; an expectation judges
    it, and the shipped fleets plot it (their tracks name it: the altitude panel)."""
    text = FLEET.replace("stop_time = 40.0", "stop_time = 5.0").replace(
        '[[expect]]\nname = "the first vehicle reaches its last corner"\nvalue = "hypot(v1.px, v1.py)"\nmax = 0.5\n'
        'when = "at_end"\n', '[[expect]]\nname = "v3 climbs to 2 m"\nvalue = "v3.pz"\nmax = -1.99\nwhen = "eventually"\n')
    text = text.replace("seed = 1\n", f'seed = 1\nstepping = "{stepping}"\n', 1) if stepping == "python" else text
    s = execute(_fleet(tmp_path, text), tmp_path / "run").summary
    assert s["status"] == "ok" and s["expectations_failed"] == 0, (s.get("error"), s["expectations"])
    assert s["stepping"] == ("python" if stepping == "python" else "compiled"), s["stepping_reason"]
    r = read_csv(tmp_path / "run" / "results.csv")
    reported = {}
    log = mavutil.mavlink_connection(str(tmp_path / "run" / "mavlink.tlog"))
    while (m := log.recv_match(type="LOCAL_POSITION_NED")) is not None:
        reported[(m.get_srcSystem(), m.time_boot_ms)] = m.z
    ms = np.rint(r["time"] * 1000).astype(int).tolist()
    for system, v in enumerate(("v1", "v2", "v3"), start=1):
        pz = r[f"{v}.pz"]
        assert pz[0] == 0.0 and pz.min() == pytest.approx(-2.0) and len(set(pz.tolist())) > 20  # on the ground, up
        assert [float(np.float32(z)) for z in pz[1:]] == [reported[(system, t)] for t in ms[1:]]  # the climb too
    assert tuple(sc.load("fleet_square").track) == ("px", "py", "pz")


def test_vehicles_that_cross_are_an_encounter_and_fail_the_separation(tmp_path):
    """Two vehicles sent through each other's start: the encounter is recorded with its pair, and the
    separation expectation fails with the closest distance."""
    text = FLEET.replace("count = 3\nspacing = [0.0, 4.0]", "count = 2\nspacing = [0.0, 4.0]\nmissions = "
                         "[[[0.0, 4.0]], [[0.0, 0.0]]]").replace("stop_time = 40.0", "stop_time = 20.0")
    text = text.replace('[[expect]]\nname = "the first vehicle reaches its last corner"\nvalue = "hypot(v1.px, '
                        'v1.py)"\nmax = 0.5\nwhen = "at_end"\n', "")
    s = execute(_fleet(tmp_path, text), tmp_path / "run").summary
    (enc, *_) = s["fleet"]["encounters"]
    assert enc["pair"] == ["v1", "v2"] and enc["closest"] < 1.0 and enc["from_s"] < enc["at_s"] <= enc["to_s"]
    assert s["expectations_failed"] == 1 and s["expectations"][0]["measured"] == pytest.approx(s["fleet"]["min_separation"])


def test_a_flying_fleet_is_kept_out_of_the_collectors_passes_and_given_back():
    """bridge.fleet.polling.frozen: what exists when the fleet starts is frozen out of the cyclic collector while it
    flies, and given back after (also when the run ends with an error)."""
    import gc

    from bridge.fleet.polling import frozen

    assert gc.get_freeze_count() == 0
    with frozen():
        assert gc.get_freeze_count() > 0
    assert gc.get_freeze_count() == 0
    with pytest.raises(RuntimeError):
        with frozen():
            raise RuntimeError("a vehicle failed")
    assert gc.get_freeze_count() == 0


def test_encounters_are_stretches_closer_than_the_radius():
    t = np.arange(6.0)
    best = np.array([3.0, 0.5, 0.4, 2.0, 0.9, 5.0])
    pair = np.array([[0, 1], [0, 1], [0, 1], [1, 2], [1, 2], [0, 2]])
    got = encounters(t, best, pair, ["a", "b", "c"], 1.0)
    assert got == [{"from_s": 1.0, "to_s": 2.0, "closest": 0.4, "pair": ["a", "b"], "at_s": 2.0},
                   {"from_s": 4.0, "to_s": 4.0, "closest": 0.9, "pair": ["b", "c"], "at_s": 4.0}]


@pytest.mark.parametrize("change, needle", [
    (("count = 3", "count = 0"), "fleet.count: expected 1..4000 (links, or shared links of 250), got 0"),
    (("count = 3", "count = 4001"), "fleet.count: expected 1..4000"),
    (("count = 3\nspacing = [0.0, 4.0]", 'vehicles = [{ name = "a", start = [0, 0] }, { name = "a", start = [0, 4] }]'),
     "fleet.vehicles: two vehicles are named 'a'"),
    (("count = 3", "count = 3\nmissions = [[[1.0, 1.0]]]"), "fleet.missions: expected one waypoint array per vehicle"),
    (("spacing = [0.0, 4.0]", "spacing = [0.0]"), "fleet.spacing: expected [north, east]"),
    (('transport = "udp"', 'transport = "direct"'), "fleet: a fleet flies over MAVLink"),
    (("count = 3", "count = 3\nvehicles = []"), "fleet.count: give count (with spacing) or vehicles"),
])
def test_fleet_table_errors_name_the_key(tmp_path, change, needle):
    with pytest.raises(ScenarioError) as e:
        _fleet(tmp_path, FLEET.replace(*change))
    assert needle in str(e.value), str(e.value)


def test_past_250_shared_vehicles_take_the_next_link():
    """MAVLink system ids are 1..250 to a link: vehicle 251 starts again at 1, on the second shared link."""
    from bridge.fleet.spec import links_of
    from bridge.fleet.spec import parse_fleet

    f = parse_fleet({"count": 501, "link": "shared"}, "t.toml")
    assert f.n_links == 3 and [f.link_of(i) for i in (0, 249, 250, 499, 500)] == [0, 0, 1, 1, 2]
    assert [v.system for v in f.vehicles[248:252]] == [249, 250, 1, 2]
    assert links_of(f, "udpin://127.0.0.1:14600") == [f"udpin://127.0.0.1:{14600 + k}" for k in range(3)]
    one = parse_fleet({"count": 250, "link": "shared"}, "t.toml")
    assert one.n_links == 1 and links_of(one, "loopback://fleet") == ["loopback://fleet"]


def test_a_fleet_of_260_on_two_shared_links_flies(tmp_path):
    """Past 250 vehicles the next shared link: 260 uav vehicles, system ids 1..250 and 1..10 on two links, all
    stepped on one clock; every vehicle flew its own mission (its square, moved by its start)."""
    text = (FLEET.split("[[expect]]")[0].replace("count = 3", "count = 260\nlink = \"shared\"")
            .replace("stop_time = 40.0", "stop_time = 4.0") + '[output]\nrecord = ["uav.px", "uav.py"]\ntrack = ["px", "py"]\n')
    out = execute(_fleet(tmp_path, text), tmp_path / "run")
    assert out.summary["status"] == "ok", out.summary.get("error")
    vehicles = out.summary["mavlink"]["vehicles"]
    assert len(vehicles) == 260 and all(v["steps"] == out.summary["steps"] == 80 for v in vehicles)
    assert all(v["commands"] >= 40 for v in vehicles)  # each flew (its setpoints applied), not only kept alive
    r = read_csv(tmp_path / "run" / "results.csv")
    assert np.all(np.diff(r["v260.px"]) >= -1e-9) and r["v260.px"][-1] > 0.5 and r["v1.px"][-1] > 0.5
    systems = set()
    log = mavutil.mavlink_connection(str(tmp_path / "run" / "mavlink.tlog"))
    while (m := log.recv_match(type="HEARTBEAT")) is not None:
        systems.add(m.get_srcSystem())
    assert systems == set(range(1, 251))  # the second link's ten are 1..10 again


def test_the_fleet_cli_run_and_its_json(cli, tmp_path):
    proc = cli("run", "fleet_square", "--stop-time", "10", "--out", str(tmp_path / "run"), "--json")
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    assert proc.returncode == 1 and s["status"] == "ok"  # at 10 s the first vehicle is not back yet: a verdict
    assert s["fleet"]["vehicles"] == 3 and s["steps"] == 200 and (tmp_path / "run" / "plot.png").stat().st_size > 0


def test_a_served_fleet_past_the_last_port_is_one_error_naming_it(cli, tmp_path):
    """Three vehicles served a link each from port 65534 would need 65536: refused before any link opens."""
    proc = cli("vehicle", "--scenario", "fleet_square", "--link", "udpin://127.0.0.1:65534", "--lockstep", "--out",
               str(tmp_path / "run"))
    assert_one_line_error(proc, "udpin://127.0.0.1:65534: a fleet of 3 vehicles, a link each from this port",
                          "needs ports up to 65536")


@pytest.mark.parametrize("killed", ["vehicle", "stack"])
def test_a_fleets_side_whose_peer_is_killed_ends_by_itself_naming_a_vehicle(tmp_path, killed):
    """`fmulink stack` flying a fleet served by `fmulink vehicle`, in lockstep, two processes, one of them killed
    (SIGKILL, no goodbye) while they fly: the other ends by itself once it has heard nothing for [vehicle]
    peer_timeout, with one error naming a vehicle and its link, exit 2, no traceback; the vehicles' recording is
    kept, marked incomplete, when they are the ones left."""
    import os
    import re
    import signal
    import socket
    import subprocess
    import sys

    from tests.conftest import REPO

    scenario = tmp_path / "fleet.toml"
    scenario.write_text(FLEET.replace("[vehicle]\n", "[vehicle]\npeer_timeout = 1.0\n", 1)
                        .replace("stop_time = 40.0", "stop_time = 100000.0"))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cli = [sys.executable, "-m", "fmulink"]
    run = tmp_path / "run"
    stack = subprocess.Popen(cli + ["stack", "--scenario", str(scenario), "--link", f"udpin://127.0.0.1:{port}",
                                    "--lockstep"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
    vehicle = None
    try:
        deadline = time.monotonic() + 60
        while True:  # the stack listens
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                try:
                    probe.bind(("127.0.0.1", port))
                except OSError:
                    break
            assert stack.poll() is None and time.monotonic() < deadline, stack.communicate()
            time.sleep(0.05)
        vehicle = subprocess.Popen(cli + ["vehicle", "--scenario", str(scenario), "--link", f"udpout://127.0.0.1:{port}",
                                          "--lockstep", "--out", str(run), "--json"], env=env, stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True, start_new_session=True)
        while not ((run / "results.csv").exists() and (run / "results.csv").stat().st_size > 20_000):
            assert vehicle.poll() is None and stack.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)  # flying: rows past the first second are on disk
        gone, left = (vehicle, stack) if killed == "vehicle" else (stack, vehicle)
        os.killpg(gone.pid, signal.SIGKILL)
        gone.communicate(timeout=30)
        out, err = left.communicate(timeout=60)
    finally:
        for p in (stack, vehicle):
            if p is not None and p.poll() is None:
                p.kill()
                p.communicate(timeout=30)
    assert left.returncode == 2 and "Traceback" not in err, err
    last = err.strip().splitlines()[-1]
    if killed == "vehicle":
        assert last.startswith(f"fmulink: error: udpin://127.0.0.1:{port}: nothing from the vehicle v"), err
        assert "for 1 s ([vehicle] peer_timeout): it is gone (the stack was flying" in last, last
    else:
        assert re.match(r"fmulink: error: v\d on udpout://127\.0\.0\.1:\d+: no command for step \d+ .* within 1 s: "
                        r"the stack is gone$", last), last
        s = json.loads(out.strip().splitlines()[-1])
        assert s["status"] == "incomplete" and s["complete"] is False and s["steps"] > 20, s
        assert json.loads((run / "summary.json").read_text())["complete"] is False


def test_a_ground_station_on_the_shared_link_sees_the_fleet_and_flies_one_vehicle(fmulink_vehicle, tmp_path):
    """`fmulink vehicle` serving the fleet on one link (as QGroundControl and MAVProxy see a fleet): a
    pymavlink ground station hears three systems, arms system 2, puts it in offboard and sends it a
    setpoint: system 2 flies there, the others stay disarmed where they started."""
    p = tmp_path / "fleet.toml"
    p.write_text(FLEET.replace("separation_radius = 1.0", 'separation_radius = 1.0\nlink = "shared"'))
    vehicle = fmulink_vehicle(p, stop_time=120)
    gcs = mavutil.mavlink_connection(vehicle.url, source_system=255, source_component=190)
    beats: dict[int, object] = {}
    deadline = time.monotonic() + 30
    while len(beats) < 3 and time.monotonic() < deadline:
        m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        if m is not None:
            beats[m.get_srcSystem()] = m
    assert set(beats) == {1, 2, 3}

    def ack(command: int) -> int:
        for _ in range(50):
            m = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
            if m is not None and m.command == command and m.get_srcSystem() == 2:
                return m.result
        raise AssertionError(f"no COMMAND_ACK for {command} from system 2")

    def setpoint():
        gcs.mav.set_position_target_local_ned_send(0, 2, 1, 1, 0x0DF8, 3.0, 4.0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0)

    for _ in range(10):  # a setpoint stream before offboard, as PX4 wants
        setpoint()
    gcs.mav.command_long_send(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)  # ARM_DISARM system 2
    assert ack(400) == 0
    gcs.mav.command_long_send(2, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0)  # DO_SET_MODE offboard
    assert ack(176) == 0
    where: dict[int, tuple] = {}
    armed: dict[int, bool] = {}
    t0 = time.monotonic()
    while time.monotonic() - t0 < 20:
        setpoint()
        m = gcs.recv_match(type=["LOCAL_POSITION_NED", "HEARTBEAT"], blocking=True, timeout=0.1)
        if m is None:
            continue
        if m.get_type() == "HEARTBEAT":
            armed[m.get_srcSystem()] = bool(m.base_mode & 128)
        else:
            where[m.get_srcSystem()] = (m.x, m.y)
        if 2 in where and np.hypot(where[2][0] - 3.0, where[2][1] - 4.0) < 0.3:
            break
    assert np.hypot(where[2][0] - 3.0, where[2][1] - 4.0) < 0.3, where  # system 2 flew to its setpoint
    assert np.hypot(*where[1]) < 0.3 and np.hypot(where[3][0], where[3][1] - 8.0) < 0.3  # the others did not
    assert armed.get(2) is True and armed.get(1) is False and armed.get(3) is False
    summary = vehicle.stop()
    assert summary["fleet"]["vehicles"] == 3 and summary["link"] == "shared"


# ---- formations (controllers/formation.py) --------------------------------------------------------

FORMATION = sc.builtin_path("fleet_formation").read_text()


def test_a_v_formation_follows_its_leader_in_its_slots(tmp_path):
    s = execute(sc.load("fleet_formation"), tmp_path / "run").summary
    assert s["status"] == "ok" and s["expectations_failed"] == 0, s["expectations"]
    r = read_csv(tmp_path / "run" / "results.csv")
    end = r["time"] > 40.0  # the leader has arrived; the followers have taken their slots beside it
    for name, (dn, de) in (("left", (-2.0, -2.0)), ("right", (-2.0, 2.0))):
        gap = np.hypot(r[f"{name}.px"] - r["lead.px"] - dn, r[f"{name}.py"] - r["lead.py"] - de)
        assert gap[end].max() < 0.6, (name, gap[end].max())


def test_a_virtual_structure_moves_its_reference_along_the_path(tmp_path):
    text = FORMATION.replace('formation = "leader_follower"', 'formation = "virtual_structure"\nformation_speed = 0.8')
    s = execute(_fleet(tmp_path, text), tmp_path / "run").summary
    assert s["status"] == "ok", s.get("error")
    r = read_csv(tmp_path / "run" / "results.csv")
    for name, (dn, de) in (("lead", (0.0, 0.0)), ("left", (-2.0, -2.0)), ("right", (-2.0, 2.0))):
        assert np.hypot(r[f"{name}.px"][-1] - dn, r[f"{name}.py"][-1] - 10.0 - de) < 0.6  # the path's end + slot
    mid = np.searchsorted(r["time"], 10.0)  # 8 m along the path at 0.8 m/s: (8, 0) + the slot
    assert np.hypot(r["lead.px"][mid] - 8.0, r["lead.py"][mid]) < 1.5


def test_the_separation_rule_keeps_two_vehicles_apart(tmp_path):
    """Two slots 0.5 m apart: without the rule the two come within 0.2 m of each other; with avoid_radius 2 m
    the follower is pushed aside and the closest they come is about 1 m (measured: 0.20 and 0.97 m)."""
    base = (FORMATION.replace('formation_offsets = [[0.0, 0.0], [-2.0, -2.0], [-2.0, 2.0]]',
                              'formation_offsets = [[0.0, 0.0], [0.0, 0.5]]')
            .replace('vehicles = [{ name = "lead", start = [0.0, 0.0] }, { name = "left", start = [-2.0, -2.0] },\n'
                     '            { name = "right", start = [-2.0, 2.0] }]', 'count = 2\nspacing = [0.0, 3.0]')
            .replace('value = "hypot(lead.px, lead.py - 10)"', 'value = "hypot(v1.px, v1.py - 10)"'))
    gaps = {}
    for radius in (0.0, 2.0):
        s = execute(_fleet(tmp_path, base.replace("avoid_radius = 1.5", f"avoid_radius = {radius}"), f"f{radius}.toml"),
                    tmp_path / f"run-{radius}").summary
        gaps[radius] = s["fleet"]["min_separation"]
    assert gaps[0.0] < 0.5 and gaps[2.0] > 0.8, gaps


def test_formation_reference_and_deflection():
    from controllers.formation import Formation

    f = Formation("virtual_structure", [(0, 0), (0, 1)], [(4.0, 0.0), (4.0, 3.0)], speed=1.0, avoid_radius=2.0)
    assert f.reference(10.0) == ((0.0, 0.0), False) and f.reference(15.0) == ((4.0, 1.0), False)
    assert f.reference(30.0) == ((4.0, 3.0), True)
    f.positions = {0: (0.0, 0.0), 1: (0.0, 1.5)}
    assert f.deflected(0, (1.0, 0.0)) == (1.0, -0.5)  # pushed away from slot 1 by 2 - 1.5


def test_path_frame_offsets_turn_with_the_leg():
    """formation_frame = "path": an offset [ahead, right] of the current leg: 2 m to the right of a leg
    heading north is 2 m east, of a leg heading east 2 m south; the default keeps north/east."""
    from controllers.formation import Formation

    f = Formation("virtual_structure", [(0, 0), (0, 2)], [(4.0, 0.0), (4.0, 3.0)], frame="path")
    f.reference(0.0)
    assert f.offset(1) == pytest.approx((0.0, 2.0))  # the first leg heads north
    f.reference(5.0)  # 5 m along: on the second leg, heading east
    assert f.offset(1) == pytest.approx((-2.0, 0.0))
    assert Formation("virtual_structure", [(0, 0), (0, 2)], [(4.0, 0.0), (4.0, 3.0)]).offset(1) == (0.0, 2.0)


def test_a_v_in_the_path_frame_turns_at_the_corner(tmp_path):
    """The V behind its leader in the path frame: on the leg east its wings are west of the leader (behind
    it), where the north/east V would have them south."""
    text = (FORMATION.replace('formation = "leader_follower"', 'formation = "leader_follower"\nformation_frame = "path"')
            .replace("waypoints = [[10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]", "waypoints = [[10.0, 0.0], [10.0, 12.0]]")
            .replace('value = "hypot(lead.px, lead.py - 10)"', 'value = "hypot(lead.px - 10, lead.py - 12)"'))
    s = execute(_fleet(tmp_path, text), tmp_path / "run").summary
    assert s["status"] == "ok" and s["expectations_failed"] == 0, s["expectations"]
    r = read_csv(tmp_path / "run" / "results.csv")
    end = r["time"] > 50.0  # the leader at its last waypoint, on the leg east: [-2, -2] is behind and left
    for name, (dn, de) in (("left", (2.0, -2.0)), ("right", (-2.0, -2.0))):  # left: north-west, right: south-west
        gap = np.hypot(r[f"{name}.px"] - r["lead.px"] - dn, r[f"{name}.py"] - r["lead.py"] - de)
        assert gap[end].max() < 0.6, (name, gap[end].max())


@pytest.mark.parametrize("change, needle", [
    (('formation = "leader_follower"', 'formation = "leader_follower"\nformation_frame = "body"'),
     "formation_frame must be one of"),
    (("formation_offsets = [[0.0, 0.0], [-2.0, -2.0], [-2.0, 2.0]]", "formation_offsets = [[0.0, 0.0], [-2.0, -2.0]]"),
     "stack.formation_offsets: the formation has 2 slots for 3 vehicles"),
    (('formation = "leader_follower"', 'formation = "swarm"'), "formation must be one of"),
])
def test_formation_errors_name_the_key(tmp_path, change, needle):
    with pytest.raises(Exception) as e:
        s = _fleet(tmp_path, FORMATION.replace(*change))
        execute(s, tmp_path / "run")
    assert needle in str(e.value), str(e.value)


def test_a_formation_without_a_fleet_is_refused(tmp_path):
    text = FORMATION[:FORMATION.index("[fleet]")] + FORMATION[FORMATION.index("[[expect]]"):]
    with pytest.raises(ScenarioError, match="'formation' flies a fleet"):
        _fleet(tmp_path, text)


# ---- a fleet of ArduPilot instances on one master (bridge.physics.ardupilot.JsonFleet) ----------------


def test_a_json_fleet_steps_once_every_instance_has_sent_its_frame(tmp_path):
    """Two ArduPilot stand-ins (its servo packets, as SIM_JSON.cpp sends them) on one master: no step until
    both have sent the next frame, each gets its own vehicle's state (its own start), a repeated frame is
    answered again without a step; when they stop, the run ends normally."""
    import socket
    import threading
    from dataclasses import replace

    from bridge.physics.ardupilot import servo_packet
    from bridge.physics.ardupilot import JsonFleetDriver
    from cosim.run import execute as execute_run
    from tests.test_physics import Client, state

    text = (sc.builtin_path("ardupilot_quadrotor").read_text()
            + '\n[fleet]\ncount = 2\nspacing = [0.0, 5.0]\n\n[stack]\ncontroller = "waypoints"\n')
    text = text.replace("[physics]", '[firmware]\nautopilot = "ardupilot"\n\n[physics]')
    scenario = _fleet(tmp_path, text).with_simulation(stop_ns=int(60e9))
    ports = []
    for _ in range(2):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    physics = replace(scenario.section("physics"), peer_timeout=2.0, wait=10.0)  # > the 0.3 s "no step" wait, with margin
    driver = JsonFleetDriver(physics, ports)
    driver.bind()  # listening before the stand-ins send (as the flight binds before it starts the firmware)
    out = {}

    def serve():
        try:
            out["outcome"] = execute_run(scenario, tmp_path / "run", driver)
        except Exception as e:  # handed to the test thread
            out["error"] = e

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    a, b = Client(ports[0]), Client(ports[1])
    a.sock.sendto(servo_packet(1000, 0, [1000] * 4), a.addr)  # a's first frame: unanswered until b's comes too
    first_b = state(b.frame(0, [1000] * 4))
    a.sock.settimeout(10.0)
    first_a = state(a.sock.recv(65536))
    assert first_a["position"][1] == 0.0 and first_b["position"][1] == 5.0  # each its own start
    a.sock.sendto(servo_packet(1000, 1, [1000] * 4), a.addr)  # a's next frame waits for b's: no step yet
    a.sock.settimeout(0.3)
    with pytest.raises(TimeoutError):
        a.sock.recv(65536)
    r_b = state(b.frame(1, [1000] * 4))  # b's frame completes the step: both are answered
    a.sock.settimeout(10.0)
    r_a = state(a.sock.recv(65536))
    assert r_a["timestamp"] == r_b["timestamp"] == pytest.approx(0.001)
    again = state(b.frame(1, [1000] * 4))  # a frame sent again: the same reply, no step
    assert again == r_b
    t.join(15)
    s = out["outcome"].summary
    assert s["status"] == "ok" and s["steps"] == 1 and s["ended_by"]["by"] == "autopilot"
    # frame 1 sent twice, and frame 0 again for each time a loaded machine answered it after the 0.3 s resend
    assert s["physics"]["vehicles"]["v2"]["resent"] == b.sent - 2
    r = read_csv(tmp_path / "run" / "results.csv")
    assert list(r["v2.y"]) == [5.0, 5.0]


def test_fmulink_check_judges_a_fleet_run_folder_again(cli, tmp_path):
    execute(sc.load("fleet_square"), tmp_path / "run")
    proc = cli("check", str(tmp_path / "run"), "--json")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    first = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert proc.returncode == 0 and out["expectations"] == first["expectations"]


def test_separation_is_the_closest_pair_of_every_sample():
    """cosim.observers.separation against every pair's distance taken one by one, in the plane and in space,
    with a vehicle's missing (NaN) samples left out."""
    rng = np.random.default_rng(3)
    for dims in (2, 3):
        paths = rng.normal(0.0, 10.0, (40, 9, dims))
        paths[5, 2] = np.nan  # a vehicle with no position in one sample
        paths[7] = np.nan  # and a sample with none
        grid = np.stack(np.meshgrid(np.arange(3.0), np.arange(3.0)), axis=-1).reshape(9, 2)
        paths[9, :, :2] = grid[rng.permutation(9)]  # many pairs equally close: the first in index order
        paths[9, :, 2:] = 0.0
        best, pair = separation(paths)
        for t in range(len(paths)):
            dist = {(i, j): float(np.sqrt(np.sum((paths[t, j] - paths[t, i]) ** 2)))
                    for i in range(9) for j in range(i + 1, 9)}
            finite = {k: d for k, d in dist.items() if np.isfinite(d)}
            if not finite:
                assert best[t] == np.inf and tuple(pair[t]) == (0, 0)
                continue
            closest = min(finite, key=finite.get)
            assert best[t] == finite[closest] and tuple(pair[t]) == closest
