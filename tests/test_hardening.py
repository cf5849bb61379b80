"""Hardening: what a hostile or broken peer sends the vehicle is refused and never applied.

Signing that stops replay (MAVLink 2's timestamp rule, the signature checked first), semantic
validation at the vehicle (non-finite or out-of-range setpoints, commands and parameters; frames
for another system), each measured against the plant's recorded inputs. The vehicle runs in
lockstep on a loopback link in this thread, so every frame is handled before the next is sent.
"""

from __future__ import annotations

import contextlib
import json
import os
import math
from dataclasses import replace

import numpy as np
import pytest
from fmpy.util import read_csv

from bridge import scenario as sc
from bridge.link.channel import MAV, Channel
from bridge.link.transports import LoopbackLink
from bridge.sitl import plan
from bridge.vehicle.endpoint import Vehicle
from bridge.vehicle.spec import VehicleSpec
from cosim.observers import MemoryRecorder
from cosim.run import build_master, checked_plants
from cosim.scenario import PlantSpec, Scenario, Simulation

KEY = bytes(range(1, 33))


@contextlib.contextmanager
def lockstep_vehicle(scenario: Scenario, signing_key: bytes | None = None, **spec_changes):
    """(vehicle, the peer's end of the link, recorder): the scenario's vehicle on a loopback pair."""
    spec = replace(scenario.section("vehicle") or VehicleSpec(), **spec_changes)
    scenario = scenario.with_section("vehicle", spec)
    with checked_plants(scenario) as plants:
        name, _, inputs = plan(plants, scenario)
        master = build_master(scenario, plants, {name: inputs})
        peer, mine = LoopbackLink.pair()
        mem = MemoryRecorder()
        vehicle = Vehicle(master, name, Channel(mine, spec.system, spec.component, signing_key=signing_key), spec,
                          lockstep=True, observers=[mem])
        vehicle.start()
        try:
            yield vehicle, peer, mem
        finally:
            vehicle.close(vehicle.done)


def stamp_of(chan: Channel) -> int:
    """The stamp of the vehicle's latest DEBUG_FLOAT_ARRAY (the step it waits to be answered)."""
    stamps = [m.time_usec for m in chan.recv(0.0) if m.get_type() == "DEBUG_FLOAT_ARRAY"]
    assert stamps, "the vehicle published no frame"
    return stamps[-1]


def controls(mav, stamp: int, values) -> object:
    return mav.hil_actuator_controls_encode(stamp, list(values) + [0.0] * (16 - len(values)), 0, 0)


def test_forged_replayed_and_unsigned_commands_are_all_rejected():
    """10^4 frames signed with another key (its clock far ahead, which with pymavlink's own check would
    lock the genuine sender out), 10^4 replays of captured signed frames, 10^4 unsigned: all rejected
    and counted; the plant's inputs are exactly the genuine commands at every step."""
    n = 10_000
    scenario = sc.load("two_link_mavlink").with_simulation(stop_ns=(n + 10) * 1_000_000, transport="direct")
    with lockstep_vehicle(scenario, KEY) as (vehicle, peer, mem):
        genuine = Channel(peer, 255, 190, signing_key=KEY)
        forger = Channel(peer, 255, 190, signing_key=bytes(32))
        forger.mav.signing.timestamp += 10**9  # 10^4 s ahead
        plain = Channel(peer, 255, 190)
        previous = None
        sent = []
        for k in range(n):
            stamp = stamp_of(genuine)
            forger.send(controls(forger.mav, stamp, (40.0, -40.0)))
            plain.send(controls(plain.mav, stamp, (30.0, -30.0)))
            if previous is not None:
                peer.send(previous)  # an older signed frame, captured on the wire
            tau = (math.sin(k / 50.0), math.cos(k / 70.0))
            previous = genuine.send(controls(genuine.mav, stamp, tau))
            sent.append(tau)
            vehicle.poll(0.0)
        stats = vehicle.channel.stats
        assert stats.bad_signature == n and stats.unsigned == n and stats.replayed == n - 1
        assert vehicle.stats.steps == n and vehicle.stats.commands == n
        r = mem.result()
        applied = np.column_stack([r["tau1"][1:n + 1], r["tau2"][1:n + 1]])
        assert np.array_equal(applied, np.array(sent, dtype=np.float32).astype(np.float64))


