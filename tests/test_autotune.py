"""``fmulink tune FLIGHT --param ...`` (experiments.autotune): paper B's PSO / GA over an autopilot's
parameters, each candidate judged by seeded flights of the real firmware. Without firmware: the ranges,
the objective and the penalties as the tune reads them, and the errors before anything flies; with
FMULINK_ARDUCOPTER set, a small tune flown end to end."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from base.errors import ScenarioError
from cosim.campaigns.runner import Outcome
from cosim.verdicts import expr as ex
from experiments import autotune as at
from tests.conftest import REPO, assert_one_line_error


def test_a_range_is_read_as_written_and_refused_when_it_cannot_be_searched():
    p = at.parse_param("ATC_RAT_RLL_P=0.05:0.3:log")
    assert (p.name, p.lo, p.hi, p.log) == ("ATC_RAT_RLL_P", 0.05, 0.3, True)
    assert p.bounds == pytest.approx((math.log10(0.05), math.log10(0.3))) and p.value(p.coordinate(0.1)) == pytest.approx(0.1)
    assert at.parse_param("PSC_POSXY_P=0.5:2").bounds == (0.5, 2.0)
    for text, says in [("PSC_POSXY_P=2:0.5", "the range 2:0.5 is empty"), ("PSC_POSXY_P", "expected NAME=LO:HI"),
                       ("PSC_POSXY_P=a:b", "LO and HI must be numbers"), ("ATC_RAT_RLL_P=0:1:log", "must be positive")]:
        with pytest.raises(ScenarioError, match=says):
            at.parse_param(text)
    with pytest.raises(ScenarioError, match="not a parameter fmulink tunes on px4"):
        at.check_ranges([at.parse_param("ATC_RAT_RLL_P=0.1:0.2")], "px4")
    with pytest.raises(ScenarioError, match="below the parameter's documented minimum"):
        at.check_ranges([at.parse_param("MPC_XY_P=-1:2")], "px4")
    with pytest.raises(ScenarioError, match=r"--param MPC_XY_P: 0.3:3 is outside its documented range 0:2 \(x\)"):
        at.check_limits([at.parse_param("MPC_XY_P=0.3:3")], {"MPC_XY_P": (0.0, 2.0)}, "x")  # (PX4's parameters.xml)
    at.check_limits([at.parse_param("MPC_XY_P=0.3:2")], {"MPC_XY_P": (0.0, 2.0)}, "x")
    with pytest.raises(ScenarioError, match="given twice"):
        at.check_ranges([at.parse_param("MPC_XY_P=0.5:2"), at.parse_param("MPC_XY_P=1:2")], "px4")


def test_arducopters_documented_ranges_are_read_from_the_source_it_was_built_from(tmp_path):
    """ArduPilot documents each parameter's range in its source (``// @Range: LO HI`` under ``// @Param:``), not
    in the SITL binary: the tune reads them from the checkout above build/sitl/bin/arducopter."""
    from bridge.firmware.spec import FirmwareSpec

    binary = tmp_path / "ardupilot" / "build" / "sitl" / "bin" / "arducopter"
    binary.parent.mkdir(parents=True)
    binary.write_text("")
    binary.chmod(0o755)
    src = tmp_path / "ardupilot" / "libraries" / "AC_AttitudeControl"
    src.mkdir(parents=True)
    (src / "AC_PosControl.cpp").write_text("    // @Param: _POSXY_P\n    // @DisplayName: P\n    // @Range: 0.500 2.000\n"
                                           "    AP_SUBGROUPINFO(_p_pos_ne_m, \"_POSXY_\", 5, AC_PosControl, AC_P_2D),\n"
                                           "    // @Param{Copter}: _JERK_XY\n    // @Range: 1 20\n")
    (src / "AC_AttitudeControl_Multi.cpp").write_text("    // @Param: RAT_RLL_P\n    // @Range: 0.01 0.5\n")
    limits, where = at.documented_limits(FirmwareSpec(autopilot="ardupilot"), str(binary))
    assert limits == {"PSC_POSXY_P": (0.5, 2.0), "PSC_JERK_XY": (1.0, 20.0), "ATC_RAT_RLL_P": (0.01, 0.5)}
    with pytest.raises(ScenarioError, match=r"--param PSC_POSXY_P: 0.3:3 is outside its documented range 0.5:2 "
                                            r"\(the @Range of ArduPilot's source in "):
        at.check_limits([at.parse_param("PSC_POSXY_P=0.3:3:log")], limits, where)
    at.check_limits([at.parse_param("PSC_POSXY_P=0.5:2"), at.parse_param("ATC_RAT_RLL_P=0.05:0.4:log")], limits, where)
    (src / "AC_PosControl.cpp").unlink()
    (src / "AC_AttitudeControl_Multi.cpp").unlink()
    assert at.documented_limits(FirmwareSpec(autopilot="ardupilot"), str(binary))[0] == {}  # (no source: unchecked)


def test_penalties_dominate_the_objective_and_stop_nothing():
    """A flight's fitness is its objective; each failed expectation adds FAILED, a flight that did not end
    well (the firmware died, never armed) BROKEN, recorded with its seed and parameters."""
    objective = ex.parse("path_error + altitude_error", "--objective")
    good = {"expectations": [{"name": "path_error", "measured": 0.4, "passed": True},
                             {"name": "altitude_error", "measured": 0.2, "passed": True}], "sim_time_s": 90.0}
    bad = {"expectations": [{"name": "path_error", "measured": 2.5, "passed": False},
                            {"name": "altitude_error", "measured": 0.3, "passed": True}], "sim_time_s": 90.0}
    params = (("PSC_POSXY_P", 1.0),)
    judged = at.judge([Outcome((0, 1, params), good), Outcome((1, 1, params), bad),
                       Outcome((2, 1, params), error="firmware: arducopter instance 0 ended by itself (signal 11)")],
                      objective)
    assert [round(f, 6) for f, _ in judged] == [0.6, at.FAILED + 2.8, at.BROKEN]
    assert judged[1][1]["failed"] == ["path_error"] and judged[2][1]["seed"] == 1
    assert "signal 11" in judged[2][1]["error"] and judged[2][1]["params"] == {"PSC_POSXY_P": 1.0}
    assert at.FAILED > 100 * 2.5 and at.BROKEN > 100 * at.FAILED


def test_a_tune_says_what_is_wrong_before_anything_flies(cli, tmp_path):
    assert_one_line_error(cli("tune", "flights/arducopter_steps", "--param", "ATC_RAT_RLL_P=0.3:0.05"),
                          "--param ATC_RAT_RLL_P: the range 0.3:0.05 is empty")  # one line, exit 2, as every error
    steps = at.Flight.load("flights/arducopter_steps")
    for flight, ranges, objective, says in [
            (steps, ["MC_ROLL_P=1:2"], "path_error", "not a parameter fmulink tunes on ardupilot"),
            (steps, ["PSC_POSXY_P=0.5:2"], "path_error + wobble", "wobble is no metric of arducopter_steps"),
            (at.Flight.load("flight_tests/hover_gusts"), ["PSC_POSXY_P=0.5:2"], "path_error",
             r"the scenario needs a \[firmware\] table")]:
        with pytest.raises(ScenarioError, match=says):  # raised before anything flies (no firmware is set here)
            at.tune(flight, [at.parse_param(r) for r in ranges], objective=objective, folder=tmp_path / "t")
    assert not (tmp_path / "t").exists()


ARDUCOPTER = os.environ.get("FMULINK_ARDUCOPTER")


@pytest.mark.slow
@pytest.mark.skipif(not ARDUCOPTER, reason="FMULINK_ARDUCOPTER (an ArduCopter SITL binary) is not set: the tune flies "
                    "real firmware")
def test_a_small_tune_of_arducopter_flies_its_candidates_and_writes_the_autopilots_files(tmp_path):
    """A first boot reads the stock gains; the stock gains are one member of the first swarm; every candidate
    flies its seed; the best and the stock are flown on a held-out seed; the result in ArduPilot's format."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-m", "fmulink", "tune", "flights/arducopter_steps", "--param",
                           "PSC_POSXY_P=0.5:2", "--param", "ATC_RAT_RLL_P=0.05:0.3:log", "--swarm", "2",
                           "--iterations", "1", "--seeds", "1", "--heldout", "1", "--workers", "2", "--boot", "once",
                           "--out", str(tmp_path / "t"), "--json"], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["boot"] == "once"
    flown = [f for line in (tmp_path / "t" / "journal.jsonl").read_text().splitlines()
             for f in json.loads(line).get("flights", ()) if f.get("folder")]
    summaries = [(f, json.loads((Path(f["folder"]) / "summary.json").read_text())) for f in flown]
    kept = [(f, s) for f, s in summaries if s["firmware"]["flight_since_boot"] > 1]
    assert kept, [s["firmware"] for _, s in summaries]  # each worker's booted firmware flew its next candidates
    sets = [(f, s["stack"].get("params_set") or {}) for f, s in kept]  # the candidate's gains set over MAVLink
    assert any(got for _, got in sets), sets  # before it armed, each confirmed by the firmware's PARAM_VALUE
    assert all(v == pytest.approx(f["params"][k], rel=1e-6) for f, got in sets for k, v in got.items())
    assert all(s["firmware"]["since_s"] > 0 for _, s in kept)
    assert out["stock"]["PSC_POSXY_P"] > 0 and out["stock"]["ATC_RAT_RLL_P"] > 0  # read on the first boot
    assert out["flights"] == 2 * (1 + 1) and out["evaluations"] == 4 and len(out["history"]) == 1
    assert out["best_fitness"] <= out["history"][0] and out["heldout"]["stock"]["flights"] == 1
    again = subprocess.run([sys.executable, "-m", "fmulink", "tune", "flights/arducopter_steps", "--param",
                            "PSC_POSXY_P=0.5:2", "--param", "ATC_RAT_RLL_P=0.05:0.3:log", "--swarm", "2",
                            "--iterations", "1", "--seeds", "1", "--heldout", "1", "--workers", "2", "--boot", "once",
                            "--resume", str(tmp_path / "t"), "--json"], cwd=tmp_path, env=env, capture_output=True,
                           text=True, timeout=600)
    resumed = json.loads(again.stdout.strip().splitlines()[-1])  # a finished tune resumed: nothing flown again
    assert again.returncode == 0 and resumed["flights_flown"] == 0 and resumed["best"] == out["best"]
    parm = (tmp_path / "t" / "tuned.parm").read_text()
    assert "PSC_POSXY_P " in parm and "ATC_RAT_RLL_P " in parm
    assert (tmp_path / "t" / "convergence.png").is_file() and "[firmware]" in (tmp_path / "t" / "tuned.toml").read_text()


