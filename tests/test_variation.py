"""Seeded variation (cosim.variation): scenario values drawn per seed from declared distributions,
recorded in the summary; campaigns draw again per seed and report the expectations' distribution."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

from base.errors import ScenarioError
from bridge import scenario as sc
from fmulink.cli import main

VARIED = """
[simulation]
stop_time = 4.0
step = 0.05
seed = 5

[plants.uav]
fmu = "uav"
start_values = { lambda_x = { uniform = [-1.0, 1.0] }, lambda_y = { normal = [0.0, 0.3] } }

[[events]]
time = { uniform = [0.5, 1.5] }
set = "uav.v_cmd"
value = { choice = [0.5, 1.0, 1.5] }
"""


def write(tmp_path: Path, text: str, name: str = "v.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_values_are_drawn_per_seed_and_key_and_recorded(tmp_path):
    p = write(tmp_path, VARIED)
    a, b, c = sc.load(p), sc.load(p), sc.load(p).with_simulation(seed=6)
    assert a.drawn == b.drawn and set(a.drawn) == {"plants.uav.start_values.lambda_x",
                                                   "plants.uav.start_values.lambda_y", "events[0].time",
                                                   "events[0].value"}
    assert c.drawn != a.drawn and c.simulation.seed == 6
    assert -1 <= a.drawn["plants.uav.start_values.lambda_x"] <= 1 and a.drawn["events[0].value"] in (0.5, 1.0, 1.5)
    assert a.plants[0].start_values["lambda_x"] == a.drawn["plants.uav.start_values.lambda_x"]
    assert a.events[0].time_ns == round(a.drawn["events[0].time"] * 1e9)
    # a draw depends on its own key and the seed only: another distribution elsewhere changes nothing
    more = write(tmp_path, VARIED.replace('fmu = "uav"', 'fmu = "uav"\nevery = { choice = [1] }'), "more.toml")
    assert {k: v for k, v in sc.load(more).drawn.items() if k in a.drawn} == a.drawn
    # over many seeds the draws follow their distributions
    xs = np.array([sc.load(p).with_simulation(seed=s).drawn["plants.uav.start_values.lambda_y"] for s in range(400)])
    assert abs(xs.mean()) < 0.05 and 0.25 < xs.std() < 0.35


def test_drawing_again_for_another_seed_keeps_the_edits_made_since_reading(tmp_path):
    from bridge.vehicle.spec import VehicleSpec

    s = sc.load(write(tmp_path, VARIED)).with_simulation(stop_ns=2_000_000_000).with_section("vehicle", VehicleSpec())
    again = s.with_simulation(seed=11)
    assert again.simulation.stop_ns == 2_000_000_000 and again.section("vehicle") == VehicleSpec()
    assert again.simulation.seed == 11 and again.drawn != s.drawn


def test_a_run_records_what_it_drew_and_its_scenario_toml_replays_it(tmp_path):
    p = write(tmp_path, VARIED)
    assert main(["run", str(p), "--out", str(tmp_path / "r"), "--seed", "9"]) == 0
    s = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert s["drawn"] == sc.load(p).with_simulation(seed=9).drawn
    # the scenario as run holds the drawn values: running it again gives the same run, bit for bit
    assert main(["run", str(tmp_path / "r" / "scenario.toml"), "--out", str(tmp_path / "again")]) == 0
    a, b = read_csv(tmp_path / "r" / "results.csv"), read_csv(tmp_path / "again" / "results.csv")
    assert all(np.array_equal(a[n], b[n]) for n in a.dtype.names)
    assert "drawn" not in json.loads((tmp_path / "again" / "summary.json").read_text())


@pytest.mark.parametrize("value, says", [
    ("{ uniform = [2.0, 1.0] }", "lambda_x.uniform: [2, 1] is empty"),
    ("{ uniform = [1.0] }", "lambda_x.uniform: expected [a, b], two finite numbers"),
    ("{ normal = [0.0, -1.0] }", "lambda_x.normal: the standard deviation must be >= 0"),
    ("{ choice = [] }", "lambda_x.choice: expected a non-empty array"),
])
def test_bad_distributions_are_load_time_errors(tmp_path, value, says):
    p = write(tmp_path, f'[simulation]\nstop_time = 1.0\nstep = 0.05\nseed = 1\n[plants.uav]\nfmu = "uav"\n'
                        f'start_values = {{ lambda_x = {value} }}\n')
    with pytest.raises(ScenarioError, match=f"{p}: plants.uav.start_values.{says}".replace("[", r"\[")
                       .replace("]", r"\]").replace(".", r"\.")):
        sc.load(p)


def test_a_draw_needs_a_seed_that_is_not_drawn(tmp_path):
    p = write(tmp_path, '[simulation]\nstop_time = 1.0\nstep = 0.05\n[plants.uav]\nfmu = "uav"\n'
                        'start_values = { lambda_x = { uniform = [0.0, 1.0] } }\n')
    with pytest.raises(ScenarioError, match="needs simulation.seed"):
        sc.load(p)
    p = write(tmp_path, '[simulation]\nstop_time = 1.0\nstep = 0.05\nseed = { choice = [1, 2] }\n[plants.uav]\n'
                        'fmu = "uav"\nstart_values = { lambda_x = { uniform = [0.0, 1.0] } }\n', "s2.toml")
    with pytest.raises(ScenarioError, match="cannot be drawn itself"):
        sc.load(p)


@pytest.mark.slow
def test_a_campaign_draws_per_seed_keeps_the_overrides_and_reports_the_distribution(tmp_path, capsys):
    """Ten seeds of a varied wind with an expectation some seeds fail: each run drew its own values,
    the campaign names the seeds whose expectations failed, gives the measured values' distribution
    and exits 1."""
    p = write(tmp_path, VARIED + '[[expect]]\nname = "ends north of home"\nvalue = "px"\nmin = 0.0\nwhen = "at_end"\n')
    code = main(["campaign", str(p), "--seeds", "10", "--no-isolate", "--out", str(tmp_path / "c"), "--json",
                 "--junit", str(tmp_path / "c.xml")])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    runs = {r["seed"]: r for r in out["results"]}
    assert len(runs) == 10 and len({json.dumps(r["drawn"], sort_keys=True) for r in runs.values()}) == 10
    for seed, r in runs.items():
        s = json.loads((Path(r["folder"]) / "summary.json").read_text())
        assert s["sim_time_s"] == 4.0 and s["drawn"] == sc.load(p).with_simulation(seed=seed).drawn
    (v,) = out["expectations"]
    assert v["name"] == "ends north of home" and v["runs"] == 10
    assert 0 < v["passed"] < 10 and sorted(v["failed_seeds"]) == out["seeds_failing_expectations"]
    assert v["min"] < 0 <= v["max"] and v["min"] <= v["median"] <= v["p95"] <= v["max"]
    assert code == 1
    # the report: each metric's distribution, the worst seeds with the command that re-flies each, JUnit
    m = out["metrics"]["ends north of home"]
    assert (m["runs"], m["min"], m["max"], m["p95"]) == (10, v["min"], v["max"], v["p95"]) and m["min"] <= m["mean"] <= m["max"]
    assert out["metrics"]["sim_time_s"]["p50"] == 4.0
    assert [w["seed"] for w in out["worst"]] == out["seeds_failing_expectations"]
    report = json.loads(Path(out["report"]).read_text())
    assert Path(out["plot"]).stat().st_size > 1000 and [r["seed"] for r in report["runs"]] == list(range(1, 11))
    assert all(r["drawn"] == runs[r["seed"]]["drawn"] for r in report["runs"])
    w = out["worst"][0]
    assert w["command"] == f"fmulink run {p} --seed {w['seed']} --out {tmp_path / 'c' / ('rerun-seed-' + str(w['seed']))}"
    assert main(w["command"].split()[1:] + ["--json"]) == 1  # the re-run fails the same expectation, on its own
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    first = json.loads((Path(runs[w["seed"]]["folder"]) / "summary.json").read_text())
    assert again["expectations"] == first["expectations"]
    import xml.etree.ElementTree as ET

    suite = ET.parse(tmp_path / "c.xml").getroot()[0]
    assert suite.get("tests") == "20" and suite.get("failures") == str(10 - v["passed"]) and suite.get("errors") == "0"
    names = [c.get("name") for c in suite]
    assert names[:2] == ["seed 1", "seed 1: ends north of home"]


def test_a_campaign_of_mavlink_flight_tests_with_isolated_fmus(tmp_path, capsys):
    """A shipped flight test (vehicle and stack over UDP in lockstep) as a campaign of two seeds, each
    run's FMU in a child process: both pass their expectations, exit 0."""
    code = main(["campaign", "flight_tests/gps_loss", "--seeds", "2", "--out", str(tmp_path / "c"), "--json"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0 and out["failed"] == 0 and out["seeds_failing_expectations"] == []
    assert all(v["passed"] == 2 for v in out["expectations"]) and len(out["expectations"]) == 6
    for r in out["results"]:
        s = json.loads((Path(r["folder"]) / "summary.json").read_text())
        assert s["transport"] == "udp" and Path(s["tlog"]).is_file()


def test_setting_the_seed_it_already_has_does_not_pin_later_draws(tmp_path):
    """`fmulink campaign --seed 1` on a file whose seed is 1: each campaign seed still draws its own values
    (the seed set first is not replayed as an edit after a later seed's draw)."""
    p = write(tmp_path, VARIED)
    s = sc.load(p)
    same = s.with_simulation(seed=s.simulation.seed)
    other = same.with_simulation(seed=s.simulation.seed + 1)
    assert other.simulation.seed == s.simulation.seed + 1 and other.drawn != s.drawn
    assert other.drawn == sc.load(p).with_simulation(seed=s.simulation.seed + 1).drawn