def test_the_same_signed_frame_twice_is_a_replay():
    a, b = LoopbackLink.pair()
    tx, rx = Channel(a, 1, 1, signing_key=KEY), Channel(b, 2, 1, signing_key=KEY)
    frame = tx.send(MAV.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3))
    a.send(frame)
    assert len(rx.recv(0.0)) == 1 and rx.stats.replayed == 1 and rx.stats.bad_signature == 0


def probe_scenario(fmu) -> Scenario:
    spec = VehicleSpec(profile="generic", telemetry=("h", "v"), commands=("a",))
    return Scenario("probe", "<test>", "", Simulation(0, 2_000_000_000, 1_000_000, None, "p"),
                    (PlantSpec("p", str(fmu), fmu.parent),)).with_section("vehicle", spec)


def test_non_finite_or_out_of_range_commands_never_reach_the_plant(c_fmu):
    fmu = c_fmu("probe2", resources={"config.txt": "0\n"})
    with lockstep_vehicle(probe_scenario(fmu)) as (vehicle, peer, mem):
        me = Channel(peer, 255, 190)
        for bad in (math.nan, math.inf, -math.inf, 50.5, -1e9):
            me.send(controls(me.mav, stamp_of(me) if bad is math.nan else 0, (bad,)))
            vehicle.poll(0.0)
        assert vehicle.stats.rejected_setpoints == 5 and vehicle.stats.steps == 0
        texts = [m.text for m in me.recv(0.0) if m.get_type() == "STATUSTEXT"]
        assert any("refused" in t for t in texts)
        me.send(controls(me.mav, 0, (50.0,)))  # the edge of the declared range is in it
        vehicle.poll(0.0)
        assert vehicle.stats.steps == 1 and mem.result()["a"][-1] == 50.0


def test_bad_parameters_are_refused_and_answered_with_the_unchanged_value(c_fmu):
    fmu = c_fmu("probe2", resources={"config.txt": "0\n"})
    with lockstep_vehicle(probe_scenario(fmu)) as (vehicle, peer, _):
        me = Channel(peer, 255, 190)
        for value in (math.nan, math.inf, 1.5, -0.1):
            me.send(me.mav.param_set_encode(1, 1, b"e", value, MAV.MAV_PARAM_TYPE_REAL32))
            vehicle.poll(0.0)
        answers = [m for m in me.recv(0.0) if m.get_type() == "PARAM_VALUE"]
        assert len(answers) == 4 and all(a.param_value == pytest.approx(0.7) for a in answers)
        assert vehicle.stats.rejected_params == 4 and vehicle.plant.get("e") == pytest.approx(0.7)
        me.send(me.mav.param_set_encode(2, 1, b"e", 0.2, MAV.MAV_PARAM_TYPE_REAL32))  # another system's
        me.send(me.mav.param_set_encode(1, 7, b"e", 0.2, MAV.MAV_PARAM_TYPE_REAL32))  # another component's
        vehicle.poll(0.0)
        assert vehicle.stats.foreign == 2 and vehicle.plant.get("e") == pytest.approx(0.7)
        me.send(me.mav.param_set_encode(1, 1, b"e", 0.25, MAV.MAV_PARAM_TYPE_REAL32))
        vehicle.poll(0.0)
        assert vehicle.plant.get("e") == pytest.approx(0.25)