def _stand_in_flight(limit, flight, out_root, item):
    """A stand-in for a flight (no firmware here): a deterministic summary of the candidate's parameters; with
    ``limit`` (a file holding a count), the flight that exceeds it is the tune being killed."""
    from base.errors import Interrupted

    if limit is not None:
        left = int(limit.read_text())
        if left <= 0:
            raise Interrupted("stopped")
        limit.write_text(str(left - 1))
    cand, seed, params = item
    p = dict(params)
    err = (p["PSC_POSXY_P"] - 1.3) ** 2 + (math.log10(p["ATC_RAT_RLL_P"]) + 0.9) ** 2 + 0.01 * seed
    return {"expectations": [{"name": "path_error", "measured": err, "passed": err < 0.5}], "sim_time_s": 60.0,
            "folder": None}


def test_a_stopped_tune_resumes_to_the_result_of_one_never_stopped(tmp_path, monkeypatch):
    """The journal: a tune stopped after some batches and resumed with the same settings ends with the same
    result, bit for bit, as one never stopped, and flies only what the stopped one had not finished; other
    settings are refused."""
    from functools import partial

    from base.errors import Interrupted

    monkeypatch.setattr(at, "first_boot", lambda *a, **k: {"PSC_POSXY_P": 1.0, "ATC_RAT_RLL_P": 0.135})
    flight = at.Flight.load("flights/arducopter_steps")
    ranges = [at.parse_param("PSC_POSXY_P=0.5:2"), at.parse_param("ATC_RAT_RLL_P=0.05:0.3:log")]
    kw = dict(method="pso", iterations=4, swarm=4, seeds=2, heldout=2, objective="path_error", bar=False)
    monkeypatch.setattr(at, "fly", partial(_stand_in_flight, None))
    whole = at.tune(flight, ranges, folder=tmp_path / "whole", **kw)
    budget = tmp_path / "budget"
    budget.write_text("19")  # the initial swarm (8 flights) and one iteration (8), then 3 flights of the next
    monkeypatch.setattr(at, "fly", partial(_stand_in_flight, budget))
    with pytest.raises(Interrupted):
        at.tune(flight, ranges, folder=tmp_path / "stopped", **kw)
    monkeypatch.setattr(at, "fly", partial(_stand_in_flight, None))
    again = at.tune(flight, ranges, folder=tmp_path / "stopped", resume=True, **kw)
    for key in ("best", "best_fitness", "history", "stock", "heldout", "evaluations"):
        assert again[key] == whole[key], key
    assert again["resumed_batches"] == 2  # the two batches finished before the stop: taken from the journal,
    assert again["flights_flown"] == whole["flights_flown"] - 16 - 1  # not flown again (nor the first boot)
    with pytest.raises(ScenarioError, match="started with other settings \\(swarm\\)"):
        at.tune(flight, ranges, folder=tmp_path / "stopped", resume=True, **(kw | {"swarm": 6}))
