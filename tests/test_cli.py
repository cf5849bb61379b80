"""`fmulink run` and `fmulink fmus` as a user runs them, and every bad input the foundation issue lists:
one line naming the file/variable/time, exit status 2, no traceback, recorded data kept."""

from __future__ import annotations

import json
import shutil
import zipfile

import fmpy
import numpy as np
import pytest
from fmpy.util import read_csv

from tests.conftest import assert_one_line_error, rezip


def last_json(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])


# ---- the happy paths -----------------------------------------------------------------------


def test_default_run_writes_run_folder(cli, tmp_path):
    out = tmp_path / "run"
    proc = cli("run", "--out", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    s = last_json(proc.stdout)
    assert s["status"] == "ok" and s["scenario"] == "default" and s["plant"].endswith("uav.fmu")
    assert s["steps"] == 1200 and s["sim_time_s"] == 60.0 and s["wall_s"] > 0
    for f in ("results.csv", "plot.png", "scenario.toml", "summary.json"):
        assert (out / f).is_file(), f
    traj = read_csv(s["results"])
    assert len(traj) == 1201 and traj["time"][-1] == 60.0
    assert traj["v"].max() > 0.9  # the command pattern moved the vehicle
    assert json.loads((out / "summary.json").read_text())["complete"] is True
    assert (out / "plot.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_reader_that_leaves_early_costs_no_traceback_and_no_run(tmp_path):
    """`fmulink run two_link | head -1` with the reader gone before the first line: exit 141 (a writer its
    pipe stopped), nothing on stderr, the run folder written whole."""
    import os
    import subprocess
    import sys

    from tests.conftest import REPO

    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "fmulink", "run", "two_link", "--out", str(tmp_path / "r")],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader gone before a line was written
    err = proc.stderr.read().decode()
    assert proc.wait(120) == 141 and err == "", err
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["complete"] is True


@pytest.mark.parametrize("scenario, sig", [("two_link", "SIGINT"), ("default", "SIGINT"), ("fleet_square", "SIGINT"),
                                           ("default", "SIGTERM")])
def test_a_run_its_user_stops_keeps_what_was_stepped_marked_incomplete(tmp_path, scenario, sig):
    """`fmulink run` stopped by Ctrl-C (or `kill`) while it steps, directly, over MAVLink in process and as a
    fleet: exit 130, one line saying when, the rows stepped so far on disk, the plot drawn, the summary
    "incomplete" with the steps it made (not "running", what a run killed outright leaves)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from tests.conftest import REPO

    out = tmp_path / "r"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "fmulink", "run", scenario, "--stop-time", "100000", "--out",
                             str(out), "--json"], cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 120
        while not ((out / "results.csv").exists() and (out / "results.csv").stat().st_size > 50_000):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.05)
        proc.send_signal(getattr(signal, sig))
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    lines = stderr.strip().splitlines()
    assert proc.returncode == 130 and "Traceback" not in stderr, stderr
    assert len(lines) == 1 and lines[0].startswith("fmulink: interrupted at t = "), stderr
    s = last_json(stdout)
    assert s["status"] == "incomplete" and s["complete"] is False and s["steps"] > 0, s
    assert json.loads((out / "summary.json").read_text())["status"] == "incomplete"
    rows = read_csv(out / "results.csv")
    assert len(rows) > 10 and (out / "plot.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_resolved_scenario_reruns_identically(cli, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert cli("run", "stochastic", "--seed", "9", "--stop-time", "100", "--out", str(a)).returncode == 0
    proc = cli("run", str(a / "scenario.toml"), "--out", str(b), "--json")
    assert proc.returncode == 0, proc.stderr
    assert (a / "results.csv").read_text() == (b / "results.csv").read_text()
    assert last_json(proc.stdout)["steps"] == 100


def test_overrides_and_seed(cli, tmp_path):
    runs = {}
    for name, seed in (("s1", "1"), ("s1b", "1"), ("s2", "2")):
        proc = cli("run", "stochastic", "--seed", seed, "--stop-time", "50", "--step", "1", "--out",
                   str(tmp_path / name), "--json")
        assert proc.returncode == 0, proc.stderr
        runs[name] = (tmp_path / name / "results.csv").read_text()
    assert runs["s1"] == runs["s1b"] and runs["s1"] != runs["s2"]
    assert len(read_csv(str(tmp_path / "s1" / "results.csv"))) == 51


def test_plant_alone_over_its_default_experiment(cli, tmp_path, fmu):
    proc = cli("run", "--plant", str(fmu("two_link")), "--out", str(tmp_path / "r"), "--json")
    assert proc.returncode == 0, proc.stderr
    s = last_json(proc.stdout)
    traj = read_csv(s["results"])
    # DefaultExperiment: 4 s at 1 ms; FMPy's grid (the reference) doubles the step while over 1000 steps
    assert s["steps"] == 1000 and traj["time"][-1] == 4.0
    np.testing.assert_allclose(traj["time"], fmpy.simulate_fmu(str(fmu("two_link")))["time"], rtol=0, atol=1e-12)
    assert set(traj.dtype.names) == {"time", "q1", "dq1", "q2", "dq2", "q1_meas", "q2_meas", "d1", "d2"}


@pytest.mark.parametrize("interface", ["cs", "me"])
def test_plant_alone_over_other_times_takes_fmpys_grid_for_them(cli, tmp_path, fmu, interface):
    """--start-time / --stop-time on an FMU alone: the grid is picked again for the times asked, as
    fmpy.simulate_fmu(start_time=..., stop_time=...) picks it (not the DefaultExperiment's grid cut short:
    2.7 s is no whole number of its 4 ms steps)."""
    path = str(fmu("two_link", ("me",) if interface == "me" else None))
    proc = cli("run", "--plant", path, "--interface", interface, "--start-time", "0.5", "--stop-time", "2.7",
               "--out", str(tmp_path / "r"), "--json")
    assert proc.returncode == 0, proc.stderr
    traj = read_csv(last_json(proc.stdout)["results"])
    kw = dict(fmi_type="ModelExchange") if interface == "me" else {}  # CVode in both, the default
    ref = fmpy.simulate_fmu(path, start_time=0.5, stop_time=2.7, **kw)
    np.testing.assert_allclose(traj["time"], ref["time"], rtol=0, atol=1e-12)
    assert traj["time"][0] == 0.5 and traj["time"][-1] == pytest.approx(2.7)
    for name in ("q1", "dq1", "q2", "dq2"):  # and the same trajectory from the same start
        np.testing.assert_allclose(traj[name], ref[name], rtol=1e-9, atol=1e-12)


def test_plant_whose_default_experiment_has_no_step_size(cli, tmp_path, fmu):
    """A DefaultExperiment with a stopTime and no stepSize takes FMPy's default step (a numpy float,
    accepted as a time like any number read from a model description)."""
    import re
    import zipfile

    from fmpy.simulation import auto_interval

    src = fmu("two_link")
    md = zipfile.ZipFile(src).read("modelDescription.xml").decode()
    md = re.sub(r'\s*stepSize="[^"]*"', "", md)
    assert "stepSize" not in md
    plain = rezip(src, tmp_path / "nostep.fmu", replace={"modelDescription.xml": md.encode()})
    proc = cli("run", "--plant", str(plain), "--out", str(tmp_path / "r"), "--json")
    assert proc.returncode == 0, proc.stderr
    s = last_json(proc.stdout)
    step = float(auto_interval(4.0))
    assert s["status"] == "ok" and s["steps"] == round(4.0 / step) and s["sim_time_s"] == 4.0


def test_swap_plant_for_model_exchange_uav(cli, tmp_path, fmu):
    """A scenario with its plant swapped for another FMU that has the same variables."""
    proc = cli("run", "uav_open_loop", "--plant", str(fmu("uav", ("me",))), "--out", str(tmp_path / "me"), "--json")
    assert proc.returncode == 0, proc.stderr
    me = read_csv(last_json(proc.stdout)["results"])
    cs = read_csv(last_json(cli("run", "uav_open_loop", "--out", str(tmp_path / "cs"), "--json").stdout)["results"])
    assert me.dtype.names == cs.dtype.names and len(me) == len(cs)
    # same commands, same wind (same seed): the true trajectories agree (ME's solver: RK4, 1 substep)
    assert np.abs(me["px"] - cs["px"]).max() < 0.05 and me["v"].max() > 0.9
    # and the default MAVLink mission flies the swapped plant back home too
    proc = cli("run", "default", "--plant", str(fmu("uav", ("me",))), "--out", str(tmp_path / "mission"), "--json")
    assert proc.returncode == 0, proc.stderr
    traj = read_csv(last_json(proc.stdout)["results"])
    assert traj["px"].max() > 5.5 and traj["py"].max() > 5.5  # it went round the square
    assert np.hypot(traj["px"][-1], traj["py"][-1]) < 0.5


def test_swap_plant_that_does_not_fit(cli, fmu):
    proc = cli("run", "default", "--plant", str(fmu("stochastic")))
    line = assert_one_line_error(proc, "default.toml", "does not fit", "v_cmd", "wz_cmd", "stochastic.fmu")
    assert "px" in line  # the plot asks for outputs the FMU lacks: listed too


def test_fmus_list(cli):
    proc = cli("fmus", "list", "--json")
    assert proc.returncode == 0, proc.stderr
    rows = {r["name"]: r for r in last_json(proc.stdout)["fmus"]}
    assert set(rows) == {"stochastic", "uav", "two_link", "quadrotor"}
    assert rows["uav"]["fmi_version"] == "2.0" and "v_cmd" in rows["uav"]["inputs"]
    assert "px" in rows["uav"]["outputs"] and rows["two_link"]["parameters"]["q_w"] == 0.01
    human = cli("fmus", "list")
    assert human.returncode == 0 and "two_link" in human.stdout and "tau1" in human.stdout


def test_installed_console_script(tmp_path):
    exe = shutil.which("fmulink")
    if exe is None:
        pytest.skip("fmulink is not installed in this environment (pip install .)")
    import subprocess

    proc = subprocess.run([exe, "run", "--out", str(tmp_path / "r"), "--json"], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert last_json(proc.stdout)["status"] == "ok"


# ---- bad input -----------------------------------------------------------------------------


def test_nonexistent_fmu(cli, tmp_path):
    assert_one_line_error(cli("run", "--plant", str(tmp_path / "nope.fmu")), "nope.fmu", "no such file")


def test_not_a_zip(cli, tmp_path):
    bad = tmp_path / "bad.fmu"
    bad.write_text("this is not an FMU")
    assert_one_line_error(cli("run", "--plant", str(bad)), "bad.fmu", "not a zip")


def test_no_model_description(cli, tmp_path):
    bad = tmp_path / "empty.fmu"
    with zipfile.ZipFile(bad, "w") as z:
        z.writestr("readme.txt", "nothing here")
    assert_one_line_error(cli("run", "--plant", str(bad)), "empty.fmu", "no modelDescription.xml")


def test_malformed_model_description(cli, tmp_path, fmu):
    bad = rezip(fmu("uav"), tmp_path / "xml.fmu", replace={"modelDescription.xml": b"<fmiModelDescription"})
    assert_one_line_error(cli("run", "--plant", str(bad)), "xml.fmu", "invalid modelDescription.xml")


def test_no_binary_for_this_platform(cli, tmp_path, fmu):
    bad = rezip(fmu("uav"), tmp_path / "nobin.fmu", drop=lambda n: n.startswith("binaries/"))
    assert_one_line_error(cli("run", "--plant", str(bad)), "nobin.fmu", "no binary for this platform", "sources")


def test_broken_binary(cli, tmp_path, fmu):
    import fmpy

    member = f"binaries/{fmpy.platform}/uav{fmpy.sharedLibraryExtension}"
    bad = rezip(fmu("uav"), tmp_path / "broken.fmu", replace={member: b"\x7fELF garbage"})
    assert_one_line_error(cli("run", "--plant", str(bad)), "broken.fmu", "cannot load its binary")


def test_model_exchange_only_where_cosimulation_required(cli, write_scenario, fmu):
    s = write_scenario(f'[simulation]\nstop_time = 1.0\nstep = 0.1\n[plants.p]\nfmu = "{fmu("uav", ("me",))}"\n'
                       'interface = "cs"\n')
    assert_one_line_error(cli("run", str(s)), "s.toml", "plants.p.fmu", "co-simulation is required",
                          "model exchange-only")


def test_cosimulation_only_where_model_exchange_required(cli, write_scenario):
    s = write_scenario('[simulation]\nstop_time = 1.0\nstep = 1.0\n[plants.p]\nfmu = "stochastic"\n'
                       'interface = "me"\n')
    assert_one_line_error(cli("run", str(s)), "s.toml", "model exchange is required", "co-simulation-only")


def test_missing_fmu_in_scenario(cli, write_scenario):
    s = write_scenario('[simulation]\nstop_time = 1.0\nstep = 1.0\n[plants.p]\nfmu = "missing/plant.fmu"\n')
    assert_one_line_error(cli("run", str(s)), "s.toml", "plants.p.fmu", "plant.fmu", "no such file")


def test_missing_variable(cli, write_scenario):
    s = write_scenario('[simulation]\nstop_time = 10.0\nstep = 1.0\n[plants.p]\nfmu = "stochastic"\n'
                       '[[events]]\ntime = 2.0\nset = "p.rr"\nvalue = 1.0\n')
    assert_one_line_error(cli("run", str(s)), "s.toml", "events[0].set", "'rr'", "inputs: r, s")


def test_wrong_causality(cli, write_scenario):
    s = write_scenario('[simulation]\nstop_time = 10.0\nstep = 1.0\n[plants.a]\nfmu = "stochastic"\n'
                       '[plants.b]\nfmu = "stochastic"\n[simulation.x]\n', name="bad.toml")
    assert_one_line_error(cli("run", str(s)), "bad.toml", "simulation.x", "unknown key")
    s = write_scenario('[simulation]\nstop_time = 10.0\nstep = 1.0\nplant = "a"\n[plants.a]\nfmu = "stochastic"\n'
                       '[plants.b]\nfmu = "stochastic"\n[[connections]]\nfrom = "a.x"\nto = "b.y"\n')
    assert_one_line_error(cli("run", str(s)), "connections[0].to", "'y' is a output, expected an input")


@pytest.mark.parametrize("step, needle", [("nan", "finite"), ("inf", "finite"), ("0", "positive"),
                                          ("-0.1", "positive")])
def test_bad_step_on_command_line(cli, step, needle):
    assert_one_line_error(cli("run", "--step", step), "--step", needle)


@pytest.mark.parametrize("line, needle", [("step = nan", "finite"), ("step = -1.0", "positive"),
                                          ('step = "fast"', "expected a time in seconds, got a string"),
                                          ("step = 0.0", "positive")])
def test_bad_step_in_scenario(cli, write_scenario, line, needle):
    s = write_scenario(f'[simulation]\nstop_time = 1.0\n{line}\n[plants.p]\nfmu = "stochastic"\n')
    assert_one_line_error(cli("run", str(s)), "s.toml", "simulation.step", needle)


def test_stop_before_start(cli, write_scenario):
    assert_one_line_error(cli("run", "--stop-time", "-1"), "before the start time")
    s = write_scenario('[simulation]\nstart_time = 5.0\nstop_time = 1.0\nstep = 1.0\n[plants.p]\nfmu = "stochastic"\n')
    assert_one_line_error(cli("run", str(s)), "s.toml", "simulation.stop_time", "before start_time")


def test_malformed_toml_and_types(cli, write_scenario):
    s = write_scenario("[simulation\nstop_time = 1")
    assert_one_line_error(cli("run", str(s)), "s.toml", "malformed TOML")
    s = write_scenario('[simulation]\nstop_time = 1.0\nstep = 1.0\nseed = 1.5\n[plants.p]\nfmu = "stochastic"\n')
    assert_one_line_error(cli("run", str(s)), "simulation.seed", "expected an integer")
    s = write_scenario('[simulation]\nstop_time = 1.0\nstep = 1.0\n[plants.p]\nfmu = "stochastic"\nevery = 0\n')
    assert_one_line_error(cli("run", str(s)), "plants.p.every", "positive integer")
    assert_one_line_error(cli("run", "no/such/scenario.toml"), "no such scenario file")


def _incomplete(cli, scenario, tmp_path, needle):
    out = tmp_path / "run"
    proc = cli("run", str(scenario), "--out", str(out), "--json")
    assert_one_line_error(proc, *needle)
    s = last_json(proc.stdout)
    assert s["status"] == "incomplete" and s["complete"] is False and s["error"]
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["status"] == "incomplete" and on_disk["steps"] == s["steps"]
    traj = read_csv(str(out / "results.csv"))
    assert len(traj) == s["steps"] + 1  # every sample up to the failure is on disk
    assert (out / "plot.png").is_file()
    return traj, s


def test_fmu_returns_error_in_do_step(cli, write_scenario, tmp_path):
    s = write_scenario('[simulation]\nstop_time = 100.0\nstep = 1.0\nseed = 1\n[plants.sys]\nfmu = "stochastic"\n'
                       '[[events]]\ntime = 40.0\nset = "sys.a"\nvalue = 1e200\n')
    traj, summary = _incomplete(cli, s, tmp_path, ("plant 'sys'", "fmi2DoStep returned fmi2Error", "t = 4", "non-finite"))
    assert 40 <= summary["steps"] < 100 and np.all(np.isfinite(traj["x"]))


def test_fmu_returns_discard_in_do_step(cli, write_scenario, tmp_path):
    s = write_scenario('[simulation]\nstop_time = 4.0\nstep = 0.001\nseed = 1\n[plants.arm]\nfmu = "two_link"\n'
                       '[[events]]\ntime = 1.0\nset = "arm.tau1"\nvalue = 1e300\n')
    traj, summary = _incomplete(cli, s, tmp_path, ("plant 'arm'", "fmi2DoStep returned fmi2Discard", "t = 1.00"))
    assert 1000 <= summary["steps"] < 1010 and traj["time"][-1] >= 1.0


def test_run_fmi3_plant_alone(cli, tmp_path):
    import fmus

    proc = cli("run", "--plant", str(fmus.path("uav", fmi_version="3.0")), "--out", str(tmp_path / "r"), "--json")
    assert proc.returncode == 0, proc.stderr
    traj = read_csv(last_json(proc.stdout)["results"])
    assert traj["time"][-1] == 400.0 and "px_meas" in traj.dtype.names


def test_mavlink_cli_errors(cli, tmp_path):
    assert_one_line_error(cli("vehicle", "--plant", "uav", "--link", "http://x:1"), "unknown link scheme")
    assert_one_line_error(cli("vehicle", "--link", "udpout://127.0.0.1:14999"), "give --plant")
    assert_one_line_error(cli("run", "stochastic", "--transport", "udp"), "needs a [vehicle] and a [stack]")
    assert_one_line_error(cli("run", "--link-faults", "loss=2", "--out", str(tmp_path / "x")), "loss must be in")
    key = tmp_path / "empty.key"
    key.write_text("")
    assert_one_line_error(cli("run", "--signing-key", str(key)), "signing key file is empty")


def test_run_over_udp_with_signing_equals_unsigned(cli, tmp_path):
    key = tmp_path / "k"
    key.write_text("a passphrase")
    a = cli("run", "--stop-time", "5", "--out", str(tmp_path / "a"), "--json")
    b = cli("run", "--stop-time", "5", "--signing-key", str(key), "--transport", "tcp", "--out", str(tmp_path / "b"),
            "--json")
    assert a.returncode == 0 and b.returncode == 0, b.stderr
    assert (tmp_path / "a" / "results.csv").read_text() == (tmp_path / "b" / "results.csv").read_text()
    s = last_json(b.stdout)
    assert s["transport"] == "tcp" and s["mavlink"]["stack_link"]["unsigned"] == 0


@pytest.mark.slow
def test_dead_stack_leaves_an_incomplete_run(tmp_path):
    """Two real processes; the stack quits mid-run (at 2 s of the vehicle's 120: a point of the run, not a wall
    time a fast vehicle outruns). The vehicle stops with one line naming the link, exit 2, and everything
    recorded up to then is on disk, marked incomplete."""
    import os
    import subprocess
    import sys

    from tests.conftest import REPO
    from tests.test_mavlink import free_port

    text = (REPO / "scenarios" / "two_link_mavlink.toml").read_text()
    text = text.replace("stop_time = 4.0", "stop_time = 120.0").replace('[vehicle]\n', "[vehicle]\npeer_timeout = 0.5\n")
    scenario = tmp_path / "long.toml"
    scenario.write_text(text)
    port = free_port()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    cmd = [sys.executable, "-m", "fmulink"]
    stack = subprocess.Popen(cmd + ["stack", "--scenario", str(scenario), "--link", f"udpin://127.0.0.1:{port}",
                                    "--lockstep", "--until", "2", "--tlog", str(tmp_path / "stack.tlog")],
                             env=env, stdout=subprocess.PIPE, text=True)
    try:
        vehicle = subprocess.run(cmd + ["vehicle", "--scenario", str(scenario), "--link", f"udpout://127.0.0.1:{port}",
                                        "--lockstep", "--out", str(tmp_path / "run"), "--json"], env=env,
                                 capture_output=True, text=True, timeout=120)
    finally:
        stack.wait(timeout=30)
    line = assert_one_line_error(vehicle, f"udpout://127.0.0.1:{port}", "the stack is gone")
    summary = last_json(vehicle.stdout)
    assert summary["status"] == "incomplete" and 2000 <= summary["steps"] <= 2010, line  # the stack's last answer
    assert len(read_csv(summary["results"])) == summary["steps"] + 1
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["status"] == "incomplete"
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "stack.tlog"))
    kinds = set()
    while (m := log.recv_match()) is not None:
        kinds.add(m.get_type())
    assert {"HEARTBEAT", "DEBUG_FLOAT_ARRAY", "HIL_ACTUATOR_CONTROLS"} <= kinds  # both directions