def test_uav_setpoints_and_commands_with_unusable_numbers(c_fmu):
    scenario = sc.load("default").with_simulation(stop_ns=60_000_000_000, transport="direct")
    with lockstep_vehicle(scenario) as (vehicle, peer, mem):
        me = Channel(peer, 255, 190)
        mav = me.mav

        def ack(cmd, *p):
            me.send(mav.command_long_encode(1, 1, cmd, 0, *(list(p) + [0.0] * (7 - len(p)))))
            vehicle.poll(0.0)
            acks = [m for m in me.recv(0.0) if m.get_type() == "COMMAND_ACK" and m.command == cmd]
            return acks[-1].result

        assert ack(MAV.MAV_CMD_COMPONENT_ARM_DISARM, math.nan) == MAV.MAV_RESULT_DENIED and not vehicle.armed
        assert ack(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, math.inf, 1000) == MAV.MAV_RESULT_DENIED
        assert ack(MAV.MAV_CMD_DO_SET_MODE, 1, math.nan) == MAV.MAV_RESULT_DENIED
        assert ack(MAV.MAV_CMD_REQUEST_MESSAGE, -math.inf) == MAV.MAV_RESULT_DENIED
        assert vehicle.stats.rejected_commands == 4
        assert ack(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED
        assert ack(MAV.MAV_CMD_DO_SET_MODE, 1, 6, 0) == MAV.MAV_RESULT_ACCEPTED  # PX4 offboard
        frame = MAV.MAV_FRAME_LOCAL_NED
        for x, vx, target in ((math.nan, 0.0, 1), (1e12, 0.0, 1), (1.0, math.inf, 1)):
            me.send(mav.set_position_target_local_ned_encode(0, target, 1, frame, 0, x, 0.0, -2.0, vx, 0, 0, 0, 0, 0,
                                                             0, 0))
            vehicle.poll(0.0)
        me.send(mav.set_position_target_local_ned_encode(0, 9, 1, frame, 0, 5.0, 0.0, -2.0, 0, 0, 0, 0, 0, 0, 0, 0))
        vehicle.poll(0.0)
        assert vehicle.stats.rejected_setpoints == 3 and vehicle.stats.foreign == 1 and vehicle.stats.steps == 0
        assert vehicle.setpoint is None
        me.send(mav.set_position_target_local_ned_encode(0, 1, 1, frame, 0b110111111000, 5.0, 0.0, -2.0, 0, 0, 0, 0, 0,
                                                         0, 0, 0))
        vehicle.poll(0.0)
        assert vehicle.stats.steps == 1 and np.isfinite(mem.values).all()


# ---- the run folder: kill -9, a full disk, an unwritable or busy folder --------------------------

KILL_SCRIPT = r"""
import mmap, os, sys
sys.path.insert(0, sys.argv[3])
from cosim.master import Master
from cosim.observers import CsvRecorder
from cosim.plant import Plant

class Progress:  # the last sampled time, in a shared page the test reads after the kill
    def __init__(self, path):
        fd = os.open(path, os.O_RDWR)
        self.m = mmap.mmap(fd, 8)
    def start(self, columns): pass
    def sample(self, t_ns, values): self.m[:8] = t_ns.to_bytes(8, "little")
    def finish(self, complete): pass

plant = Plant(sys.argv[1], name="arm")
# the progress first: a step it has not recorded is never in the CSV (a kill between the two observers of a
# step would otherwise leave the CSV one row ahead of it)
Master({"arm": plant}, start_ns=0, stop_ns=10**12, step_ns=10**6).run([Progress(sys.argv[4]), CsvRecorder(sys.argv[2])])
"""


def whole_rows(csv, tmp_path) -> str:
    """A copy of a killed run's ``csv`` up to its last newline. A kill during a chunk's write(2) may cut
    the chunk's last row short (the kernel stops a write at a fatal signal between pages): only the
    file's last line may be partial, every row before it is whole."""
    text = csv.read_bytes()
    whole = text[: text.rindex(b"\n") + 1]
    last = whole[:-1].rsplit(b"\n", 1)[-1]  # the last whole row: rows grow as the values do (the first is zeros)
    assert len(text) - len(whole) < 2 * len(last)  # at most one row's part
    (tmp_path / "whole.csv").write_bytes(whole)
    return str(tmp_path / "whole.csv")


@pytest.mark.parametrize("delay", [0.7, 1.3, 2.9])
@pytest.mark.slow
def test_sigkill_loses_at_most_one_second_or_1000_steps(tmp_path, delay):
    import subprocess
    import sys
    import time

    from fmpy.util import read_csv

    import fmus
    from tests.conftest import REPO

    progress = tmp_path / "progress"
    progress.write_bytes(bytes(8))
    csv = tmp_path / "results.csv"
    child = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(fmus.path("two_link")), str(csv), str(REPO),
                              str(progress)], env=dict(os.environ, TMPDIR=str(tmp_path)))  # where a killed run
    # leaves its unpacked FMU
    try:
        deadline = time.monotonic() + 60
        while int.from_bytes(progress.read_bytes(), "little") == 0 and time.monotonic() < deadline:
            time.sleep(0.05)  # started stepping
        time.sleep(delay)
    finally:
        child.kill()
        child.wait(timeout=30)
    reached_ns = int.from_bytes(progress.read_bytes(), "little")
    rows = read_csv(whole_rows(csv, tmp_path))
    assert np.array_equal(np.round(rows["time"] * 1000), np.arange(len(rows)))  # every step, in order
    lost_ns = reached_ns - round(rows["time"][-1] * 1e9)
    assert reached_ns > 0 and 0 <= lost_ns <= min(10**9, 1000 * 10**6), (reached_ns, lost_ns)


