"""Fleets: many uav vehicles in one co-simulation, one stack flying them all over MAVLink in lockstep
(bridge.fleet, bridge.fleet_spec; the shipped scenarios/fleet_square.toml)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fmpy.util import read_csv
from pymavlink import mavutil

from base.errors import ScenarioError
from bridge import scenario as sc
from bridge.fleet import encounters, separation
from bridge.sitl import execute

FLEET = sc.builtin_path("fleet_square").read_text()


def _fleet(tmp_path, text: str = FLEET, name: str = "fleet.toml"):
    p = tmp_path / name
    p.write_text(text)
    return sc.load(p)


def test_three_vehicles_fly_their_own_squares_on_one_clock(tmp_path):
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


def test_a_fleet_run_is_the_same_bit_for_bit_again_and_over_any_transport(tmp_path):
    first = execute(sc.load("fleet_square"), tmp_path / "a")
    again = execute(sc.load("fleet_square"), tmp_path / "b")
    inproc = execute(sc.load("fleet_square").with_simulation(transport="inproc"), tmp_path / "c")
    assert first.summary["status"] == again.summary["status"] == inproc.summary["status"] == "ok"
    data = [(tmp_path / d / "results.csv").read_bytes() for d in "abc"]
    assert data[0] == data[1] == data[2]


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


def test_encounters_are_stretches_closer_than_the_radius():
    t = np.arange(6.0)
    best = np.array([3.0, 0.5, 0.4, 2.0, 0.9, 5.0])
    pair = np.array([[0, 1], [0, 1], [0, 1], [1, 2], [1, 2], [0, 2]])
    got = encounters(t, best, pair, ["a", "b", "c"], 1.0)
    assert got == [{"from_s": 1.0, "to_s": 2.0, "closest": 0.4, "pair": ["a", "b"], "at_s": 2.0},
                   {"from_s": 4.0, "to_s": 4.0, "closest": 0.9, "pair": ["b", "c"], "at_s": 4.0}]


@pytest.mark.parametrize("change, needle", [
    (("count = 3", "count = 0"), "fleet.count: expected 1..250"),
    (("count = 3", "count = 251"), "fleet.count: expected 1..250"),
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


def test_the_fleet_cli_run_and_its_json(cli, tmp_path):
    proc = cli("run", "fleet_square", "--stop-time", "10", "--out", str(tmp_path / "run"), "--json")
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    assert proc.returncode == 1 and s["status"] == "ok"  # at 10 s the first vehicle is not back yet: a verdict
    assert s["fleet"]["vehicles"] == 3 and s["steps"] == 200 and (tmp_path / "run" / "plot.png").stat().st_size > 0