def test_sigkill_of_fmulink_run_leaves_a_readable_run_marked_running(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    from fmpy.util import read_csv

    from tests.conftest import REPO

    out = tmp_path / "r"
    env = dict(os.environ, PYTHONPATH=str(REPO), TMPDIR=str(tmp_path))  # a killed run leaves its unpacked FMU there
    child = subprocess.Popen([sys.executable, "-m", "fmulink", "run", "two_link", "--stop-time", "100000", "--out",
                              str(out)], env=env, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not ((out / "results.csv").exists() and (out / "results.csv").stat().st_size > 100_000):
            assert time.monotonic() < deadline and child.poll() is None
            time.sleep(0.05)
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    assert json.loads((out / "summary.json").read_text())["status"] == "running"  # not complete, visibly
    rows = read_csv(whole_rows(out / "results.csv", tmp_path))
    assert len(rows) > 100 and np.all(np.diff(rows["time"]) > 0)
    again = subprocess.run([sys.executable, "-m", "fmulink", "run", "two_link", "--stop-time", "0.1", "--out",
                            str(out)], env=env, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr  # the dead run's lock went with it


def test_a_file_size_limit_is_one_clear_error_and_the_rows_so_far_stay(tmp_path):
    import os
    import resource
    import subprocess
    import sys

    from fmpy.util import read_csv

    import fmus
    from tests.conftest import REPO, assert_one_line_error

    fmus.path("two_link")  # built before the limit applies
    limit = 300_000

    def cap():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    proc = subprocess.run([sys.executable, "-m", "fmulink", "run", "two_link", "--out", str(tmp_path / "r")],
                          env=dict(os.environ, PYTHONPATH=str(REPO)), cwd=REPO, capture_output=True, text=True,
                          timeout=120, preexec_fn=cap)
    assert_one_line_error(proc, "results.csv: cannot write: File too large")
    rows = read_csv(str(tmp_path / "r" / "results.csv"))
    assert 100 < len(rows) and (tmp_path / "r" / "results.csv").stat().st_size <= limit
    s = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert s["status"] == "incomplete" and "File too large" in s["error"]


def test_unwritable_or_busy_run_folder_is_one_clear_error(cli, tmp_path):
    from cosim.run import claim_folder, release_folder
    from tests.conftest import assert_one_line_error

    (tmp_path / "file").write_text("x")
    proc = cli("run", "stochastic", "--stop-time", "5", "--out", str(tmp_path / "file" / "run"))
    assert_one_line_error(proc, "cannot write the run folder", "Not a directory")
    busy = tmp_path / "busy"
    fd = claim_folder(busy)
    try:
        proc = cli("run", "stochastic", "--stop-time", "5", "--out", str(busy))
        assert_one_line_error(proc, f"another run (pid {os.getpid()}) is writing this folder")
        assert not (busy / "results.csv").exists()
    finally:
        release_folder(busy, fd)


# ---- FMUs that crash or hang ----------------------------------------------------------------------


def crash_scenario(tmp_path, c_fmu):
    fmu = c_fmu("crasher")
    path = tmp_path / "crash.toml"
    path.write_text(f'[simulation]\nstop_time = 1.0\nstep = 0.01\n\n[plants.c]\nfmu = "{fmu}"\n')
    return path


@pytest.mark.slow
@pytest.mark.parametrize("workers", [None, 2])
def test_a_campaign_survives_fmus_that_segfault_abort_and_hang(cli, tmp_path, c_fmu, workers):
    scenario = crash_scenario(tmp_path, c_fmu)
    args = ["campaign", str(scenario), "--seeds", "8", "--run-timeout", "5", "--out", str(tmp_path / "c"), "--json"]
    proc = cli(*args, *(["--workers", str(workers)] if workers else []), timeout=300)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fmulink: error: 3 of 8 runs failed") and "Traceback" not in proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    by_seed = {r["seed"]: r for r in result["results"]}
    assert [s for s, r in by_seed.items() if r["status"] == "ok"] == [1, 2, 4, 6, 8]  # every other run completed
    assert "died of SIGSEGV (signal 11) in fmi2DoStep at t = 0.49 s" in by_seed[3]["error"]
    assert "died of SIGABRT (signal 6) in fmi2DoStep" in by_seed[5]["error"]
    assert "did not return within the run's time limit of 5 s" in by_seed[7]["error"]
    for seed in (3, 5, 7):  # each failed run kept its recording up to the last completed step
        rows = read_csv(str(tmp_path / "c" / f"seed-{seed}" / "results.csv"))
        assert rows["time"][-1] == pytest.approx(0.49)
        assert json.loads((tmp_path / "c" / f"seed-{seed}" / "summary.json").read_text())["status"] == "incomplete"
    assert f"seed 3: FAILED" in proc.stdout and "seed 8: ok" in proc.stdout


def test_run_isolate_ends_a_crashing_fmu_with_one_error_and_records_the_same(cli, tmp_path, c_fmu):
    from tests.conftest import assert_one_line_error

    scenario = crash_scenario(tmp_path, c_fmu)
    proc = cli("run", str(scenario), "--seed", "3", "--isolate", "--out", str(tmp_path / "r"))
    assert_one_line_error(proc, "died of SIGSEGV", "t = 0.49 s")
    assert read_csv(str(tmp_path / "r" / "results.csv"))["time"][-1] == pytest.approx(0.49)
    for flag, name in (([], "plain"), (["--isolate"], "isolated")):
        assert cli("run", "two_link", "--stop-time", "1", "--out", str(tmp_path / name), *flag).returncode == 0
    assert (tmp_path / "plain" / "results.csv").read_bytes() == (tmp_path / "isolated" / "results.csv").read_bytes()


# ---- fuzzing ---------------------------------------------------------------------------------------


@pytest.mark.slow
def test_fuzz_10k_frames_crash_nothing_and_move_nothing(tmp_path):
    """`python -m bench fuzz` at 10^4 frames: the vehicle (its own process, real time, UDP) and the
    stack (lockstep over UDP) take random, mutated, truncated, oversize, MAVLink 1 and semantically
    bad frames; nothing crashes, nothing moves, the heartbeat holds, memory stays."""
    from bench import fuzz

    r = fuzz.run(frames=10_000, seed=3, folder=tmp_path)
    v, s = r["vehicle"], r["stack"]
    assert r["crashes"] == 0, (v["crash_messages"], s["crash_messages"])
    assert r["bad_state_changes"] == 0, (v["bad_state_detail"], s["bad_state_changes"])
    assert r["frames"] == 10_000 and set(v["categories"]) == set(s["categories"]) == {
        "random", "mutated", "truncated", "oversize", "mavlink1", "semantic"}
    assert v["heartbeats_per_2s"]["windows"] >= 2 and v["heartbeats_per_2s"]["min"] >= 1
    assert v["vehicle"]["rejected_setpoints"] > 0 and v["vehicle"]["rejected_commands"] > 0
    assert v["vehicle"]["rejected_params"] > 0 and v["vehicle"]["foreign"] > 0
    assert v["rss_kb"]["after"] - v["rss_kb"]["before"] < 20_000
    assert s["completed"] and s["stack_rejected_telemetry"] > 0


# ---- soak ------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_soak_signed_on_a_faulty_link_is_identical_and_flat(tmp_path):
    """`python -m bench soak` at 2000 steps (the bench runs 10^6): two processes over UDP, signing, 10 % loss,
    5 % duplication and reordering, 1 % corruption; the results are the in-process run's, bit for bit, and
    the processes do not grow (descriptors; memory is measured by the bench, too noisy at this length)."""
    from bench import soak

    r = soak.run(steps=2000, folder=tmp_path)
    assert r["identical"], r
    assert r["steps"] == 2000 and r["re_requests"] > 0
    injected = r["faults_injected"]["vehicle"]
    assert injected["lost"] > 0 and injected["duplicated"] > 0 and injected["reordered"] > 0 and injected["corrupted"] > 0
    assert r["fd_growth"] is not None and r["fd_growth"] <= 0


@pytest.mark.slow
def test_a_flood_of_valid_frames_does_not_stop_the_vehicle_stepping_or_answering(tmp_path):
    """`python -m bench flood`, shortened: the vehicle reads at most a bounded batch per poll, so a flood
    delays its steps by milliseconds, not forever; it keeps its heartbeat and answers commands."""
    from bench import flood

    r = flood.run(rate=30_000, seconds=4.0, folder=tmp_path)
    assert not r["crashed"] and r["parsed"] > 0
    pacing = r["pacing_ms"]
    # 50 ms steps over a 4 s flood: they go on (>= 60 of 80), and none waits for the flood to end (a vehicle
    # starved by it would be seconds late); the bound is loose, as a shared machine delays a step by 0.2-0.6 s
    # now and then, flood or not (measured on the code before and after the compiled datagram pass alike)
    assert pacing["steps"] >= 60 and pacing["lateness"]["max"] < 1500
    assert r["heartbeats_per_2s"]["min"] >= 1 and r["commands"]["acknowledged"] > 0
    assert r["rss_kb"]["after"] - r["rss_kb"]["before"] < 20_000
